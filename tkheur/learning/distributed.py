"""Data-parallel training under torchrun: the process group, its rank, and the few collectives the
trainer needs (a stop flag, a barrier), all with a timeout so that no rank waits unbounded.

``python -m train`` without torchrun is one process, world size 1, and none of this runs.
Under ``torchrun --nproc-per-node N -m train ...`` each process reads RANK, LOCAL_RANK and
WORLD_SIZE from its environment; gloo runs on the CPU and nccl on CUDA.
"""

import datetime
import gc
import os
from typing import NamedTuple

import torch
import torch.distributed as dist

from tkheur.core.errors import FieldError

DEFAULT_TIMEOUT_S = 1800
"""How long a collective waits for the other ranks before it fails (the time of rank 0's longest
validation fits well inside it)."""


class World(NamedTuple):
    """This process's place in the run: rank 0 of 1 without torchrun."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str = ""

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_writer(self) -> bool:
        """Rank 0 alone writes the checkpoint, metrics.csv and the recording."""
        return self.rank == 0


def world_from_env(env=None) -> World:
    """The torchrun variables of ``env`` (default ``os.environ``) as a :class:`World`; world size 1 without them."""
    env = os.environ if env is None else env
    try:
        ws = int(env.get("WORLD_SIZE", "1"))
        rank = int(env.get("RANK", "0"))
        local = int(env.get("LOCAL_RANK", str(rank)))
    except ValueError:
        raise ValueError("WORLD_SIZE, RANK and LOCAL_RANK: must be integers (torchrun sets them)") from None
    if ws < 1 or not (0 <= rank < ws):
        raise ValueError(f"RANK/WORLD_SIZE: rank {rank} is not in a world of {ws}")
    return World(rank, ws, local, "")


def torch_device_for(world: World, device: str) -> torch.device:
    """The torch device of this rank: ``cuda:<local rank>`` on CUDA, the CPU otherwise.

    Raises ValueError for ``--device cuda`` without CUDA, or with more ranks on this node than GPUs.
    """
    cuda = torch.cuda.is_available()
    if device == "cuda" and not cuda:
        raise FieldError("device", "'cuda' was asked for but torch sees no CUDA device on this machine")
    if device == "cuda" or (device == "auto" and cuda):
        n = torch.cuda.device_count()
        if world.local_rank >= n:
            raise FieldError(
                "device",
                f"cuda with local rank {world.local_rank}, but this machine has {n} GPU(s); "
                f"start at most {n} processes per node (nproc_per_node)",
                "nproc_per_node",
            )
        return torch.device("cuda", world.local_rank)
    return torch.device("cpu")


def init(world: World, device: torch.device, timeout_s: int = DEFAULT_TIMEOUT_S) -> World:
    """Join the process group of a distributed ``world`` (gloo on the CPU, nccl on CUDA)."""
    if not world.distributed:
        return world
    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group(backend, timeout=datetime.timedelta(seconds=timeout_s))
    return world._replace(backend=backend)


def shutdown(world: World, clean: bool = True) -> None:
    """Leave the process group (a no-op for one process).

    On a ``clean`` exit every rank first waits for the others (rank 0 may still be writing its last
    checkpoint), then the cyclic garbage collector runs: a DDP wrapper held in a reference cycle
    (the Trainer is in one) keeps the C++ process group, and its gloo threads, alive until the
    interpreter's finalization otherwise, where freeing it can abort the process. After an error
    (``clean=False``) no rank waits on another.
    """
    if not (world.distributed and dist.is_initialized()):
        return
    if clean:
        dist.barrier()
    gc.collect()
    dist.destroy_process_group()


def any_rank(world: World, flag: bool) -> bool:
    """True on every rank when ``flag`` is true on any rank (one small all-reduce)."""
    if not world.distributed:
        return flag
    t = torch.tensor([1 if flag else 0], dtype=torch.int32)
    if world.backend == "nccl":
        t = t.cuda()
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def barrier(world: World) -> None:
    """Wait for every rank (bounded by the process group's timeout)."""
    if world.distributed:
        dist.barrier()


def rank_seed(seed: int, world: World, step: int = 0):
    """The sampling seed of this rank: ``seed`` itself for one process (the stream of earlier runs),
    otherwise derived from (seed, rank, step), so that each rank draws its own maps and targets, and
    a resumed run of any world size gets fresh, reproducible streams."""
    if not world.distributed:
        return seed
    return [int(seed), int(world.rank), int(step)]


__all__ = [
    "World",
    "world_from_env",
    "torch_device_for",
    "init",
    "shutdown",
    "any_rank",
    "barrier",
    "rank_seed",
    "DEFAULT_TIMEOUT_S",
]
