"""Scale benchmark: one large map through the whole pipeline, with time and peak memory.

    python -m eval.scale [--size 2048] [--env forest] [--model PATH] [--seed 0]

Each stage runs in a fresh process so that its peak resident memory is its own; then the whole
pipeline (features -> CNN -> every planner) runs in one process for the total peak. The map is a
generated ``--env`` map of ``--size`` cells a side (geometry scaled up); start (0, 0), goal (N-1, N-1).
A last stage walls the goal off: every planner must end with found=False.
"""

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import numpy as np

from eval.cli import run_cli

STAGES = (
    "features",
    "cost_to_go",
    "cnn",
    "optimal-greedy",
    "euclid-greedy",
    "euclid-greedy-noreopen",
    "euclid-astar",
    "octile-astar",
    "dijkstra",
    "learned-greedy",
    "unreachable",
)


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_stages(stages, size, env, model, seed):
    import tkheur
    from tkheur.grid.generators import generate_map
    from tkheur.learning.features import canvas_shape, centred_features
    from tkheur.learning.model import HeuristicNet

    tkheur.init("cpu")
    free = generate_map(env, np.random.default_rng(seed), size)
    s, g = (0, 0), (size - 1, size - 1)
    free[s] = free[g] = True
    base = peak_mib()
    out = {}
    cache = {}

    def heuristic():
        if "h" not in cache:
            from tkheur.learning.heuristic import LearnedHeuristic

            untrained = HeuristicNet()  # no --model: the architecture's cost with random weights
            src = model or {
                "model": untrained.state_dict(),
                "model_config": untrained.cfg.to_dict(),
                "config": {},
                "step": 0,
            }
            cache["h"] = LearnedHeuristic(src, backend="eager")(free, s, g)[0]
        return cache["h"]

    for stage in stages:
        t = time.perf_counter()
        info = {}
        if stage == "features":
            canvas = canvas_shape(free.shape)
            x = centred_features(free[None], [g], canvas)[0]
            info["shape"] = list(x.shape)
        elif stage == "cost_to_go":
            c = tkheur.cost_to_go(free, g)
            info["reachable"] = bool(np.isfinite(c[s]))
        elif stage == "cnn":
            info["shape"] = list(heuristic().shape)
        elif stage == "unreachable":
            cut = free.copy()
            cut[:, size // 2 : size // 2 + 8] = False
            found = {}
            for name, (pl, h, ro) in {
                "dijkstra": ("dijkstra", "zero", True),
                "euclid-astar": ("astar", "euclid", True),
                "euclid-greedy": ("greedy", "euclid", True),
                "euclid-greedy-noreopen": ("greedy", "euclid", False),
            }.items():
                r = tkheur.plan(cut, s, g, pl, h, reopen=ro)
                found[name] = [r.found, r.expanded]
            info["found, expanded"] = found
        else:
            spec = {
                "optimal-greedy": ("greedy", "optimal", True),
                "euclid-greedy": ("greedy", "euclid", True),
                "euclid-greedy-noreopen": ("greedy", "euclid", False),
                "euclid-astar": ("astar", "euclid", True),
                "octile-astar": ("astar", "octile", True),
                "dijkstra": ("dijkstra", "zero", True),
                "learned-greedy": ("greedy", None, True),
            }[stage]
            h = heuristic() if spec[1] is None else spec[1]
            t = time.perf_counter()  # the heuristic map is the cnn stage's cost
            r = tkheur.plan(free, s, g, spec[0], h, reopen=spec[2])
            info.update(found=r.found, expanded=r.expanded, cost=round(r.cost, 2))
        out[stage] = dict(seconds=round(time.perf_counter() - t, 3), peak_mib=round(peak_mib(), 1), **info)
    out["_baseline_peak_mib"] = round(base, 1)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m eval.scale", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--size", type=int, default=2048)
    p.add_argument("--env", default="forest")
    p.add_argument("--model", help="checkpoint for the CNN and learned-greedy (default: untrained weights)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stage", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.size < 16:
        raise ValueError(f"--size: must be at least 16, got {args.size}")
    if args.stage:
        print(json.dumps(run_stages(args.stage.split(","), args.size, args.env, args.model, args.seed)))
        return 0
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores; map: generated {args.env}, {args.size}x{args.size}; "
        f"CNN: {args.model or 'untrained weights'}"
    )
    print("stage                   seconds   peak RSS MiB (own process)   result")

    def child(stages):
        cmd = [
            sys.executable,
            "-m",
            "eval.scale",
            "--size",
            str(args.size),
            "--env",
            args.env,
            "--seed",
            str(args.seed),
            "--stage",
            ",".join(stages),
        ]
        if args.model:
            cmd += ["--model", args.model]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise ValueError(
                f"stage {stages}: failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}"
            )
        return json.loads(r.stdout.strip().splitlines()[-1])

    for stage in STAGES:
        res = child([stage])
        r = res[stage]
        extra = {k: v for k, v in r.items() if k not in ("seconds", "peak_mib")}
        print(
            f"{stage:22s} {r['seconds']:8.3f}   {r['peak_mib']:10.1f} (start {res['_baseline_peak_mib']:.0f})      "
            f"{extra}"
        )
    whole = child(
        ["features", "cost_to_go", "cnn"]
        + [s for s in STAGES if s not in ("features", "cost_to_go", "cnn", "unreachable")]
    )
    total = sum(v["seconds"] for k, v in whole.items() if not k.startswith("_"))
    peak = max(v["peak_mib"] for k, v in whole.items() if not k.startswith("_"))
    print(
        f"whole pipeline in one process: {total:.1f} s, peak RSS {peak:.0f} MiB ({peak / 1024:.2f} GiB; target < 4 GiB)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, "eval.scale"))
