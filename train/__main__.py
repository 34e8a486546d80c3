"""Train the heuristic CNN: ``python -m train --env forest [--target bd|sparse|sparse-td] ...``."""
import sys

from tkheur.cli import run_cli
from tkheur.traincli import main

if __name__ == "__main__":
    sys.exit(run_cli(main, "train"))
