"""Train the heuristic CNN: ``python -m train --env forest [--target bd|sparse|sparse-td] ...``."""
from eval.cli import run_cli
from tkheur.learning.distributed import exit_process
from train.main import main

if __name__ == "__main__":
    exit_process(run_cli(main, "train"))
