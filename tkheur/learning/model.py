"""The paper's fully convolutional encoder-decoder, in one file, bottom-up.

features (B, 3, S, S) -> encoder (3 modules, /8) -> decoder (3 modules, x8) -> heuristic (B, 1, S, S)

Encoder module: three 3x3 convolutions, each followed by BatchNorm and LeakyReLU; the first has
stride 2, the dilations are 1, 2, 3. Channels 16, 32, 64.
Decoder module: the same, but the first convolution is a 4x4 transposed convolution with stride 2
(upscaling by 2). Channels 32, 16, 16; the very last convolution outputs one channel (the heuristic
map, in units of ``target_scale`` cells) with no normalisation or activation.

With ``fold = k > 1`` (the ``fast`` size) the features enter folded: every k x k block of cells
becomes one pixel of k*k*3 channels (pixel unshuffle), the encoder-decoder runs at 1/k of the
resolution, and the head's k*k channels unfold back into the block's cells (pixel shuffle). On a CPU
a few wide layers at low resolution run faster than thin ones over every cell, for the same FLOPs.

Optionally (``goal_residual``) the goal-distance input channel is added to that output, so the
network predicts only the detour over the straight line; see docs/learning.md for why the default
training recipe uses it.

With ``head="cf"`` the last channel is a correction factor instead (TransPath's, over the straight
line): cf = sigmoid(output) in (0, 1), and the heuristic is the goal distance / cf, so that a
prediction does not grow with the map and an unsure one falls back towards the straight line. With
``goal_input="bounded"`` the encoder sees the goal distance d as d / (1 + d), in [0, 1) on a map of
any size (the head still divides the true distance).
"""

import copy
from dataclasses import asdict, dataclass
from typing import Tuple

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of :class:`HeuristicNet`; saved in every checkpoint."""

    in_channels: int = 3
    """Feature channels: obstacle map, distance from obstacles, distance from the goal."""
    encoder_channels: Tuple[int, ...] = (16, 32, 64)
    """Output channels of the encoder modules."""
    decoder_channels: Tuple[int, ...] = (32, 16, 16)
    """Output channels of the decoder modules (the last module ends in 1 channel)."""
    dilations: Tuple[int, ...] = (1, 2, 3)
    """Dilation of the three convolutions of each module."""
    negative_slope: float = 0.1
    """Slope of the LeakyReLU for negative inputs."""
    goal_residual: float = 0.0
    """If not 0, add this times the goal-distance input channel to the output: the CNN then learns
    cost-to-go minus straight-line distance, which is 0 in open space and grows behind obstacles.
    With the cf head, the factor from the goal channel's units to the output's."""
    head: str = "cost"
    """cost (the output is the heuristic) or cf (the output is a correction factor; see the module)."""
    goal_input: str = "linear"
    """linear (the encoder sees the goal channel as given) or bounded (as d / (1 + d))."""
    fold: int = 1
    """Cells per side of the blocks folded into channels before the encoder and unfolded after the head
    (see the module); 1: none, the paper's network."""

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        known = {f for f in cls.__dataclass_fields__}
        extra = set(d) - known
        if extra:
            raise ValueError(f"model config: unknown fields {sorted(extra)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


CF_MIN = 0.02
"""The smallest correction factor the cf head gives: its heuristic is at most 50x the goal distance."""
GOAL_INPUTS = ("linear", "bounded")

SIZES = {
    "paper": dict(encoder_channels=(16, 32, 64), decoder_channels=(32, 16, 16)),
    "small": dict(encoder_channels=(8, 16, 32), decoder_channels=(16, 8, 8)),
    "fast": dict(encoder_channels=(32, 64), decoder_channels=(32, 16), fold=4),
}
"""The architecture fields of each model size: ``paper`` is the paper's network; ``small`` a student
with half the channels everywhere (about a quarter of the multiply-adds; see :func:`gflops`); ``fast``
a student on 4 x 4 blocks (two modules each way at 1/4 to 1/16 of the resolution, 0.17 GFLOP)."""


def sized_config(size: str, **kw) -> ModelConfig:
    """The :class:`ModelConfig` of model size ``size`` (a key of :data:`SIZES`), other fields from ``kw``."""
    if size not in SIZES:
        raise ValueError(f"model size: unknown size {size!r}; choose from {', '.join(SIZES)}")
    return ModelConfig(**SIZES[size], **kw)


def size_multiple(cfg: ModelConfig) -> int:
    """The input's height and width must be multiples of this: fold x 2 per encoder module."""
    return cfg.fold * 2 ** len(cfg.encoder_channels)


def conv_bn_act(cin: int, cout: int, dilation: int, stride: int, slope: float) -> nn.Sequential:
    """3x3 convolution (padding = dilation keeps the size, stride 2 halves it) + BatchNorm + LeakyReLU."""
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.LeakyReLU(slope, inplace=True),
    )


def deconv_bn_act(cin: int, cout: int, slope: float) -> nn.Sequential:
    """4x4 transposed convolution, stride 2, padding 1: exactly doubles H and W. + BatchNorm + LeakyReLU."""
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, 4, stride=2, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.LeakyReLU(slope, inplace=True),
    )


class EncoderModule(nn.Module):
    """(B, cin, H, W) -> (B, cout, H/2, W/2)."""

    def __init__(self, cin: int, cout: int, cfg: ModelConfig):
        super().__init__()
        d1, d2, d3 = cfg.dilations
        self.body = nn.Sequential(
            conv_bn_act(cin, cout, d1, 2, cfg.negative_slope),
            conv_bn_act(cout, cout, d2, 1, cfg.negative_slope),
            conv_bn_act(cout, cout, d3, 1, cfg.negative_slope),
        )

    def forward(self, x):
        return self.body(x)


class DecoderModule(nn.Module):
    """(B, cin, H, W) -> (B, cout, 2H, 2W); with ``last`` the final convolution outputs fold^2 channels
    (1 for the paper's network)."""

    def __init__(self, cin: int, cout: int, cfg: ModelConfig, last: bool = False):
        super().__init__()
        _, d2, d3 = cfg.dilations
        self.body = nn.Sequential(
            deconv_bn_act(cin, cout, cfg.negative_slope), conv_bn_act(cout, cout, d2, 1, cfg.negative_slope)
        )
        # the last module ends in the heuristic map: a plain convolution to one channel
        self.head = (
            nn.Conv2d(cout, cfg.fold**2, 3, padding=d3, dilation=d3)
            if last
            else conv_bn_act(cout, cout, d3, 1, cfg.negative_slope)
        )
        self.last = last

    def forward(self, x):
        y = self.body(x)
        if self.last:  # always in float32, also under mixed precision: heuristic values need the bits
            with torch.autocast(device_type=y.device.type, enabled=False):
                return self.head(y.float())
        return self.head(y)


class HeuristicNet(nn.Module):
    """Feature images (B, 3, S_r, S_c), S divisible by :func:`size_multiple` (8 for the paper's
    network) -> heuristic map (B, S_r, S_c)."""

    def __init__(self, cfg: ModelConfig = ModelConfig()):
        super().__init__()
        self.cfg = cfg
        enc, dec = cfg.encoder_channels, cfg.decoder_channels
        chans = (cfg.in_channels * cfg.fold**2,) + tuple(enc)
        self.encoder = nn.Sequential(*[EncoderModule(chans[i], chans[i + 1], cfg) for i in range(len(enc))])
        dchans = (enc[-1],) + tuple(dec)
        self.decoder = nn.Sequential(
            *[DecoderModule(dchans[i], dchans[i + 1], cfg, last=i == len(dec) - 1) for i in range(len(dec))]
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, C, H, W = x.shape  # (B, 3, S_r, S_c)
        k = size_multiple(self.cfg)
        if H % k or W % k:
            raise ValueError(f"input: height and width must be multiples of {k}, got {H}x{W}")
        d = x[:, 2].float()  # (B, S_r, S_c), distance from the goal in feature units
        if self.cfg.goal_input == "bounded":
            x = torch.cat([x[:, :2], (d / (1.0 + d)).to(x.dtype).unsqueeze(1)], 1)  # (B, 3, S_r, S_c)
        f = self.cfg.fold
        z = self.encoder(F.pixel_unshuffle(x, f) if f > 1 else x)  # in (B, 3 f^2, S_r/f, S_c/f); out (B, 64,
        # S_r/8, S_c/8) for the paper's network
        y = self.decoder(z)  # (B, f^2, S_r/f, S_c/f)
        if f > 1:
            y = F.pixel_shuffle(y, f)  # (B, 1, S_r, S_c)
        y = y[:, 0]  # (B, S_r, S_c)
        if self.cfg.head == "cf":
            return self.cfg.goal_residual * d / torch.sigmoid(y.float()).clamp_min(CF_MIN)  # goal distance / cf
        if self.cfg.goal_residual:
            y = y + self.cfg.goal_residual * x[:, 2].float()  # + distance from the goal, in target units
        return y


# --- the inference form: the same function, cheaper to run -------------------------------------


class TapSumHead(nn.Module):
    """A ``C -> 1`` channel ``k x k`` convolution (stride 1, "same" padding, any dilation) computed
    as one ``(C, k*k)`` matrix product per pixel followed by a sum of ``k*k`` shifted planes, in
    float32. The same function as the convolution it is built from. On CPU, oneDNN's convolution with a
    single output channel was the slowest layer of the network at 224x224; with this head the
    compile backends got faster (docs/planning.md, python -m eval.bench --backends)."""

    def __init__(self, conv: nn.Conv2d):
        super().__init__()
        (k, k2), (d, d2), (p, p2) = conv.kernel_size, conv.dilation, conv.padding
        if (
            conv.out_channels != 1
            or k != k2
            or d != d2
            or p != p2
            or p != d * (k // 2)
            or conv.stride != (1, 1)
            or conv.groups != 1
        ):
            raise ValueError(f"TapSumHead: needs a C -> 1 'same' convolution, got {conv}")
        self.k, self.d = k, d
        w = conv.weight.detach()[0].reshape(conv.in_channels, k * k)  # (C, k*k): tap t = i*k + j
        self.register_buffer("w", w.float().clone())
        b = conv.bias.detach() if conv.bias is not None else torch.zeros(1)
        self.register_buffer("b", b.float().clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, C, H, W = x.shape  # (B, C, H, W)
        k, d = self.k, self.d
        z = x.permute(0, 2, 3, 1).float() @ self.w  # (B, H, W, k*k): every tap's contribution
        p = d * (k // 2)
        z = F.pad(z, (0, 0, p, p, p, p))  # (B, H+2p, W+2p, k*k), zeros like the conv's padding
        y = self.b.view(1, 1, 1).expand(B, H, W)
        for i in range(k):
            for j in range(k):
                y = y + z[:, i * d : i * d + H, j * d : j * d + W, i * k + j]
        return y[:, None]  # (B, 1, H, W)


def _fold(conv: nn.Module, bn: nn.BatchNorm2d) -> nn.Module:
    """``conv`` followed by eval-mode ``bn`` as one convolution with a bias (float32)."""
    s = bn.weight.detach().float() / torch.sqrt(bn.running_var.float() + bn.eps)  # (cout,)
    if isinstance(conv, nn.ConvTranspose2d):  # weight (cin, cout, k, k)
        out = nn.ConvTranspose2d(
            conv.in_channels,
            conv.out_channels,
            conv.kernel_size,
            conv.stride,
            conv.padding,
            output_padding=conv.output_padding,
            dilation=conv.dilation,
            bias=True,
        )
        w = conv.weight.detach().float() * s.view(1, -1, 1, 1)
    else:  # weight (cout, cin, k, k)
        out = nn.Conv2d(
            conv.in_channels,
            conv.out_channels,
            conv.kernel_size,
            conv.stride,
            conv.padding,
            dilation=conv.dilation,
            bias=True,
        )
        w = conv.weight.detach().float() * s.view(-1, 1, 1, 1)
    b0 = conv.bias.detach().float() if conv.bias is not None else torch.zeros_like(s)
    with torch.no_grad():
        out.weight.copy_(w)
        out.bias.copy_(bn.bias.detach().float() + (b0 - bn.running_mean.float()) * s)
    return out.to(conv.weight.device)


def inference_form(model: HeuristicNet) -> HeuristicNet:
    """An eval-mode copy of ``model`` computing the same function with fewer passes over memory:
    every BatchNorm folded into the convolution before it (its running statistics, in float32), and
    the output convolution as a :class:`TapSumHead`. Differences from ``model.eval()`` are float32
    rounding (tests/test_learning.py). For inference only: it has no BatchNorm left to train. A folded
    network (``fold > 1``) keeps its head: it has fold^2 output channels."""
    m = copy.deepcopy(model).eval()

    def visit(mod: nn.Module):
        for name, child in mod.named_children():
            if isinstance(child, nn.Sequential) and len(child) == 3 and isinstance(child[1], nn.BatchNorm2d):
                setattr(mod, name, nn.Sequential(_fold(child[0], child[1]), child[2]))
            else:
                visit(child)

    visit(m)
    last = m.decoder[-1]
    if m.cfg.fold == 1:
        last.head = TapSumHead(last.head)
    return m


def gflops(model: nn.Module, height: int = 224, width: int = 224) -> float:
    """Floating-point operations (2 per multiply-add) of one forward pass of ``model`` on a
    (1, C, height, width) input, counted over its convolutions (BatchNorm, activations and the
    residual add are left out): GFLOP."""
    macs = []

    def count(mod, inp, out):
        k = mod.weight.shape[2] * mod.weight.shape[3]
        cin = mod.in_channels // mod.groups
        if isinstance(mod, nn.ConvTranspose2d):  # every input pixel scatters into cout * k taps
            macs.append(inp[0].shape[2] * inp[0].shape[3] * cin * mod.out_channels * k)
        else:  # every output pixel gathers cin * k taps
            macs.append(out.shape[2] * out.shape[3] * cin * mod.out_channels * k)

    hooks = [m.register_forward_hook(count) for m in model.modules() if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d))]
    was = model.training
    try:
        model.eval()
        with torch.no_grad():
            p = next(model.parameters())
            model(torch.zeros(1, model.cfg.in_channels, height, width, device=p.device))
    finally:
        for h in hooks:
            h.remove()
        model.train(was)
    return 2 * sum(macs) / 1e9


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
