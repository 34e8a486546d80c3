"""A training run's files beside its checkpoint: ``metrics.csv`` (one row per validation),
``best.pt`` (eval weights of the lowest validation search cost) and the clean-up of killed writes."""
import csv
import io
from pathlib import Path
from typing import List

from tkheur.learning.checkpoint import save_checkpoint
from tkheur.core.files import atomic_write_text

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


def write_best(path: Path, state: dict, metrics_row: dict) -> None:
    """``best.pt``: the eval weights of ``state`` (a full training state) with the validation row that
    chose them; no optimizer or rng, marked ``eval_only`` (it ships, it does not resume)."""
    keep = {k: state[k] for k in BEST_KEYS}
    save_checkpoint(path, {**keep, "metrics": metrics_row, "sessions": [dict(x) for x in state["sessions"]], "eval_only": True})


__all__ = ["remove_stale_temp_files", "read_metrics", "write_metrics", "write_best"]
