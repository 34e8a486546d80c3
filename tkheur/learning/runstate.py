"""A training run's files beside its checkpoint: ``metrics.csv`` (one row per validation),
``best.pt`` (eval weights of the best validation figure, by the config's ``pick``) and the clean-up of killed
writes. ``model.pt`` also carries ``best.pt``'s content (``best_ckpt``), so that a run resumed where only
its ``model.pt`` travelled (the one file a run that goes on across sittings keeps) gets its ``best.pt``
back."""

import csv
import io
import math
from dataclasses import asdict
from pathlib import Path
from typing import List, Optional

import numpy as np
import torch

from tkheur.core.files import atomic_write_text
from tkheur.learning.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from tkheur.learning.config import (
    MONITOR_FIELDS,
    PICKS,
    RESUMABLE_FIELDS,
    config_from_dict,
    extend_schedule,
    schedule_segment,
)
from tkheur.learning.distributed import rank_seed

TEMP_PREFIXES = (".model.pt.", ".metrics.csv.", ".best.pt.")
BEST_KEYS = ("model", "model_config", "step", "config", "metrics", "machine", "sessions", "schedule", "best", "init")


def remove_stale_temp_files(out: Path) -> None:
    """Delete temp files that a killed run left mid-write in ``out`` (never a checkpoint itself)."""
    if out.is_dir():
        for f in out.glob(".*.tmp"):
            if f.name.startswith(TEMP_PREFIXES):
                f.unlink(missing_ok=True)


def read_metrics(path: Path, upto: int) -> List[dict]:
    """The rows of ``metrics.csv`` up to step ``upto`` (a resumed run drops the rows after its checkpoint)."""
    if not path.exists():
        return []
    with open(path, newline="") as f:
        rows = [{k: (int(v) if k == "step" else float(v)) for k, v in r.items() if v != ""} for r in csv.DictReader(f)]
    return [r for r in rows if r["step"] <= upto]


def write_metrics(path: Path, metrics: List[dict]) -> None:
    """Write ``metrics`` as CSV atomically (nothing when there are none)."""
    if not metrics:
        return
    buf = io.StringIO()
    fields = list(dict.fromkeys(k for row in metrics for k in row))  # every row's keys, first seen first:
    w = csv.DictWriter(buf, fieldnames=fields, restval="")  # a run resumed by newer code may log more
    w.writeheader()
    w.writerows(metrics)
    atomic_write_text(path, buf.getvalue())


def best_payload(state: dict, metrics_row: dict) -> dict:
    """``best.pt``'s content: the eval weights of ``state`` (a full training state; copied, so that
    training on does not change them) with the validation row that chose them; no optimizer or rng,
    marked ``eval_only`` (it ships, it does not resume)."""
    keep = {k: state[k] for k in BEST_KEYS}
    keep["model"] = {k: v.detach().clone() for k, v in state["model"].items()}
    return {**keep, "metrics": metrics_row, "sessions": [dict(x) for x in state["sessions"]], "eval_only": True}


def read_best(path: Path) -> Optional[dict]:
    """The ``best.pt`` at ``path``, or None where there is none or it does not load."""
    if not path.exists():
        return None
    try:
        return load_checkpoint(path)
    except CheckpointError:
        return None


def newest_best(record, best: Optional[dict], cfg) -> Optional[dict]:
    """The best figure a resumed run keeps: its checkpoint's ``record``, or that of ``best`` (the run's
    ``best.pt`` as :func:`read_best` read it) when that one is better under the same monitor (a run
    killed after writing best.pt but before its next model.pt), so that a resume never replaces a
    better best.pt with a worse one."""
    if best is None:
        return record
    theirs = config_from_dict(best.get("config") or {})
    if any(getattr(theirs, k) != getattr(cfg, k) for k in MONITOR_FIELDS) or not best.get("best"):
        return record
    key = PICKS[cfg.pick]
    if record is None or best["best"].get(key, math.inf) < record.get(key, math.inf):
        return dict(best["best"])
    return record


__all__ = ["remove_stale_temp_files", "read_metrics", "write_metrics", "best_payload", "read_best", "newest_best"]


class RunState:
    """The checkpoint side of :class:`tkheur.learning.training.Trainer`: the state it saves, ``best.pt``,
    and the restore of a resumed run (its schedule, sessions, RNG streams and hard-map pool)."""

    def state(self) -> dict:
        self.refresh_ema_bn()
        extra = {"model_train": self.model.state_dict()} if self.ema_model is not None else {}
        return {
            "model": self.eval_model.state_dict(),
            **extra,
            "model_config": self.model.cfg.to_dict(),
            "optimizer": self.opt.state_dict(),
            "step": self.step,
            "rng": {"numpy": self.rng.bit_generator.state, "torch": torch.get_rng_state()},
            "config": {**asdict(self.cfg), "world_size": self.world.world_size},
            "metrics": self.metrics[-1] if self.metrics else {},
            "machine": self.machine,
            "sessions": self.sessions,
            "schedule": self.schedule,
            "best": self.best,
            **({"best_ckpt": self.best_ckpt} if self.best_ckpt is not None else {}),  # best.pt, for a resume without it
            "init": self.init,
            "hard": None if self.data.hard is None else [int(i) for i in self.data.hard],
            **(
                {"hard_visited": torch.from_numpy(np.packbits(self.data.visited, axis=-1))}
                if self.data.visited is not None
                else {}
            ),
        }

    def save(self) -> Path:
        """Write the checkpoint and metrics.csv atomically (rank 0 alone; the others return the path)."""
        path = self.out / "model.pt"
        if not self.world.is_writer:
            return path
        save_checkpoint(path, self.state())
        write_metrics(self.out / "metrics.csv", self.metrics)
        return path

    def keep_if_best(self, m: dict) -> bool:
        """Write ``best.pt`` (the eval weights just validated, no optimizer) when ``m``'s figure of the
        config's ``pick`` (learned-greedy's search cost, or its ratio to optimal-greedy's) is the
        lowest of the run; True if it was."""
        key = PICKS[self.cfg.pick]
        figure = m.get(key, float("nan"))
        if (
            not self.world.is_writer
            or not np.isfinite(figure)
            or (self.best is not None and figure >= self.best.get(key, math.inf))
        ):
            return False
        self.best = {"step": self.step, **{k: float(m[k]) for k in PICKS.values() if k in m}}
        self.best_ckpt = best_payload(self.state(), m)
        save_checkpoint(self.out / "best.pt", self.best_ckpt)
        return True

    def restore_best(self, ckpt: dict, on_disk: Optional[dict]) -> None:
        """After a resume has set ``self.best``: hold the weights behind it (``self.best_ckpt``), from
        ``on_disk`` (the run's ``best.pt``, None where there is none) where it holds that record, else
        from ``ckpt``'s copy, which then rewrites ``best.pt`` (a resume where only model.pt travelled).
        A checkpoint written before model.pt carried that copy cannot give it back: said, and the next
        better validation writes ``best.pt``."""
        path, carried = self.out / "best.pt", ckpt.get("best_ckpt")
        self.best_ckpt = None
        if self.best is None:
            return
        if on_disk is not None and on_disk.get("best") == self.best:
            self.best_ckpt = on_disk
        elif carried is not None and carried.get("best") == self.best:
            self.best_ckpt = carried
            if self.world.is_writer:
                save_checkpoint(path, carried)
            self.say(f"best.pt: step {self.best['step']}'s weights written again from {self.out / 'model.pt'}")
        else:
            self.say(
                f"best.pt: the weights of step {self.best['step']}, the best validation so far, are not in "
                f"{path} nor in model.pt (written before it carried them); the next better validation writes best.pt"
            )

    def _session(self, start: int, end: int) -> dict:
        """One invocation's entry of ``sessions`` (its world size when several processes ran it)."""
        return {"from": start, "to": end, **({"world_size": self.world.world_size} if self.world.distributed else {})}

    def restore(self, ckpt: dict, extend: Optional[str] = None) -> None:
        """Continue ``ckpt``. Its learning-rate schedule continues as planned; a ``--steps`` past its
        end needs ``extend``: "hold" keeps the schedule's last lr for the extra steps, "restart" starts
        a new ``lr_schedule`` segment from the peak lr at the current step (a warm restart). "anneal"
        decays the current lr to ``--steps`` by a cosine, before or past the planned end."""
        self.model.load_state_dict(ckpt.get("model_train", ckpt["model"]))
        if self.ema is not None:
            self.ema.model.load_state_dict(ckpt["model"])
            self.ema.bn_step = int(ckpt["step"])  # the checkpoint's statistics are this step's
        self.opt.load_state_dict(ckpt["optimizer"])
        self.step = int(ckpt["step"])
        old = config_from_dict(ckpt["config"])
        changed = [k for k in RESUMABLE_FIELDS if getattr(old, k) != getattr(self.cfg, k)]
        monitor = [k for k in changed if k in MONITOR_FIELDS]
        on_disk = None if monitor else read_best(self.out / "best.pt")  # read once, for both
        self.best = None if monitor else newest_best(ckpt.get("best"), on_disk, self.cfg)
        self.restore_best(ckpt, on_disk)
        planned = ckpt.get("schedule") or [schedule_segment(0, old.steps, old.lr_schedule, old.lr)]
        self.schedule = extend_schedule(planned, self.step, self.cfg.steps, extend, self.cfg)
        session = self._session(self.step, self.cfg.steps)
        if self.schedule != planned:  # the sitting changed the plan: its card command needs the choice
            session["extend"] = extend
        for k in changed:  # a new monitor or cadence from here on (the card's --val-maps, --eval-every, ...)
            session[k], session[k + "_before"] = getattr(self.cfg, k), getattr(old, k)
        before = ckpt.get("sessions") or [{"from": 0, "to": int(ckpt["config"]["steps"])}]
        self.sessions = [dict(x) for x in before] + [session]
        if self.world.distributed:  # fresh per-rank streams from (seed, rank, step), whatever the old world size
            self.rng = np.random.default_rng(rank_seed(self.cfg.seed, self.world, self.step))
        else:  # one process: the saved stream goes on (rank 0's after a multi-process sitting), exactly
            self.rng.bit_generator.state = ckpt["rng"]["numpy"]  # as an unbroken one-process run draws
        torch.set_rng_state(ckpt["rng"]["torch"])
        self.metrics = read_metrics(self.out / "metrics.csv", self.step) or self.metrics
        self.init = ckpt.get("init")
        hard = ckpt.get("hard")  # the hard pool in force at the checkpoint's step (--hard-maps)
        self.data.hard = np.asarray(hard, np.int64) if hard is not None and self.cfg.hard_maps > 0 else None
        visited = ckpt.get("hard_visited")  # --hard-starts: the cells each hard map's search closed, bit-packed by row
        if visited is not None and self.data.hard is not None and self.cfg.hard_starts:
            self.data.visited = np.unpackbits(visited.numpy(), axis=-1, count=self.shape[1]).astype(bool)
