"""Benchmarks of the planning core, printed as figures (not timed tests).

    python -m eval.bench [--data-dir DIR] [--env forest] [--maps 100] [--repeats 5]

Reports medians over maps, and ratios measured in the same run:
- ``tkheur.cost_to_go`` per map against scipy (graph build + ``dijkstra``), single and batched (32);
- ``tkheur.obstacle_distance`` against ``scipy.ndimage.distance_transform_edt``;
- ``plan(astar, octile)`` against ``pyastar2d.astar_path(allow_diagonal=True)`` on the same queries
  (skipped, and said so, when pyastar2d is not installed: ``pip install -e .[bench]``);
- time per expanded vertex of the compiled search.
"""
import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np

import tkheur
from tkheur import reference as ref
from tkheur.cli import run_cli
from tkheur.evaluation import default_query
from tkheur.fields import cost_to_go_batch
from tkheur.generators import generate_maps
from tkheur.maps import data_dir, load_dataset
from tkheur.planning import heuristic_map, run_search


def _time(fn, repeats):
    """Median wall time of ``fn()`` in ms over ``repeats`` calls."""
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
    return statistics.median(ts)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m eval.bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data-dir", help="dataset folder (default $TKHEUR_DATA; none: generated maps)")
    p.add_argument("--env", default="forest")
    p.add_argument("--maps", type=int, default=100, help="validation maps (queries) to use (default 100)")
    p.add_argument("--repeats", type=int, default=5, help="repeats per timing; the median is kept (default 5)")
    args = p.parse_args(argv)
    if args.maps < 1 or args.repeats < 1:
        raise ValueError("--maps and --repeats must be >= 1")
    tkheur.init("cpu")
    root = data_dir(args.data_dir)
    if root:
        maps = load_dataset(root, args.env, "validation", limit=args.maps)
        src = f"{root} {args.env}/validation, first {len(maps)} maps"
    else:
        maps = generate_maps(args.env, args.maps, seed=0)
        src = f"{len(maps)} generated {args.env} maps (seed 0)"
    queries = [default_query(args.env, m.shape) for m in maps]
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; maps: {src}")
    print("all figures are medians; ratio = scipy/pyastar2d time divided by ours (>1: we are faster)\n")

    # warm up (compilation, offline cache)
    cost_to_go_batch(np.stack(maps[:2]), np.array([q[1] for q in queries[:2]]))
    tkheur.obstacle_distance(maps[0])
    tkheur.plan(maps[0], *queries[0], "astar", "octile")

    def ctg_single(m, g):
        return lambda: tkheur.cost_to_go(m, g)

    def scipy_ctg(m, g):
        return lambda: ref.cost_to_go(m, g)

    ours = [_time(ctg_single(m, q[1]), args.repeats) for m, q in zip(maps, queries)]
    theirs = [_time(scipy_ctg(m, q[1]), args.repeats) for m, q in zip(maps, queries)]
    ratios = [t / o for o, t in zip(ours, theirs)]
    print(f"cost_to_go single map   : ours {statistics.median(ours):7.2f} ms  scipy {statistics.median(theirs):7.2f} ms  ratio {statistics.median(ratios):5.2f}x  (target >= 1x)")
    B = 32
    per_map = []
    for i in range(0, len(maps) - B + 1, B) or [0]:
        batch = np.stack(maps[i : i + B])
        goals = np.array([q[1] for q in queries[i : i + B]])
        per_map.append(_time(lambda: cost_to_go_batch(batch, goals), args.repeats) / len(batch))
    pm = statistics.median(per_map)
    print(f"cost_to_go batched x{B}  : ours {pm:7.2f} ms/map  scipy {statistics.median(theirs):7.2f} ms/map  ratio {statistics.median(theirs) / pm:5.2f}x  (target >= 3x)")

    ours = [_time(lambda m=m: tkheur.obstacle_distance(m), args.repeats) for m in maps]
    theirs = [_time(lambda m=m: ref.obstacle_distance(m), args.repeats) for m in maps]
    ratios = [t / o for o, t in zip(ours, theirs)]
    print(f"obstacle distance (EDT) : ours {statistics.median(ours):7.2f} ms  scipy {statistics.median(theirs):7.2f} ms  ratio {statistics.median(ratios):5.2f}x  (target >= 1x)")

    # the search: plan() end to end (heuristic map included), and the kernel alone per expansion
    t_plan, per_exp = [], {}
    for m, (s, g) in zip(maps, queries):
        t_plan.append(_time(lambda m=m, s=s, g=g: tkheur.plan(m, s, g, "astar", "octile"), args.repeats))
    for planner, hname, mode in (("astar", "octile", 1), ("greedy", "euclid", 2)):
        ns = []
        for m, (s, g) in zip(maps, queries):
            h = heuristic_map(m, g, hname)
            res = run_search(m, s, g, mode, h)
            ns.append(_time(lambda m=m, s=s, g=g, h=h: run_search(m, s, g, mode, h), args.repeats) * 1e6 / max(res.expanded, 1))
        per_exp[f"{planner}-{hname}"] = statistics.median(ns)
    total_ours = sum(t_plan)
    try:
        import pyastar2d
    except ImportError:
        print(f"astar octile, {len(maps)} queries: ours {total_ours:8.1f} ms total; pyastar2d not installed (pip install -e .[bench])")
    else:
        t_py = []
        for m, (s, g) in zip(maps, queries):
            w = np.where(m, 1.0, np.inf).astype(np.float32)
            t_py.append(_time(lambda w=w, s=s, g=g: pyastar2d.astar_path(w, s, g, allow_diagonal=True), args.repeats))
        total_py = sum(t_py)
        print(f"astar octile, {len(maps)} queries: ours {total_ours:8.1f} ms total  pyastar2d {total_py:8.1f} ms total  ours/pyastar2d {total_ours / total_py:5.2f}x  (target <= 2x)")
    for k, v in per_exp.items():
        print(f"search kernel {k:14s}: {v:6.1f} ns per expanded vertex")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, "eval.bench"))
