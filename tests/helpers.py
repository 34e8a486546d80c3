"""What many test files share: running an entry point as a user types it, and the tiny training budget."""

import os
import subprocess
import sys

from tkheur.learning.config import TrainConfig

TINY = [
    "--steps",
    "3",
    "--batch-size",
    "2",
    "--val-maps",
    "2",
    "--eval-every",
    "2",
    "--generated-maps",
    "6",
    "--device",
    "cpu",
]
"""The training flags of a smoke run: 3 steps on 6 generated maps, two validations, on the CPU."""


def run_module(mod, args, cwd, *, drop=("TKHEUR_DATA",), timeout=900, **env):
    """``python -m mod *args`` in ``cwd``, as a user would type it: a completed process with text
    stdout and stderr. Its environment is this one without the variables named in ``drop`` (by
    default $TKHEUR_DATA, so that it runs on generated maps), with rerun off and ``env`` on top
    (a value of None removes that variable)."""
    e = {k: v for k, v in os.environ.items() if k not in drop}
    e["RERUN"] = "off"
    for k, v in env.items():
        if v is None:
            e.pop(k, None)
        else:
            e[k] = str(v)
    return subprocess.run(
        [sys.executable, "-m", mod, *args], cwd=cwd, env=e, capture_output=True, text=True, timeout=timeout
    )


def run_eval(args, cwd, data=False, **env):
    """``python -m eval *args`` in ``cwd``; without ``data`` it does not see $TKHEUR_DATA."""
    return run_module("eval", args, cwd, drop=() if data else ("TKHEUR_DATA",), timeout=600, **env)


def tiny_cfg(tmp_path, **kw) -> TrainConfig:
    """A training config of the smoke budget (``TINY``'s) writing to ``tmp_path/run``; ``kw`` overrides."""
    base = dict(
        env="forest",
        steps=3,
        batch_size=2,
        val_maps=2,
        eval_every=2,
        ckpt_every=2,
        log_every=1,
        generated_maps=6,
        device="cpu",
        out=str(tmp_path / "run"),
        threads=1,
    )
    base.update(kw)
    return TrainConfig(**base)
