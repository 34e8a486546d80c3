"""A torchrun worker for tests/test_distributed.py (not a test module itself).

    python -m torch.distributed.run --nproc-per-node 2 tests/ddp_worker.py OUT STEPS [die|nogc]

Each rank trains a tiny run with the real Trainer and writes its weights after every step to
OUT/rank<r>_step<k>.pt. With ``die``, rank 1 exits abruptly after its first step. With ``nogc``
the automatic garbage collector is off, and after ``distributed.shutdown`` each rank writes to
OUT/rank<r>_ddp_alive.txt how many DistributedDataParallel wrappers are still alive.
"""

import gc
import os
import sys

import torch

import tkheur
from tkheur.learning import distributed
from tkheur.learning.config import TrainConfig
from tkheur.learning.training import Trainer


def main():
    out, steps = sys.argv[1], int(sys.argv[2])
    mode = sys.argv[3] if len(sys.argv) > 3 else ""
    die = mode == "die"
    if mode == "nogc":
        gc.disable()
    tkheur.init("cpu")
    world = distributed.world_from_env()
    world = distributed.init(world, torch.device("cpu"), timeout_s=60)
    cfg = TrainConfig(
        env="forest",
        target="bd",
        steps=steps,
        batch_size=2,
        val_maps=1,
        eval_every=1000,
        ckpt_every=1000,
        generated_maps=6,
        device="cpu",
        out=os.path.join(out, "run"),
        threads=1,
        amp="off",
        compile="off",
        seed=3,
    )
    t = Trainer(cfg, say=lambda *_: None, world=world)
    for k in range(1, steps + 1):
        t.train_step()
        torch.save(
            {n: p.detach().clone() for n, p in t.model.named_parameters()},
            os.path.join(out, f"rank{world.rank}_step{k}.pt"),
        )
        if die and world.rank == 1:
            os._exit(1)
    del t  # the Trainer (and its DDP wrapper) is in a reference cycle: only the collector frees it
    distributed.shutdown(world)
    if mode == "nogc":
        from torch.nn.parallel import DistributedDataParallel

        alive = sum(isinstance(o, DistributedDataParallel) for o in gc.get_objects())
        with open(os.path.join(out, f"rank{world.rank}_ddp_alive.txt"), "w") as f:
            f.write(str(alive))


if __name__ == "__main__":
    main()
