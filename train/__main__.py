"""Train the heuristic CNN: ``python -m train --env forest [--target bd|sparse|sparse-td] ...``."""
from tkheur.cli import run_cli
from tkheur.distributed import exit_process
from tkheur.traincli import main

if __name__ == "__main__":
    exit_process(run_cli(main, "train"))
