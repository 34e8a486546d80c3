"""Benchmarks of training and inference, printed as figures (medians over steps).

    python -m train.bench [--data-dir DIR] [--env forest] [--steps 8]

- seconds per training step at batch 32, split into target generation (per target kind), features,
  and the CNN's forward + backward + Adam step (float32 and bfloat16 autocast);
- CNN inference ms at 224x224, batch 1 (float32, eval mode).
"""

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time

import torch

import tkheur
from eval.cli import run_cli
from tkheur.learning.config import TrainConfig, cpu_has_bf16
from tkheur.learning.training import Trainer

STEP_OPTIONS = ("eager", "fused-adam", "compile", "canvas-208")


def step_options(batch: int, steps: int) -> int:
    """Median ms of one CNN training step (bf16 autocast where the CPU has it) per option; the options
    take turns, step by step, so machine noise hits them alike. Prints ratios to eager."""
    from tkheur.learning.model import HeuristicNet

    bf16 = cpu_has_bf16()
    runs = {}
    for opt in STEP_OPTIONS:
        torch.manual_seed(0)
        model = HeuristicNet().to(memory_format=torch.channels_last)
        adam = torch.optim.Adam(model.parameters(), lr=1e-3, fused=opt == "fused-adam")
        fwd = torch.compile(model) if opt == "compile" else model
        S = 208 if opt == "canvas-208" else 224
        x = torch.rand(batch, 3, S, S).to(memory_format=torch.channels_last)  # (B, 3, S, S)
        tgt = torch.rand(batch, S, S)

        def step(fwd=fwd, adam=adam, x=x, tgt=tgt):
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                y = fwd(x)  # (B, S, S)
            loss = ((y - tgt) ** 2).mean()
            adam.zero_grad(set_to_none=True)
            loss.backward()
            adam.step()

        t0 = time.perf_counter()
        step()
        step()
        print(f"  {opt}: warm-up (2 steps, compilation included) {time.perf_counter() - t0:.1f} s", flush=True)
        runs[opt] = (step, [])
    for _ in range(steps):
        for opt, (step, ts) in runs.items():
            t0 = time.perf_counter()
            step()
            ts.append(time.perf_counter() - t0)
    base = statistics.median(runs["eager"][1])
    for opt, (_, ts) in runs.items():
        med = statistics.median(ts)
        print(f"CNN step, batch {batch}, {opt:10s}: {1e3 * med:.0f} ms (median of {steps}), {base / med:.2f}x eager")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m train.bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--data-dir", help="dataset folder (default $TKHEUR_DATA; none: generated maps)")
    p.add_argument("--env", default="forest")
    p.add_argument("--steps", type=int, default=8, help="timed steps per figure (default 8; one warm-up step first)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument(
        "--step-options",
        action="store_true",
        help="only the CNN step (forward, backward, Adam) at batch --batch-size under each speed option, "
        "interleaved in one run: eager, fused Adam, torch.compile, canvas 208",
    )
    p.add_argument("--threads", type=int, default=0, help="torch threads (default: all cores)")
    args = p.parse_args(argv)
    if args.steps < 1 or args.batch_size < 1:
        raise ValueError("--steps and --batch-size must be >= 1")
    if args.threads:
        torch.set_num_threads(args.threads)
    tkheur.init("cpu")
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, "
        f"bf16 CPU: {cpu_has_bf16()}"
    )
    if args.step_options:
        return step_options(args.batch_size, args.steps)
    quiet = lambda *_: None  # noqa: E731
    with tempfile.TemporaryDirectory() as tmp:
        for target in ("bd", "sparse", "sparse-td"):
            for amp in ("off", "on"):
                if amp == "on" and not cpu_has_bf16():
                    continue
                cfg = TrainConfig(
                    env=args.env,
                    target=target,
                    batch_size=args.batch_size,
                    data_dir=args.data_dir,
                    out=tmp,
                    device="cpu",
                    amp=amp,
                    val_maps=1,
                    generated_maps=64,
                )
                t = Trainer(cfg, say=quiet)
                t.train_step()  # warm-up
                steps = []
                for _ in range(args.steps):
                    before = dict(t.timing)
                    t0 = time.perf_counter()
                    t.train_step()
                    total = time.perf_counter() - t0
                    steps.append((total, *(t.timing[k] - before[k] for k in ("targets", "features", "model", "td"))))
                med = [statistics.median(col) for col in zip(*steps)]
                cnn = med[3] - med[4]  # the TD sweep runs inside the loss; count it apart
                gen = med[1] + med[2] + med[4]
                print(
                    f"step, batch {args.batch_size}, {target:9s}, {'bf16' if amp == 'on' else 'fp32'}: {med[0]:.3f} s"
                    f"  (targets {1e3 * med[1]:.0f} ms, features {1e3 * med[2]:.0f} ms, TD {1e3 * med[4]:.0f} ms,"
                    f" CNN fwd+bwd+step {1e3 * cnn:.0f} ms; target generation {100 * gen / med[0]:.0f}% of the step)"
                )
        model = t.model.eval()
        x = torch.zeros(1, 3, 224, 224).to(memory_format=torch.channels_last)
        with torch.inference_mode():
            for _ in range(3):
                model(x)
            ts = []
            for _ in range(30):
                t0 = time.perf_counter()
                model(x)
                ts.append((time.perf_counter() - t0) * 1e3)
        print(f"CNN inference, 224x224, batch 1, fp32: {statistics.median(ts):.2f} ms (median of 30)")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, "train.bench"))
