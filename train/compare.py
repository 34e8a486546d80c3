"""Learning curves side by side: ``python -m train.compare RUN RUN [...]`` (see ``tkheur.comparecli``)."""
import sys

from tkheur.cli import run_cli
from tkheur.comparecli import main

if __name__ == "__main__":
    sys.exit(run_cli(main, "train.compare"))
