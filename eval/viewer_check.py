"""``python -m eval.viewer_check``: a repeatable look at a recording as a person sees it (rerun's web viewer in headless Chromium, then a screenshot).

The logic and the flags are in ``tkheur.viewercli``.
"""
import sys

from tkheur.cli import run_cli
from tkheur.viewercli import main

if __name__ == "__main__":
    sys.exit(run_cli(main, "eval.viewer_check"))
