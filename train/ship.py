"""Ship trained runs: ``python -m train.ship runs/forest-sparse [...]`` (fp16 weights + model card under models/)."""
import sys

from tkheur.cli import run_cli
from tkheur.shipcli import main

if __name__ == "__main__":
    sys.exit(run_cli(main, "train.ship"))
