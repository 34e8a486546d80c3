"""``python -m eval.bench``: benchmarks of the planning core, printed as figures (not timed tests).

The logic and the flags are in ``tkheur.benchcli``.
"""
import sys

from tkheur.benchcli import main
from tkheur.cli import run_cli

if __name__ == "__main__":
    sys.exit(run_cli(main, "eval.bench"))
