"""The paper's fully convolutional encoder-decoder, in one file, bottom-up.

features (B, 3, S, S) -> encoder (3 modules, /8) -> decoder (3 modules, x8) -> heuristic (B, 1, S, S)

Encoder module: three 3x3 convolutions, each followed by BatchNorm and LeakyReLU; the first has
stride 2, the dilations are 1, 2, 3. Channels 16, 32, 64.
Decoder module: the same, but the first convolution is a 4x4 transposed convolution with stride 2
(upscaling by 2). Channels 32, 16, 16; the very last convolution outputs one channel (the heuristic
map, in units of ``target_scale`` cells) with no normalisation or activation.

Optionally (``goal_residual``) the goal-distance input channel is added to that output, so the
network predicts only the detour over the straight line; see docs/learning.md for why the default
training recipe uses it.
"""
from dataclasses import asdict, dataclass
from typing import Tuple

import torch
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
    cost-to-go minus straight-line distance, which is 0 in open space and grows behind obstacles."""

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        known = {f for f in cls.__dataclass_fields__}
        extra = set(d) - known
        if extra:
            raise ValueError(f"model config: unknown fields {sorted(extra)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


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
    """(B, cin, H, W) -> (B, cout, 2H, 2W); with ``last`` the final convolution outputs 1 channel."""

    def __init__(self, cin: int, cout: int, cfg: ModelConfig, last: bool = False):
        super().__init__()
        _, d2, d3 = cfg.dilations
        self.body = nn.Sequential(deconv_bn_act(cin, cout, cfg.negative_slope), conv_bn_act(cout, cout, d2, 1, cfg.negative_slope))
        # the last module ends in the heuristic map: a plain convolution to one channel
        self.head = nn.Conv2d(cout, 1, 3, padding=d3, dilation=d3) if last else conv_bn_act(cout, cout, d3, 1, cfg.negative_slope)
        self.last = last

    def forward(self, x):
        y = self.body(x)
        if self.last:  # always in float32, also under mixed precision: heuristic values need the bits
            with torch.autocast(device_type=y.device.type, enabled=False):
                return self.head(y.float())
        return self.head(y)


class HeuristicNet(nn.Module):
    """Feature images (B, 3, S_r, S_c), S divisible by 8 -> heuristic map (B, S_r, S_c)."""

    def __init__(self, cfg: ModelConfig = ModelConfig()):
        super().__init__()
        self.cfg = cfg
        enc, dec = cfg.encoder_channels, cfg.decoder_channels
        chans = (cfg.in_channels,) + tuple(enc)
        self.encoder = nn.Sequential(*[EncoderModule(chans[i], chans[i + 1], cfg) for i in range(len(enc))])
        dchans = (enc[-1],) + tuple(dec)
        self.decoder = nn.Sequential(
            *[DecoderModule(dchans[i], dchans[i + 1], cfg, last=i == len(dec) - 1) for i in range(len(dec))]
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, C, H, W = x.shape  # (B, 3, S_r, S_c)
        k = 2 ** len(self.cfg.encoder_channels)
        if H % k or W % k:
            raise ValueError(f"input: height and width must be multiples of {k}, got {H}x{W}")
        z = self.encoder(x)  # (B, 64, S_r/8, S_c/8)
        y = self.decoder(z)[:, 0]  # (B, S_r, S_c)
        if self.cfg.goal_residual:
            y = y + self.cfg.goal_residual * x[:, 2].float()  # + distance from the goal, in target units
        return y


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
