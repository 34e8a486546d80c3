"""The ``python -m train.bnspread`` command: how much of a checkpoint's validation search cost comes
from the draw of its BatchNorm statistics rather than from its weights.

    python -m train.bnspread checkpoints/shifting_gaps-bd-hard-s1/best.pt [--draws 5] [--batches 4]

With ``--ema`` a run re-estimates the EMA model's BatchNorm statistics on a few training-like
batches before each validation (``--ema-bn recompute``), from an RNG of its step. Picking the step
with the lowest validation search cost (``best.pt``) picks among those draws as well as among
weights. This command validates the checkpoint's weights as the run did (its monitoring maps, its
search cap) with the statistics it holds, then with ``--draws`` fresh draws of ``--batches``
batches each (draw k from the RNG (seed, 0xB5, k)), and prints every figure, their median and range.

``--inputs protocol`` draws the batches as evaluation presents a map instead: train maps with the
protocol's goal in its corner and the centred placement (``TrainingData.protocol_batches``), where
training draws random goals and placements. Both use train maps only.
"""

import argparse
import statistics
import sys
from dataclasses import replace

import numpy as np
import torch

from eval.cli import run_cli
from tkheur.core import runtime
from tkheur.learning.checkpoint import build_model, load_checkpoint
from tkheur.learning.config import config_from_dict, use_amp
from tkheur.learning.data import TrainingData
from tkheur.learning.ema import recompute_bn
from tkheur.learning.monitor import validate


def draw_rng(seed: int, k: int) -> np.random.Generator:
    """The RNG of draw ``k``: apart from the run's own (seed, step, 0xB17) draws."""
    return np.random.default_rng([seed, 0xB5, k])


def count(least: int):
    """An argparse type: an integer of at least ``least``."""

    def parse(text):
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or v < least:
            raise argparse.ArgumentTypeError(f"expected an integer of at least {least}, got {text!r}")
        return v

    return parse


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m train.bnspread", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "checkpoint",
        help="a checkpoint file: OUT/model.pt or OUT/best.pt of python -m train, or a shipped models/NAME.pt",
    )
    p.add_argument("--draws", type=count(1), default=5, help="fresh BatchNorm draws to validate (default 5)")
    p.add_argument(
        "--batches", type=count(1), default=None, help="batches per draw (default: the run's --ema-bn-batches)"
    )
    p.add_argument(
        "--inputs",
        choices=("training", "protocol"),
        default="training",
        help="what the fresh draws are made of: training-like batches (random goals and placements, as the run "
        "draws them) or protocol batches (train maps with the protocol's goal, centred); default training",
    )
    p.add_argument("--data-dir", help="dataset folder (default: the run's, else $TKHEUR_DATA)")
    p.add_argument("--threads", type=count(0), default=0, help="torch CPU threads; 0 means all cores (default 0)")
    args = p.parse_args(argv)
    ckpt = load_checkpoint(args.checkpoint)
    cfg = config_from_dict(ckpt["config"])
    if args.data_dir:
        cfg = replace(cfg, data_dir=args.data_dir)
    batches = args.batches or cfg.ema_bn_batches
    if args.threads:
        torch.set_num_threads(args.threads)
    runtime.init("cpu")
    device = torch.device("cpu")
    amp = use_amp(cfg, device)
    say = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    data = TrainingData(cfg, say=say, with_validation=True)
    model = build_model(ckpt, args.checkpoint)
    stored = validate(model, data.vals, cfg, device)["val_search_cost"]
    print(
        f"{args.checkpoint} (step {ckpt['step']}, {cfg.env}, {sum(len(v.maps) for v in data.vals.values())} "
        "monitoring maps)"
    )
    print(f"stored statistics: search cost {stored:.1f}")
    draw = data.bn_batches if args.inputs == "training" else data.protocol_batches
    costs = []
    for k in range(args.draws):
        recompute_bn(model, draw(draw_rng(cfg.seed, k), batches), device, amp)
        costs.append(validate(model, data.vals, cfg, device)["val_search_cost"])
        print(
            f"draw {k} ({batches} {args.inputs} batches of {cfg.batch_size}): search cost {costs[-1]:.1f}", flush=True
        )
    below = sum(c < stored for c in costs)
    spread = f"median {statistics.median(costs):.1f}, range {min(costs):.1f}-{max(costs):.1f}"
    print(f"{args.draws} draws: {spread}; {below} of {args.draws} below the stored statistics' {stored:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, "train.bnspread"))
