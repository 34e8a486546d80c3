"""The exponential moving average of a model's weights, with its own BatchNorm statistics.

``--ema D`` keeps e <- D e + (1 - D) w after every step; the EMA model is what validation,
checkpoints and eval use. Its BatchNorm statistics are re-estimated for its own weights before each
use (``--ema-bn recompute``, as ``torch.optim.swa_utils.update_bn`` does: a cumulative average over
training-like batches), or copied from the training model (``copy``).
"""

import copy
from typing import Callable, Iterable

import torch


class EMA:
    """An EMA copy of ``model``: ``update`` after each step, ``refresh_bn`` before each use."""

    def __init__(self, model: torch.nn.Module, decay: float, bn: str = "recompute"):
        # plain BatchNorm: the copy's statistics are re-estimated by one rank alone, outside any collective
        self.model = plain_batchnorm(copy.deepcopy(model)).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.decay, self.bn = decay, bn
        self.bn_step = -1  # the step at which the statistics were last re-estimated

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        """e <- decay e + (1 - decay) w for every parameter (and the statistics with ``bn="copy"``)."""
        d = self.decay
        for e, p in zip(self.model.parameters(), model.parameters()):
            e.mul_(d).add_(p.detach(), alpha=1 - d)
        if self.bn == "copy":
            for e, b in zip(self.model.buffers(), model.buffers()):
                e.copy_(b)  # BatchNorm statistics follow the training model
        self.bn_step = -1

    @torch.no_grad()
    def refresh_bn(
        self, step: int, inputs: Callable[[], Iterable[torch.Tensor]], device: torch.device, amp: bool
    ) -> None:
        """Re-estimate the BatchNorm statistics on ``inputs()`` (B, 3, S, S) batches, once per step,
        with ``bn="recompute"``; a no-op otherwise."""
        if self.bn != "recompute" or self.bn_step == step:
            return
        recompute_bn(self.model, inputs(), device, amp)
        self.bn_step = step


@torch.no_grad()
def recompute_bn(model: torch.nn.Module, inputs: Iterable[torch.Tensor], device: torch.device, amp: bool) -> None:
    """Replace ``model``'s BatchNorm statistics by their cumulative average over the (B, 3, S, S)
    batches ``inputs`` (as ``torch.optim.swa_utils.update_bn``, under bfloat16 autocast when ``amp``);
    ``model`` is left in eval mode."""
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    momenta = [m.momentum for m in bns]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative moving average
    model.train()
    for x in inputs:
        xt = x.to(device).to(memory_format=torch.channels_last)
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
            model(xt)
    for m, mom in zip(bns, momenta):
        m.momentum = mom
    model.eval()


__all__ = ["EMA", "recompute_bn"]


def plain_batchnorm(module: torch.nn.Module) -> torch.nn.Module:
    """``module`` with every ``SyncBatchNorm`` replaced by a ``BatchNorm2d`` holding the same weights,
    statistics and settings. A SyncBatchNorm in train mode joins a collective of every rank; the EMA
    copy is re-estimated on rank 0 alone, so under DDP on CUDA it would wait for ranks that never come."""
    if isinstance(module, torch.nn.SyncBatchNorm):
        bn = torch.nn.BatchNorm2d(module.num_features, module.eps, module.momentum, module.affine,
                                  module.track_running_stats)  # fmt: skip
        bn.load_state_dict(module.state_dict())
        return bn.to(next(module.buffers()).device).train(module.training)
    for name, child in module.named_children():
        setattr(module, name, plain_batchnorm(child))
    return module
