"""Planted bugs: each must make at least one test fail, with and without the real data.

``python -m tests.mutants [--data DIR] [--only NAME]`` copies the checkout (its tracked files) to a
temporary folder once per planted bug, plants the bug (one exact text replacement), runs the tests
that guard that area (``pytest -x``), and prints whether they caught it. Without ``--data`` the tests
run with no dataset (``TKHEUR_DATA`` unset), as on a user's machine. Exit code 1 if any bug was missed.
Not collected by pytest (the name does not start with ``test_``).
"""

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple, Tuple

ROOT = Path(__file__).resolve().parents[1]


class Mutant(NamedTuple):
    """One planted bug: in ``path``, ``old`` becomes ``new``; ``tests`` are the pytest targets that guard it."""

    name: str
    path: str
    old: str
    new: str
    tests: Tuple[str, ...]


SEARCH = ("tests/test_search.py", "tests/test_kernels.py")
LEARN = ("tests/test_exact.py", "tests/test_learning.py")
EVAL = ("tests/test_exact.py", "tests/test_eval_cli.py")

MUTANTS = (
    Mutant(
        "reopen inverted",
        "kernels/searchparts.py",
        "if ng < gx and (reopen != 0 or closed != 1):",
        "if ng < gx and (reopen == 0 or closed != 1):",
        SEARCH,
    ),
    Mutant(
        "an older query's cell taken for this one's",
        "kernels/searchparts.py",
        "if (word >> sio.STAMP_SHIFT) == stamp:",
        "if (word >> sio.STAMP_SHIFT) <= stamp:",
        SEARCH,
    ),
    Mutant(
        "heap ties not broken by push order",
        "kernels/heap.py",
        "return ti.cast(ka < kb, ti.i32) | (ti.cast(ka == kb, ti.i32) & ti.cast(pa < pb, ti.i32))",
        "return ti.cast(ka < kb, ti.i32)",
        SEARCH,
    ),
    Mutant(
        "every move costs 1",
        "kernels/common.py",
        "COSTS = (1.0, 1.0, 1.0, 1.0, math.sqrt(2.0), math.sqrt(2.0), math.sqrt(2.0), math.sqrt(2.0))",
        "COSTS = (1.0,) * 8",
        SEARCH,
    ),
    Mutant(
        "BD sweep without diagonals",
        "kernels/costtogo.py",
        "for dc in ti.static(range(-1, 2)):",
        "for dc in ti.static(range(0, 1)):",
        SEARCH,
    ),
    Mutant(
        "sparse labels shifted by one vertex",
        "tkheur/learning/targets.py",
        "target[b, p[:, 0], p[:, 1]] = path_cost_to_go(p)",
        "target[b, p[:, 0], p[:, 1]] = np.roll(path_cost_to_go(p), 1)",
        LEARN,
    ),
    Mutant(
        "checkpoints unpickled",
        "tkheur/learning/checkpoint.py",
        "weights_only=True)",
        "weights_only=False)",
        ("tests/test_bad_input.py", "tests/test_crash.py"),
    ),
    Mutant(
        "loss ignores the mask",
        "tkheur/learning/training.py",
        "cell_loss(pred - tgt, cfg.loss, cfg.huber_delta / cfg.target_scale) * weight",
        "cell_loss(pred - tgt, cfg.loss, cfg.huber_delta / cfg.target_scale) * torch.ones_like(weight)",
        LEARN,
    ),
    Mutant(
        "TD term never applied",
        "tkheur/learning/training.py",
        'if cfg.target == "sparse-td" and cfg.td_lambda > 0:',
        'if cfg.target == "sparse_td" and cfg.td_lambda > 0:',
        LEARN,
    ),
    Mutant(
        "failed searches dropped",
        "tkheur/evaluation/protocol.py",
        "failed = [r for r in rs if r.solvable and not r.found]",
        "failed = []",
        EVAL,
    ),
    Mutant(
        "EDT chunks skip a column",
        "kernels/distance.py",
        "ti.min(W, c0 + LINES))",
        "ti.min(W, c0 + LINES - 1))",
        ("tests/test_kernels.py", "tests/test_learning.py"),
    ),
    Mutant(
        "EDT parabolas meet at the wrong point",
        "kernels/distance.py",
        "d = 2 * (q - p)",
        "d = q - p",
        ("tests/test_kernels.py", "tests/test_learning.py"),
    ),
    Mutant(
        "goal channel scaled by 50", "tkheur/learning/features.py", "GOAL_SCALE = 100.0", "GOAL_SCALE = 50.0", LEARN
    ),
    Mutant(
        "mazes start and goal swapped",
        "tkheur/grid/maps.py",
        "return (H - 1, 0), (0, W - 1)",
        "return (0, W - 1), (H - 1, 0)",
        EVAL,
    ),
    Mutant(
        "focal search without its bound",
        "kernels/focal.py",
        "if sp.closed_of(work, cells, top) == 2:",
        "if sp.closed_of(work, cells, top) == 3:",
        SEARCH,
    ),
    Mutant("Gauss-Seidel in one order only", "kernels/costtogo.py", "down = (p % 4) < 2", "down = True", SEARCH),
    Mutant(
        "EMA weights swapped",
        "tkheur/learning/ema.py",
        "e.mul_(d).add_(p.detach(), alpha=1 - d)",
        "e.mul_(1 - d).add_(p.detach(), alpha=d)",
        LEARN,
    ),
    Mutant(
        "cosine schedule without its floor",
        "tkheur/learning/config.py",
        "(0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * t)))",
        "(0.5 * (1 + math.cos(math.pi * t)))",
        LEARN,
    ),
    Mutant(
        "warmup ramp off by a step", "tkheur/learning/config.py", '(k + 1) / seg["warmup"]', 'k / seg["warmup"]', LEARN
    ),
    Mutant(
        "goal residual dropped",
        "tkheur/learning/model.py",
        "y = y + self.cfg.goal_residual * x[:, 2].float()",
        "y = y + 0 * x[:, 2].float()",
        LEARN,
    ),
    Mutant(
        "BatchNorm fold leaves transposed convs unscaled",
        "tkheur/learning/model.py",
        "w = conv.weight.detach().float() * s.view(1, -1, 1, 1)",
        "w = conv.weight.detach().float()",
        LEARN,
    ),
    Mutant(
        "the edge rule cuts corners always",
        "kernels/common.py",
        "if ti.static(not corner_cutting and dr != 0 and dc != 0):",
        "if ti.static(False):",
        SEARCH,
    ),
)


def run(m: Mutant, data, timeout: int) -> Tuple[bool, float, str]:
    """(caught, seconds, the first failing test or the tail of pytest's output)."""
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    with tempfile.TemporaryDirectory(prefix="tkheur-mutant-") as tmp:
        for f in files:
            src, dst = ROOT / f, Path(tmp) / f
            if src.is_file() and not f.startswith(("checkpoints/", "docs/img/")):
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, dst)
        target = Path(tmp) / m.path
        text = target.read_text()
        if text.count(m.old) != 1:
            raise SystemExit(
                f"mutants: {m.name}: the text to replace occurs {text.count(m.old)} times in {m.path}, expected once"
            )
        target.write_text(text.replace(m.old, m.new))
        env = {k: v for k, v in os.environ.items() if k != "TKHEUR_DATA"}
        env["TKHEUR_MODELS"] = str(ROOT / "models")
        if data:
            env["TKHEUR_DATA"] = str(Path(data).resolve())
        env["PYTHONPATH"] = tmp
        t0 = time.perf_counter()
        try:
            p = subprocess.run(
                [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *m.tests],
                cwd=tmp,
                env=env,
                capture_output=True,
                text=True,
                timeout=timeout,
            )
        except subprocess.TimeoutExpired:
            return (
                True,
                time.perf_counter() - t0,
                f"timed out after {timeout} s (counts as caught: the suite does not pass)",
            )
        dt = time.perf_counter() - t0
        failed = [ln for ln in p.stdout.splitlines() if ln.startswith("FAILED") or ln.startswith("ERROR")]
        return (
            p.returncode not in (0, 5),
            dt,
            (failed[0] if failed else p.stdout.strip().splitlines()[-1] if p.stdout.strip() else p.stderr[-200:]),
        )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.mutants", description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="run the tests with this dataset folder as TKHEUR_DATA (default: none)")
    ap.add_argument("--only", help="the planted bugs whose name contains this text")
    ap.add_argument("--timeout", type=int, default=900, help="seconds per planted bug (default 900)")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTANTS if args.only is None or args.only in m.name]
    if not chosen:
        raise SystemExit(f"--only: no planted bug matches {args.only!r}")
    missed = 0
    print(f"planted bugs, tests {'with data ' + args.data if args.data else 'without data'}:")
    for m in chosen:
        caught, dt, what = run(m, args.data, args.timeout)
        missed += not caught
        print(f"  {'caught' if caught else 'MISSED'}  {m.name:40s} {dt:6.0f} s  {what}", flush=True)
    print(f"{len(chosen) - missed} of {len(chosen)} caught")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
