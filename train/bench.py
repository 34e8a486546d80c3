"""``python -m train.bench``: benchmarks of training and inference, printed as figures (medians over steps).

The logic and the flags are in ``tkheur.trainbenchcli``.
"""
import sys

from tkheur.cli import run_cli
from tkheur.trainbenchcli import main

if __name__ == "__main__":
    sys.exit(run_cli(main, "train.bench"))
