"""End-to-end planning time against map size: where a learned heuristic pays for itself.

For each size, generated maps of one environment (geometry scaled up) with the query (0, 0) ->
(N-1, N-1), every planner timed from the bare map to the path:

- ``learned-greedy``: features + CNN + Algorithm 1 on the CNN's heuristic;
- ``learned-td-greedy``: the same plus K Gauss-Seidel TD sweeps before the search;
- ``euclid-astar`` and ``octile-astar``: A* with the heuristic computed inside the kernel;
- ``bd-optimal-greedy``: the exact backward cost-to-go (BD) + Algorithm 1 on it (a perfect heuristic);
- ``pyastar2d``: A* of the pyastar2d package (8-connected), when it is installed.

Medians over maps; the CNN warms up on each new shape before it is timed (``tkheur.learning.heuristic``).
"""

import math
import statistics
import time
from typing import Dict, List, NamedTuple, Optional, Sequence

import numpy as np

from tkheur.core.progress import LOG

PLANNERS = ("learned-greedy", "learned-td-greedy", "euclid-astar", "octile-astar", "bd-optimal-greedy", "pyastar2d")


class CrossoverRow(NamedTuple):
    """One (size, planner): medians over maps of the total and per-stage times (ms), and the
    mean search cost (expansions; nan for pyastar2d, which does not report them)."""

    size: int
    planner: str
    maps: int
    total_ms: float
    stages_ms: Dict[str, float]
    expanded: float
    path_ratio: float  # mean path cost / the BD optimum


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def time_planners(free: np.ndarray, s, g, heuristic, td_sweeps: int, pyastar2d=None, buffers=None) -> Dict[str, tuple]:
    """{planner: (stage times ms, expansions, path / optimal)} of every planner on one map, from the
    bare map to the path; {} when the map is unsolvable. ``buffers``: the search's work arrays kept
    across maps of this size (``tkheur.grid.planning.SearchBuffers``), as a planning service keeps them."""
    from tkheur.grid.fields import cost_to_go
    from tkheur.grid.planning import MODE_ASTAR, MODE_GREEDY, SearchBuffers, path_cost, refine_heuristic, run_search

    buffers = buffers or SearchBuffers(free.size)
    out = {}
    t0 = time.perf_counter()
    ctg = cost_to_go(free, g).astype(np.float64)
    ctg_ms = _ms(t0)
    opt = float(ctg[s])
    if not math.isfinite(opt):
        return out

    def greedy(h, **stages):
        t0 = time.perf_counter()
        res = run_search(free, s, g, MODE_GREEDY, h, buffers=buffers)
        return {**stages, "search": _ms(t0)}, res.expanded, res.cost / opt

    out["bd-optimal-greedy"] = greedy(ctg, cost_to_go=ctg_ms)
    h, timing = heuristic(free, s, g)
    out["learned-greedy"] = greedy(h, features=timing.features_ms, cnn=timing.cnn_ms)
    t0 = time.perf_counter()
    hr = refine_heuristic(h, free, g, td_sweeps)
    out["learned-td-greedy"] = greedy(hr, features=timing.features_ms, cnn=timing.cnn_ms, refine=_ms(t0))
    for name, hname in (("euclid-astar", "euclid"), ("octile-astar", "octile")):
        t0 = time.perf_counter()
        res = run_search(free, s, g, MODE_ASTAR, hname, buffers=buffers)
        out[name] = ({"search": _ms(t0)}, res.expanded, res.cost / opt)
    if pyastar2d is not None:
        w = np.where(free, 1.0, np.inf).astype(np.float32)
        t0 = time.perf_counter()
        path = pyastar2d.astar_path(w, s, g, allow_diagonal=True)
        out["pyastar2d"] = ({"search": _ms(t0)}, math.nan, path_cost(path) / opt if path is not None else math.inf)
    return out


def measure(
    sizes: Sequence[int], env: str, heuristic, maps: int = 3, seed: int = 0, td_sweeps: int = 100, say=LOG.info
) -> List[CrossoverRow]:
    """Time every planner of :data:`PLANNERS` on ``maps`` generated ``env`` maps of each size.

    ``heuristic`` is a :class:`tkheur.learning.heuristic.LearnedHeuristic`. Every planner runs on the same maps
    and queries, map by map in turns, so that a slow moment of the machine hits them alike.
    """
    from tkheur.grid.generators import generate_maps

    try:
        import pyastar2d
    except ImportError:
        pyastar2d = None
    rows = []
    for n in sizes:
        s, g = (0, 0), (n - 1, n - 1)
        runs: Dict[str, list] = {p: [] for p in PLANNERS}  # per planner: (stage times, expansions, path ratio)
        for k, free in enumerate(generate_maps(env, maps, seed=seed, size=int(n))):
            free = free.copy()
            free[s] = free[g] = True
            if k == 0:  # warm-up outside the timings: every kernel for this size, the CNN for this shape
                time_planners(free, s, g, heuristic, td_sweeps, pyastar2d)
            for p, result in time_planners(free, s, g, heuristic, td_sweeps, pyastar2d).items():
                runs[p].append(result)
        for p, rs in runs.items():
            if not rs:
                continue
            stages = {k: statistics.median(t[k] for t, _, _ in rs) for k in rs[0][0]}
            total = statistics.median(sum(t.values()) for t, _, _ in rs)
            exp, q = float(np.mean([e for _, e, _ in rs])), float(np.mean([x for _, _, x in rs]))
            rows.append(CrossoverRow(int(n), p, len(rs), total, stages, exp, q))
        say(f"crossover: size {n} done ({len(runs['learned-greedy'])} maps)")
    return rows


def format_rows(rows: Sequence[CrossoverRow]) -> str:
    """A Markdown table: one line per (size, planner), total and stage times, search cost, path."""
    lines = [
        "| size | planner | maps | total ms | stages (ms) | search cost | path / optimal |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        stages = ", ".join(f"{k} {v:.1f}" for k, v in r.stages_ms.items())
        exp = "-" if math.isnan(r.expanded) else f"{r.expanded:,.0f}"
        lines.append(
            f"| {r.size} | {r.planner} | {r.maps} | {r.total_ms:.1f} | {stages} | {exp} | {r.path_ratio:.3f} |"
        )
    return "\n".join(lines)


def plot(rows: Sequence[CrossoverRow], path, title: str = "") -> None:
    """Total planning time (log) against map size, one line per planner; written atomically."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    from tkheur.core.files import atomic_write_bytes
    from tkheur.core.recording import method_color

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for p in PLANNERS:
        rs = [r for r in rows if r.planner == p]
        if rs:
            color = method_color("optimal-greedy" if p == "bd-optimal-greedy" else p)
            ax.plot([r.size for r in rs], [r.total_ms for r in rs], "o-", label=p, color=np.array(color) / 255)
    ax.set_xscale("log")
    ax.set_yscale("log")
    sizes = sorted({r.size for r in rows})
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # only the measured sizes are labelled
    ax.set_xticks(sizes)
    ax.set_xticklabels([str(s) for s in sizes])
    ax.set_xlabel("map size (cells a side)")
    ax.set_ylabel("planning time, map to path (ms, median)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def crossing(rows: Sequence[CrossoverRow], planner: str, against: str) -> Optional[int]:
    """The smallest measured size at which ``planner``'s total time is below ``against``'s, or None."""
    by = {(r.size, r.planner): r.total_ms for r in rows}
    for n in sorted({r.size for r in rows}):
        if (n, planner) in by and (n, against) in by and by[(n, planner)] < by[(n, against)]:
            return n
    return None


class RapidRow(NamedTuple):
    """One (env, planner) of the rapid benchmark: medians over maps of the total and per-stage times
    (ms), the mean search cost (nan for pyastar2d) and the mean path / the BD optimum."""

    env: str
    planner: str
    maps: int
    total_ms: float
    stages_ms: Dict[str, float]
    expanded: float
    path_ratio: float


def time_learned(free: np.ndarray, s, g, heuristic, opt: float, buffers=None) -> tuple:
    """(stage times ms, expansions, path / ``opt``) of learned-greedy with ``heuristic`` on one map:
    features + CNN + Algorithm 1."""
    from tkheur.grid.planning import MODE_GREEDY, run_search

    h, timing = heuristic(free, s, g)
    t0 = time.perf_counter()
    res = run_search(free, s, g, MODE_GREEDY, h, buffers=buffers)
    return {"features": timing.features_ms, "cnn": timing.cnn_ms, "search": _ms(t0)}, res.expanded, res.cost / opt


def measure_rapid(queries, heuristics, say=LOG.info) -> List[RapidRow]:
    """Every planner of :data:`PLANNERS` but the TD one on each env's maps with the protocol's query.

    ``queries`` {env: [(free, start, goal)]}; ``heuristics`` {label: {env: LearnedHeuristic}}, the
    first label the one ``time_planners`` runs beside the planners without a model (say
    ``learned-greedy``, the paper's network), the others (say ``learned-greedy-small``) timed on the
    same map right after. Every planner runs on the same maps and queries, map by map in turns; the
    first map of each env also runs once untimed (the kernels and every CNN warm up on its shape)."""
    from tkheur.grid.fields import cost_to_go
    from tkheur.grid.planning import SearchBuffers

    try:
        import pyastar2d
    except ImportError:
        pyastar2d = None
    rows = []
    for env, qs in queries.items():
        models = [(label, per_env[env]) for label, per_env in heuristics.items() if env in per_env]
        if not models:
            raise ValueError(f"rapid: no learned heuristic for {env}")
        (first, h0), others = models[0], models[1:]
        runs: Dict[str, list] = {}
        buffers = {}  # the search's work arrays per map size, kept across maps
        for k, (free, s, g) in enumerate(qs):
            kept = buffers.setdefault(free.size, SearchBuffers(free.size))
            for timed in (False, True) if k == 0 else (True,):
                got = time_planners(free, s, g, h0, 0, pyastar2d, kept)
                if not got:  # unsolvable
                    break
                got.pop("learned-td-greedy")
                got[first] = got.pop("learned-greedy")
                opt = float(cost_to_go(free, g)[s]) if others else math.nan  # untimed: the path's yardstick
                for label, h in others:
                    got[label] = time_learned(free, s, g, h, opt, kept)
                if timed:
                    for p, result in got.items():
                        runs.setdefault(p, []).append(result)
        for p, rs in runs.items():
            stages = {k: statistics.median(t[k] for t, _, _ in rs) for k in rs[0][0]}
            total = statistics.median(sum(t.values()) for t, _, _ in rs)
            exp, q = float(np.mean([e for _, e, _ in rs])), float(np.mean([x for _, _, x in rs]))
            rows.append(RapidRow(env, p, len(rs), total, stages, exp, q))
        say(f"rapid: {env} done ({len(qs)} maps)")
    return rows


def format_rapid(rows: Sequence[RapidRow], against: str = "octile-astar") -> str:
    """A Markdown table: one line per (env, planner), its total, the ratio of its total to
    ``against``'s in the same env, the stage times, the search cost and the path quality."""
    base = {r.env: r.total_ms for r in rows if r.planner == against}
    lines = [
        f"| env | planner | maps | total ms | / {against} | stages (ms) | search cost | path / optimal |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        stages = ", ".join(f"{k} {v:.2f}" for k, v in r.stages_ms.items())
        exp = "-" if math.isnan(r.expanded) else f"{r.expanded:,.0f}"
        ratio = f"{r.total_ms / base[r.env]:.2f}x" if r.env in base else "-"
        lines.append(
            f"| {r.env} | {r.planner} | {r.maps} | {r.total_ms:.2f} | {ratio} | {stages} | {exp} | {r.path_ratio:.3f} |"
        )
    return "\n".join(lines)
