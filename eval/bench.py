"""Benchmarks of the planning core, printed as figures (not timed tests).

    python -m eval.bench [--data-dir DIR] [--env forest] [--maps 100] [--repeats 5]

Reports medians over maps, and ratios measured in the same run:
- ``tkheur.cost_to_go`` per map against scipy (graph build + ``dijkstra``), single and batched (32);
- ``tkheur.obstacle_distance`` against ``scipy.ndimage.distance_transform_edt``, and the CNN's whole
  input (``tkheur.learning.features.features``, eval's ``features_ms``) against that EDT alone;
- ``plan(astar, octile)`` against ``pyastar2d.astar_path(allow_diagonal=True)`` on the same queries
  (skipped, and said so, when pyastar2d is not installed: ``pip install -e .[bench]``);
- time per expanded vertex of the compiled search.

    python -m eval.bench --backends [--model PATH] [--maps 30] [--threads N]

instead times the CNN of a learned heuristic (the shipped sparse model of ``--env`` by default) under
every ``--cnn-backend``, map by map in turns, after each backend's warm-up; prints each one's
``cnn_ms`` median, its ratio to eager, its learned-greedy search cost against eager's, and the
batched throughput (maps per second at batch 1, 8 and 32).

    python -m eval.bench --rapid [--envs forest,mazes,bugtrap_forest] [--maps 30]

instead prints the planning-time table: per env, on the first ``--maps`` validation maps with the
protocol's query, learned-greedy's median time split (features / CNN / search) with the env's
learned-greedy model and with its students (``-small``, ``-fast``) where they ship, beside octile A*, euclid
A*, pyastar2d and exact BD + greedy, each total's ratio to octile A*'s, from the same run.

    python -m eval.bench --sizes 201,512,1024,2048 [--model PATH] [--maps 3] [--plot crossover.png]

instead times every planner end to end, from the bare map to the path, on generated ``--env`` maps
of each size (``tkheur.evaluation.crossover``): learned-greedy (features + CNN + search), learned-td-greedy (+ 100
Gauss-Seidel sweeps), euclid-astar, octile-astar, exact BD + optimal-greedy, and pyastar2d when
installed. Prints the table and the crossing points, and writes the plot.
"""

import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np

import tkheur
from eval.cli import run_cli
from tkheur.grid import reference as ref
from tkheur.grid.fields import cost_to_go_batch
from tkheur.grid.generators import generate_maps
from tkheur.grid.maps import data_dir, default_query, load_dataset
from tkheur.grid.planning import heuristic_map, run_search
from tkheur.learning.features import canvas_shape, centred_features


def _time(fn, repeats):
    """Median wall time of ``fn()`` in ms over ``repeats`` calls."""
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
    return statistics.median(ts)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m eval.bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--data-dir", help="dataset folder (default $TKHEUR_DATA; none: generated maps)")
    p.add_argument("--env", default="forest")
    p.add_argument(
        "--maps",
        type=int,
        default=None,
        help="validation maps (queries) to use (default 100; with --sizes, 3 per size)",
    )
    p.add_argument("--repeats", type=int, default=5, help="repeats per timing; the median is kept (default 5)")
    p.add_argument("--backends", action="store_true", help="time the CNN under every --cnn-backend instead (see above)")
    p.add_argument("--model", help="with --backends: the checkpoint (default: the shipped sparse model of --env)")
    p.add_argument("--threads", type=int, default=0, help="torch threads (default: all cores)")
    p.add_argument(
        "--rapid",
        action="store_true",
        help="the planning-time table: learned-greedy's time split beside every other planner (see above)",
    )
    p.add_argument("--envs", default="forest,mazes,bugtrap_forest", help="with --rapid: the envs (default %(default)s)")
    p.add_argument("--sizes", help="comma-separated map sizes: time every planner end to end instead (see above)")
    p.add_argument("--plot", default="crossover.png", help="with --sizes: where the plot goes (default crossover.png)")
    args = p.parse_args(argv)
    if args.maps is None:
        args.maps = 3 if args.sizes else 30 if args.rapid else 100
    if args.maps < 1 or args.repeats < 1:
        raise ValueError("--maps and --repeats must be >= 1")
    sizes = None
    if args.sizes:
        try:
            sizes = [int(x) for x in args.sizes.split(",")]
        except ValueError:
            raise ValueError(f"--sizes: expected comma-separated integers, got {args.sizes!r}") from None
        if any(n < 8 for n in sizes):
            raise ValueError(f"--sizes: every size must be >= 8 cells, got {args.sizes!r}")
    tkheur.init("cpu")
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    if args.backends:
        return backends(args)
    if sizes:
        return crossover(args, sizes)
    if args.rapid:
        return rapid(args)
    return kernels_bench(args)


def kernels_bench(args) -> int:
    """The planning core against its references: distance fields, features and the search (see above)."""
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
    print(
        f"cost_to_go single map   : ours {statistics.median(ours):7.2f} ms  scipy {statistics.median(theirs):7.2f} "
        f"ms  ratio {statistics.median(ratios):5.2f}x  (target >= 1x)"
    )
    B = 32
    per_map = []
    for i in range(0, len(maps) - B + 1, B) or [0]:
        batch = np.stack(maps[i : i + B])
        goals = np.array([q[1] for q in queries[i : i + B]])
        per_map.append(_time(lambda: cost_to_go_batch(batch, goals), args.repeats) / len(batch))
    pm = statistics.median(per_map)
    print(
        f"cost_to_go batched x{B}  : ours {pm:7.2f} ms/map  scipy {statistics.median(theirs):7.2f} ms/map  ratio "
        f"{statistics.median(theirs) / pm:5.2f}x  (target >= 3x)"
    )

    ours = [_time(lambda m=m: tkheur.obstacle_distance(m), args.repeats) for m in maps]
    theirs = [_time(lambda m=m: ref.obstacle_distance(m), args.repeats) for m in maps]
    ratios = [t / o for o, t in zip(ours, theirs)]
    print(
        f"obstacle distance (EDT) : ours {statistics.median(ours):7.2f} ms  scipy {statistics.median(theirs):7.2f} "
        f"ms  ratio {statistics.median(ratios):5.2f}x  (target >= 1x)"
    )
    # the CNN's whole input (3 channels on the centred canvas, as eval's features_ms) against scipy's EDT alone
    canvas = canvas_shape(maps[0].shape)
    feats = [
        _time(lambda m=m, q=q: centred_features(m[None], [q[1]], canvas), args.repeats) for m, q in zip(maps, queries)
    ]
    ratios = [t / o for o, t in zip(feats, theirs)]
    print(
        f"features (3 channels)   : ours {statistics.median(feats):7.2f} ms  scipy EDT alone "
        f"{statistics.median(theirs):7.2f} ms  ratio {statistics.median(ratios):5.2f}x  (target >= 1x)"
    )
    schedules_line(maps, queries, args.repeats)
    search_bench(maps, queries, args.repeats)
    return 0


def schedules_line(maps, queries, repeats: int, batch: int = 8) -> None:
    """The feature kernel's two schedules (``kernels.distance.DistanceConfig``) on one map and on a
    batch, map by map in turns: the figures behind ``SERIAL_CELLS``."""
    from kernels.distance import DistanceConfig
    from tkheur.grid.fields import distance_config, feature_channels

    goals = np.array([q[1] for q in queries])
    stack = np.stack(maps[:batch])
    times = {}
    for cfg in (DistanceConfig(serial=True), DistanceConfig(serial=False)):
        one = [
            _time(lambda m=m, g=g: feature_channels(m[None], g[None], 32.0, 100.0, cfg), repeats)
            for m, g in zip(maps, goals)
        ]
        many = _time(lambda: feature_channels(stack, goals[: len(stack)], 32.0, 100.0, cfg), repeats)
        times[cfg.serial] = (statistics.median(one), many / len(stack))
    pick = "serial" if distance_config((1,) + maps[0].shape).serial else "parallel"
    print(
        f"feature kernel schedules: one map serial {times[True][0]:.3f} ms, parallel {times[False][0]:.3f} ms; "
        f"batch of {len(stack)} serial {times[True][1]:.3f} ms/map, parallel {times[False][1]:.3f} ms/map "
        f"(one map of this size runs {pick})"
    )


def search_bench(maps, queries, repeats: int) -> None:
    """plan() end to end against pyastar2d on the same queries, and the search kernel alone per expansion."""
    # the search: plan() end to end (heuristic map included), and the kernel alone per expansion
    t_plan, per_exp = [], {}
    for m, (s, g) in zip(maps, queries):
        t_plan.append(_time(lambda m=m, s=s, g=g: tkheur.plan(m, s, g, "astar", "octile"), repeats))
    for planner, hname, mode in (("astar", "octile", 1), ("greedy", "euclid", 2)):
        ns = []
        for m, (s, g) in zip(maps, queries):
            h = heuristic_map(m, g, hname)
            res = run_search(m, s, g, mode, h)
            ns.append(
                _time(lambda m=m, s=s, g=g, h=h: run_search(m, s, g, mode, h), repeats) * 1e6 / max(res.expanded, 1)
            )
        per_exp[f"{planner}-{hname}"] = statistics.median(ns)
    total_ours = sum(t_plan)
    try:
        import pyastar2d
    except ImportError:
        print(
            f"astar octile, {len(maps)} queries: ours {total_ours:8.1f} ms total; pyastar2d not installed (pip "
            "install -e .[bench])"
        )
    else:
        t_py = []
        for m, (s, g) in zip(maps, queries):
            w = np.where(m, 1.0, np.inf).astype(np.float32)
            t_py.append(_time(lambda w=w, s=s, g=g: pyastar2d.astar_path(w, s, g, allow_diagonal=True), repeats))
        total_py = sum(t_py)
        print(
            f"astar octile, {len(maps)} queries: ours {total_ours:8.1f} ms total  pyastar2d {total_py:8.1f} ms total "
            f" ours/pyastar2d {total_ours / total_py:5.2f}x  (target <= 2x)"
        )
    for k, v in per_exp.items():
        print(f"search kernel {k:14s}: {v:6.1f} ns per expanded vertex")


def backends(args) -> int:
    """The CNN under every backend on the same maps, in turns (see the module docstring)."""
    import torch

    from tkheur.grid.planning import MODE_GREEDY
    from tkheur.learning.checkpoint import load_checkpoint
    from tkheur.learning.heuristic import AUTO, BACKENDS, LearnedHeuristic, recorded_backend, resolve_backend
    from tkheur.zoo import registry as zoo

    root = data_dir(args.data_dir)
    maps = (
        load_dataset(root, args.env, "validation", limit=args.maps)
        if root
        else generate_maps(args.env, args.maps, seed=0)
    )
    model = args.model or zoo.shipped_path(zoo.models_dir(), args.env, "sparse")
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads; "
        f"model {model}; {len(maps)} {'validation' if root else 'generated'} {args.env} maps"
    )
    hs = {}
    for b in BACKENDS:
        try:
            hs[b] = LearnedHeuristic(model, backend=b)
        except ValueError as e:  # an optional extra not installed (onnx): said, and left out
            print(f"  {b}: skipped ({e})")
    queries = [default_query(args.env, m.shape) for m in maps]
    for b, h in hs.items():  # warm-up, outside every timing
        t0 = time.perf_counter()
        h(maps[0], *queries[0])
        print(f"  {b}: warm-up {time.perf_counter() - t0:.1f} s")
    cnn = {b: [] for b in hs}
    cost = {b: [] for b in hs}
    for m, (s, g) in zip(maps, queries):
        for b, h in hs.items():
            runs = [h(m, s, g) for _ in range(args.repeats)]
            cnn[b].append(statistics.median(t.cnn_ms for _, t in runs))
            cost[b].append(run_search(m, s, g, MODE_GREEDY, runs[0][0]).expanded)
    base_ms, base_cost = statistics.median(cnn["eager"]), float(np.mean(cost["eager"]))
    for b in hs:
        ms, c = statistics.median(cnn[b]), float(np.mean(cost[b]))
        print(
            f"cnn {b:13s}: {ms:6.2f} ms median, {base_ms / ms:4.2f}x eager; learned-greedy search cost {c:8.1f} "
            f"({100 * (c / base_cost - 1):+.2f}% against eager)"
        )
    ckpt = load_checkpoint(model)  # the record alone: no second model built
    auto, record = resolve_backend(AUTO, ckpt), recorded_backend(ckpt)
    why = "its shipped record" if auto == record else f"its record {record} in float32: no native bfloat16 on this CPU"
    print(f"--cnn-backend auto runs this model under {auto} ({why}; docs/planning.md)")
    for b in ("eager", hs and max(hs, key=lambda k: base_ms / statistics.median(cnn[k]))):
        h = hs[b]
        for B in (1, 8, 32):
            frees = np.stack([maps[i % len(maps)] for i in range(B)])
            goals = [queries[i % len(maps)][1] for i in range(B)]
            h.batch(frees, goals)  # warm-up at this batch size
            ts = [h.batch(frees, goals)[1] for _ in range(args.repeats)]
            per = statistics.median(t.features_ms + t.cnn_ms for t in ts)
            print(f"batched {b:13s} B={B:2d}: {1e3 * B / per:7.1f} maps/s (features + CNN {per / B:6.2f} ms per map)")
    return 0


def crossover(args, sizes) -> int:
    """``--sizes``: end-to-end planning time of every planner against map size (tkheur.evaluation.crossover)."""
    import torch

    from tkheur.evaluation import crossover as xo
    from tkheur.learning.heuristic import LearnedHeuristic
    from tkheur.zoo import registry as zoo

    model = args.model or zoo.shipped_path(zoo.models_dir(), args.env, "sparse")
    h = LearnedHeuristic(model)
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads; "
        f"model {model} (CNN backend {h.backend}); {args.maps} generated {args.env} maps per size, query (0,0) -> "
        "(N-1,N-1)"
    )
    rows = xo.measure(sizes, args.env, h, maps=args.maps, say=lambda m: print(m, file=sys.stderr, flush=True))
    print(xo.format_rows(rows))
    for a, b in (
        ("learned-greedy", "euclid-astar"),
        ("learned-greedy", "bd-optimal-greedy"),
        ("learned-td-greedy", "bd-optimal-greedy"),
    ):
        n = xo.crossing(rows, a, b)
        print(
            f"{a} faster than {b}: "
            + (f"from size {n} on the measured sizes" if n else "at none of the measured sizes")
        )
    xo.plot(rows, args.plot, title=f"{args.env}, {args.maps} maps per size, CPU {os.cpu_count()} cores")
    print(f"plot written to {args.plot}")
    return 0


def rapid(args) -> int:
    """``--rapid``: per env, learned-greedy's median time split (features / CNN / search) for the
    paper's network and its student where one ships, beside octile A*, euclid A*, pyastar2d and exact
    BD + greedy, on the same maps and queries (tkheur.evaluation.crossover.measure_rapid)."""
    import torch

    from tkheur.evaluation import crossover as xo
    from tkheur.grid.maps import parse_envs
    from tkheur.learning.heuristic import LearnedHeuristic
    from tkheur.zoo import registry as zoo

    envs = parse_envs(args.envs)
    root, models = data_dir(args.data_dir), zoo.models_dir()
    sizes = {"learned-greedy" + zoo.size_suffix(size): size for size in zoo.MODEL_SIZES}  # paper first
    heuristics = {label: {} for label in sizes}
    for env in envs:
        for label, size in sizes.items():
            path = zoo.best_shipped(models, env, size) or zoo.shipped_path(models, env, "sparse", size)
            if path.exists():
                heuristics[label][env] = LearnedHeuristic(path)
        if env not in heuristics["learned-greedy"]:
            raise ValueError(f"--envs: no shipped model for {env} under {models}")
    queries = {}
    for env in envs:
        maps = load_dataset(root, env, "validation", limit=args.maps) if root else generate_maps(env, args.maps, seed=0)
        queries[env] = [(m, *default_query(env, m.shape)) for m in maps]
    src = f"{root} validation, first {args.maps} maps per env" if root else f"{args.maps} generated maps per env"
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} "
        f"threads; maps: {src}; models: "
        + "; ".join(f"{label} {h.path} ({h.backend})" for label, per in heuristics.items() for h in per.values())
    )
    rows = xo.measure_rapid(queries, heuristics, say=lambda m: print(m, file=sys.stderr, flush=True))
    print(xo.format_rapid(rows))
    print("\nmedians over maps, after one untimed warm-up map per env; total = the sum of the stages per map")
    env = envs[0]
    for label, per_env in heuristics.items():  # the batch API of every network shipped for the first env
        if env in per_env:
            batch_line(queries[env][0][0], per_env[env], label)
    return 0


def batch_line(free, h, label: str = "learned-greedy", n: int = 32) -> None:
    """The batch API's figure for the network ``h`` (named ``label``): ``n`` queries on one map (random
    free goals), the CNN run on batches of 8 (``plan_batch``'s default) and of 32, and the searches on
    kept buffers, against the same queries one by one; each after one warm-up of its shape."""
    from tkheur.learning.heuristic import plan_batch

    cells = np.argwhere(free)
    rng = np.random.default_rng(0)
    qs = [(tuple(cells[i]), tuple(cells[j])) for i, j in rng.integers(len(cells), size=(n, 2))]
    per_query = {}
    for bs in (1, 8, 32):
        plan_batch(free, qs[:bs], h, batch_size=bs)  # warm-up: the batched shape
        t0 = time.perf_counter()
        plan_batch(free, qs, h, batch_size=bs)
        per_query[bs] = (time.perf_counter() - t0) * 1e3 / n
    print(
        f"batch API (tkheur.learning.heuristic.plan_batch), {label} ({h.backend}): {n} queries on one map, "
        "ms per query: "
        + ", ".join(f"batch {bs} {t:.2f} ({per_query[1] / t:.2f}x one by one)" for bs, t in per_query.items())
    )


if __name__ == "__main__":
    sys.exit(run_cli(main, "eval.bench"))
