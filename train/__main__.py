"""Train the heuristic CNN: ``python -m train --env forest [--target bd|sparse|sparse-td] ...``."""

from eval.cli import run_cli
from train.main import exit_process, main

if __name__ == "__main__":
    exit_process(run_cli(main, "train"))
