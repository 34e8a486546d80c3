"""The ``python -m train.seeds`` command: the seeds of one recipe, side by side.

    python -m train.seeds checkpoints/seeds-forest-sparse-s0 checkpoints/seeds-forest-sparse-s1 ... [--limit N]

Each RUN is a folder of ``python -m train`` with ``--selection true``; the runs must differ in their
seed only (``tkheur.zoo.seeds``). For each run, its ``best.pt`` (the run's own pick on the selection
split) is evaluated with learned-greedy beside optimal-greedy on the selection split and on the
validation split of its env. Printed: per seed, both ratios (mean search cost over optimal-greedy's)
and the validation tail (per-map median, 90th percentile and worst map); then mean ± sd over seeds
on each split, and the seed that ships, chosen on the selection split alone. ``--out FILE.json``
keeps the figures; kept as ``models/seeds/ENV-TARGET.json``, they make RESULTS.md's table of seeds.

    python -m train.seeds checkpoints/seeds-forest-sparse-s2 --add models/seeds/forest-sparse.json

adds a seed that ended in a later sitting to that record (the earlier seeds' ``best.pt`` need not be
there any more): only the new run is read, it must be of the record's recipe and a new seed, and the
record is written again with the spread over all seeds and the seed that ships chosen again.
"""

import argparse
import sys

from eval.cli import UsageError, run_cli, show_progress


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m train.seeds", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("runs", nargs="+", help="run folders of one recipe, one per seed")
    p.add_argument("--data-dir", help="dataset folder (default $TKHEUR_DATA)")
    p.add_argument("--limit", type=int, help="only the first N maps of each split (default: all)")
    p.add_argument("--cnn-backend", default="auto", help="the CNN backend of learned-greedy (default auto)")
    p.add_argument("--out", help="also write the figures to this JSON file")
    p.add_argument("--add", metavar="RECORD", help="a record of earlier seeds of this recipe (a --out file): read "
                   "only RUNS, the new seeds, and write the record of all (to RECORD, or to --out)")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    args = p.parse_args(argv)
    if args.limit is not None and args.limit < 1:
        raise UsageError(f"--limit: must be at least 1, got {args.limit}")
    show_progress(args.quiet)

    from tkheur.core import runtime
    from tkheur.core.files import atomic_write_json
    from tkheur.core.progress import LOG
    from tkheur.grid.maps import data_dir
    from tkheur.zoo import seeds

    root = data_dir(args.data_dir)
    if root is None:
        raise UsageError("--data-dir: seeds are read on the dataset's selection and validation splits; give the "
                         "dataset folder (or set TKHEUR_DATA)")  # fmt: skip
    record = None
    if args.add:
        record = read_record(args.add)
    runs = seeds.read_runs(args.runs, None if record is None else seeds.record_recipe(record, args.add))
    if record is not None:  # before the reading, not after it
        seeds.check_addable(record, runs, args.limit)
    runtime.ensure_init()
    table = {split: [] for split in seeds.SPLITS}
    for r in runs:
        LOG.info(f"seeds: {r.run.name} (seed {r.seed}, step {r.step}) on the {' and '.join(seeds.SPLITS)} splits")
        for split, figs in seeds.evaluate_seed(r, root, seeds.SPLITS, args.limit, args.cnn_backend).items():
            table[split].append(figs)
    command = " ".join(["python -m train.seeds", *args.runs] + (["--limit", str(args.limit)] if args.limit else []))
    if record is not None:
        command += f" --add {args.add}"
        out = seeds.add_to_record(record, runs, table, command, args.limit)
        runs, table = seeds.record_runs(out)
    else:
        out = seeds.seeds_record(runs, table, command, args.limit)
    print(f"{runs[0].env} {runs[0].target}, {len(runs)} seeds, learned-greedy under --cnn-backend {args.cnn_backend}")
    print(seeds.format_seeds(runs, table))
    if args.out or args.add:
        atomic_write_json(args.out or args.add, out)
    return 0


def read_record(path) -> dict:
    """The seeds record at ``path`` (``--add``); a one-line UsageError when it is missing or not one."""
    import json
    from pathlib import Path

    from tkheur.zoo.seeds import SPLITS

    try:
        record = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise UsageError(f"--add: cannot read a seeds record at {path} ({e.__class__.__name__})") from None
    if not isinstance(record, dict) or not {"env", "target", "runs", "command", *SPLITS} <= set(record):
        raise UsageError(f"--add: {path} is not a seeds record of python -m train.seeds --out")
    return record


if __name__ == "__main__":
    sys.exit(run_cli(main, "train.seeds"))
