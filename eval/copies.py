"""``python -m eval.copies [--data-dir DIR] [--envs ...]``: the validation maps whose grid equals a
train map's, per env, and how many are left (``python -m eval --no-train-copies`` evaluates those)."""

import argparse
import sys

from eval.cli import UsageError, parse_list, run_cli
from tkheur.core.files import absolute
from tkheur.grid.maps import ENVS, data_dir, dataset_files, train_copies


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m eval.copies", description=__doc__)
    p.add_argument("--data-dir", help="dataset folder (default $TKHEUR_DATA)")
    p.add_argument("--envs", default=",".join(ENVS), help="comma-separated environments (default: all 8)")
    p.add_argument("--list", action="store_true", help="also print each copy as VALIDATION=TRAIN")
    args = p.parse_args(argv)
    envs = parse_list(args.envs, ENVS, "--envs")
    root = data_dir(absolute(args.data_dir))
    if root is None:
        raise UsageError("--data-dir: the copies are in the real dataset; pass --data-dir or set $TKHEUR_DATA")
    print("| env | validation maps | copies of a train map | left |")
    print("|---|---|---|---|")
    pairs = {}
    for env in envs:
        n = len(dataset_files(root, env, "validation"))
        pairs[env] = train_copies(root, env)
        print(f"| {env} | {n} | {len(pairs[env])} | {n - len(pairs[env])} |")
    if args.list:
        for env, c in pairs.items():
            print(f"{env}: " + " ".join(f"{v}={t}" for v, t in c.items()))
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, "eval.copies"))
