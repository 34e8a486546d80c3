"""The ``python -m train.compare`` command: the learning curves of runs side by side.

    python -m train.compare runs/gaps_and_forest-bd runs/gaps_and_forest-bd-grad10 [--column val_search_cost]

Prints, at every step that all runs validated, each run's ``--column`` from its ``metrics.csv`` (the
runs must share their monitoring maps for the figures to compare), then per run: the best value
and its step, and the median over the common steps. Runs are compared at equal steps only.

    python -m train.compare checkpoints/shifting_gaps-bd-hard-s1 --pick-by train_ratio_mean

``--pick-by COLUMN`` adds, per run, the step a checkpoint pick on COLUMN (its lowest value) would
choose and ``--column`` at that step: with ``train_ratio_mean`` (the ``--hard-maps`` scoring of the
train maps), what a pick that never sees the monitoring maps would read on them. A row between two scorings
repeats the last one's figure, so of equal values the earliest step (the scored one) is picked,
and a schedule's last step, which is not scored, is never picked for its own figure. With it, one
run is enough.
"""

import argparse
import math
import statistics
import sys
from pathlib import Path

from eval.cli import UsageError, run_cli
from tkheur.learning.runstate import read_metrics


def read_curves(run: Path, columns: dict) -> dict:
    """{flag: {step: value}} of each column in ``columns`` ({flag: column}, the flag naming the
    option that gave it in the error for a missing one) from ``run``/metrics.csv, read once with
    :func:`tkheur.learning.runstate.read_metrics` (rows without a value are left out)."""
    path = run / "metrics.csv" if run.is_dir() else run
    if not path.is_file():
        raise UsageError(f"{run}: no metrics.csv")
    try:
        rows = read_metrics(path, upto=math.inf)
    except (KeyError, ValueError) as e:
        raise UsageError(f"{path}: not a training metrics.csv ({e})") from None
    have = list(dict.fromkeys(k for r in rows for k in r))
    out = {}
    for flag, column in columns.items():
        if rows and column not in have:
            raise UsageError(f"{flag}: {path} has no column {column!r}; it has {', '.join(have)}")
        out[flag] = {r["step"]: r[column] for r in rows if column in r}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m train.compare", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("runs", nargs="+", help="run folders (with metrics.csv) or metrics.csv files")
    p.add_argument(
        "--column", default="val_search_cost", help="metrics.csv column to compare (default val_search_cost)"
    )
    p.add_argument("--up-to", type=int, default=None, metavar="STEP", help="only steps up to this one")
    p.add_argument(
        "--pick-by",
        default=None,
        metavar="COLUMN",
        help="also print, per run, --column at the step with the lowest COLUMN (e.g. train_ratio_mean)",
    )
    args = p.parse_args(argv)
    if len(args.runs) < (1 if args.pick_by else 2):
        raise UsageError("runs: give at least two runs to compare (or one with --pick-by)")
    wanted = {"--column": args.column, **({"--pick-by": args.pick_by} if args.pick_by else {})}
    read = [read_curves(Path(r), wanted) for r in args.runs]
    curves = [c["--column"] for c in read]
    picks = [c["--pick-by"] for c in read] if args.pick_by else None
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
    for i, (n, c) in enumerate(zip(names, curves)):
        vals = [c[s] for s in steps]
        best = min(steps, key=lambda s: c[s])
        line = (
            f"{n}: best {c[best]:,.1f} at step {best}; median {statistics.median(vals):,.1f} over the {len(steps)} "
            "common steps "
            f"({steps[0]}-{steps[-1]})"
        )
        if picks is not None:
            pickable = [s for s in steps if s in picks[i]]
            if pickable:
                chosen = min(pickable, key=lambda s: (picks[i][s], s))  # the earliest of equal values
                line += (
                    f"; picked by lowest {args.pick_by} ({picks[i][chosen]:,.3g}, {len(pickable)} steps): "
                    f"{c[chosen]:,.1f} at step {chosen}"
                )
            else:
                line += f"; no common step has {args.pick_by}"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, "train.compare"))
