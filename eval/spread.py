"""``python -m eval.spread RESULTS.json [--methods a,b]``: the per-map spread of a saved evaluation.

For each env and learned method (sail-greedy too) of a ``python -m eval --out`` file: the median,
90th percentile and worst of its search cost over optimal-greedy's on the same map, the share of
maps within 1.3x, and the share of its expansions spent on its worst 10% of maps. Nothing is searched.
"""

import argparse
import json
import sys
from pathlib import Path

from eval.cli import UsageError, run_cli
from tkheur.evaluation.report import format_spread


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m eval.spread", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("results", help="a results file of python -m eval --out (with its per-map rows)")
    p.add_argument("--methods", help="comma-separated methods (default: every learned one and sail-greedy)")
    args = p.parse_args(argv)
    path = Path(args.results)
    try:
        results = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise UsageError(f"results: {path} is not a readable results file ({str(e).splitlines()[0][:120]})") from None
    if "maps" not in results:
        raise UsageError(f"results: {path} has no per-map rows (write it with python -m eval --out)")
    print(format_spread(results, args.methods.split(",") if args.methods else None))
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, "eval.spread"))
