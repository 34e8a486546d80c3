"""``python -m eval.scale``: scale benchmark: one large map through the whole pipeline, with time and peak memory.

The logic and the flags are in ``tkheur.scalecli``.
"""
import sys

from tkheur.cli import run_cli
from tkheur.scalecli import main

if __name__ == "__main__":
    sys.exit(run_cli(main, "eval.scale"))
