"""BatchNorm draws of a checkpoint: ``python -m train.bnspread CKPT`` (see ``tkheur.bnspreadcli``)."""
import sys

from tkheur.bnspreadcli import main
from tkheur.cli import run_cli

if __name__ == "__main__":
    sys.exit(run_cli(main, "train.bnspread"))
