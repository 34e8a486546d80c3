"""``python -m eval.reexpansions``: how much of a method's search cost is re-expansion, map by map.

The logic and the flags are in ``tkheur.reexpansioncli``.
"""
import sys

from tkheur.cli import run_cli
from tkheur.reexpansioncli import main

if __name__ == "__main__":
    sys.exit(run_cli(main, "eval.reexpansions"))
