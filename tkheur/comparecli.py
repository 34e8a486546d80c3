"""The ``python -m train.compare`` command: the learning curves of runs side by side.

    python -m train.compare checkpoints/gaps_and_forest-bd checkpoints/gaps_and_forest-bd-grad10 [--column val_search_cost]

Prints, at every step that all runs validated, each run's ``--column`` from its ``metrics.csv`` (the
runs must share their monitoring maps for the figures to compare), then per run: the best value
and its step, and the median over the common steps. Runs are compared at equal steps only.
"""
import argparse
import csv
import statistics
from pathlib import Path

from tkheur.cli import UsageError


def read_curve(run: Path, column: str) -> dict:
    """{step: value} of ``column`` in ``run``/metrics.csv (rows without a value are left out)."""
    path = run / "metrics.csv" if run.is_dir() else run
    if not path.is_file():
        raise UsageError(f"{run}: no metrics.csv")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if rows and column not in rows[0]:
        raise UsageError(f"--column: {path} has no column {column!r}; it has {', '.join(rows[0])}")
    out = {}
    for r in rows:
        try:
            out[int(r["step"])] = float(r[column])
        except (TypeError, ValueError):
            continue
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m train.compare", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run folders (with metrics.csv) or metrics.csv files")
    p.add_argument("--column", default="val_search_cost", help="metrics.csv column to compare (default val_search_cost)")
    p.add_argument("--up-to", type=int, default=None, metavar="STEP", help="only steps up to this one")
    args = p.parse_args(argv)
    if len(args.runs) < 2:
        raise UsageError("runs: give at least two runs to compare")
    curves = [read_curve(Path(r), args.column) for r in args.runs]
    steps = sorted(set.intersection(*(set(c) for c in curves)))
    if args.up_to is not None:
        steps = [s for s in steps if s <= args.up_to]
    if not steps:
        raise UsageError("runs: no step that every run validated")
    names = [Path(r).name if Path(r).is_dir() else Path(r).parent.name for r in args.runs]
    print("| step | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for s in steps:
        print(f"| {s} | " + " | ".join(f"{c[s]:,.1f}" for c in curves) + " |")
    print()
    for n, c in zip(names, curves):
        vals = [c[s] for s in steps]
        best = min(steps, key=lambda s: c[s])
        print(f"{n}: best {c[best]:,.1f} at step {best}; median {statistics.median(vals):,.1f} over the {len(steps)} common steps "
              f"({steps[0]}-{steps[-1]})")
    return 0
