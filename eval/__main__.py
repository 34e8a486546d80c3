"""Evaluate planners over the maps of each environment and print the paper's tables beside ours.

python -m eval [--data-dir DIR] [--split validation] [--envs forest,mazes] [--methods ...]
               [--limit N] [--out results.json]
"""

import sys

from eval.cli import run_cli
from eval.main import main

if __name__ == "__main__":
    sys.exit(run_cli(main, "eval"))
