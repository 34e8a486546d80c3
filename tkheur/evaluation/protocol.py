"""The evaluation protocol: run methods over maps, collect per-map rows and per-env summaries.

map -> (cost_to_go for solvability and the optimal heuristic) -> heuristic -> search -> metrics.
See docs/protocol.md for the rules every number here follows.
"""

import math
import time
from dataclasses import dataclass
from typing import Callable, Dict, List, NamedTuple, Optional, Sequence

import numpy as np

from tkheur.core.errors import FieldError
from tkheur.core.progress import Progress
from tkheur.grid.fields import cost_to_go_batch
from tkheur.grid.maps import default_query, load_map
from tkheur.grid.planning import PLANNERS, SearchBuffers, heuristic_map, refine_heuristic, run_search, trace_search


@dataclass(frozen=True)
class Method:
    """One evaluated method: a planner, a heuristic and the re-opening rule.

    name: the CLI name. planner: "greedy", "astar", "dijkstra" or "focal". heuristic: a name of
    ``tkheur.grid.planning.HEURISTICS`` or the name of a heuristic provider (e.g. "learned").
    reopen: Algorithm 1's re-opening. paper_column: the column of the paper's tables, if any.
    refine: the heuristic first takes ``td_sweeps`` TD sweeps (:func:`tkheur.grid.planning.refine_heuristic`).
    weighted: A* with f = g + ``weight`` x h (weighted A*).
    """

    name: str
    planner: str
    heuristic: str
    reopen: bool = True
    paper_column: Optional[str] = None
    refine: bool = False
    weighted: bool = False


METHODS: Dict[str, Method] = {
    m.name: m
    for m in (
        Method("optimal-greedy", "greedy", "optimal", True, "optimal_greedy"),
        Method("euclid-greedy", "greedy", "euclid", True, "euclid_greedy"),
        Method("euclid-greedy-noreopen", "greedy", "euclid", False, None),
        Method("euclid-astar", "astar", "euclid", True, "euclid_astar"),
        Method("octile-astar", "astar", "octile", True, None),
        Method("dijkstra", "dijkstra", "zero", True, None),
        Method("learned-greedy", "greedy", "learned", True, None),
        Method("learned-bd-greedy", "greedy", "learned-bd", True, "learned_bd_greedy"),
        Method("learned-sparse-greedy", "greedy", "learned-sparse", True, "learned_sparse_greedy"),
        Method("learned-sparse-td-greedy", "greedy", "learned-sparse-td", True, "learned_sparse_td_greedy"),
        Method("learned-td-greedy", "greedy", "learned", True, None, refine=True),
        Method("euclid-td-greedy", "greedy", "euclid", True, None, refine=True),
        Method("learned-wastar", "astar", "learned", True, None, weighted=True),
        Method("learned-focal", "focal", "learned", True, None),
        Method("sail-greedy", "sail", "sail", True, "sail"),
    )
}
DEFAULT_METHODS = ("optimal-greedy", "euclid-greedy", "euclid-greedy-noreopen", "euclid-astar")


class MapOutcome(NamedTuple):
    """One evaluated map, for recordings and reports: heuristics {name: (H, W)}, results
    {method: SearchResult}, orders {method: (K, 2) expansion order} (when traced)."""

    env: str
    index: int
    name: str
    free: np.ndarray
    start: Optional[tuple]
    goal: Optional[tuple]
    heuristics: dict
    results: dict
    orders: dict


class MapRow(NamedTuple):
    """One map and one method."""

    env: str
    map: str
    method: str
    solvable: bool
    found: bool
    expanded: int
    evaluated: int
    path_quality: float
    search_ms: float
    heuristic_ms: float
    optimal_cost: float
    features_ms: float = math.nan
    cnn_ms: float = math.nan
    refine_ms: float = math.nan

    @property
    def total_ms(self) -> float:
        """The whole plan of this map: the heuristic (features + CNN + refinement for a learned one,
        the exact BD field for optimal-greedy, 0 for one computed inside the search) and the search."""
        return self.heuristic_ms + self.search_ms


def warm_up_kernels(corner_cutting: bool = True) -> None:
    """Run every kernel an evaluation times once, on a tiny map, so that Taichi's compilation (or its
    offline cache's load) and first-launch set-up never count in a map's timings."""
    from tkheur.learning.features import canvas_shape, centred_features

    free = np.ones((8, 8), bool)
    s, g = (0, 0), (7, 7)
    ctg = cost_to_go_batch(free[None], np.array([g]), corner_cutting)[0].astype(np.float64)
    canvas = canvas_shape(free.shape)
    centred_features(free[None], [g], canvas)
    for mode in ("greedy", "focal"):
        run_search(free, s, g, PLANNERS[mode], ctg, corner_cutting=corner_cutting)
    for kind in ("jacobi", "gauss-seidel"):
        refine_heuristic(ctg, free, g, 1, corner_cutting, kind)


def method_heuristic(
    m: Method,
    env: str,
    free: np.ndarray,
    s,
    g,
    ctg: np.ndarray,
    ctg_ms: float,
    providers: Dict[str, Callable],
    corner_cutting: bool,
    td_sweeps: int,
    td_kind: str,
    weight: float,
):
    """The heuristic that method ``m`` searches with on one map, and its times: (h, heuristic ms,
    features ms, CNN ms, refinement ms); nan where a part does not apply. ``ctg`` is the map's BD
    cost-to-go (optimal-greedy's heuristic, computed in ``ctg_ms``)."""
    t0 = time.perf_counter()
    f_ms = c_ms = math.nan
    if m.heuristic == "optimal":
        h, h_ms = ctg.astype(np.float64), ctg_ms
    elif m.heuristic in providers:
        h, timing = providers[m.heuristic](free, s, g)
        f_ms, c_ms = timing.features_ms, timing.cnn_ms
        h_ms = f_ms + c_ms
    elif m.heuristic.startswith("learned"):
        what = (
            "a model" if m.heuristic == "learned" else f"a model trained with target {m.heuristic[len('learned-') :]}"
        )
        raise FieldError("model", f"no model for env {env} ({m.name} needs {what})", "target")
    elif m.heuristic in ("euclid", "octile", "zero"):
        h, h_ms = m.heuristic, 0.0  # computed on the fly inside the search kernel
    else:
        h = heuristic_map(free, g, m.heuristic, corner_cutting)
        h_ms = (time.perf_counter() - t0) * 1e3
    r_ms = math.nan
    if m.refine:  # TD sweeps on the heuristic before the search, timed apart
        t_r = time.perf_counter()
        h = refine_heuristic(h, free, g, td_sweeps, corner_cutting, td_kind)
        r_ms = (time.perf_counter() - t_r) * 1e3
        h_ms += r_ms
    if m.weighted:
        h = weight * heuristic_map(free, g, h, corner_cutting)
    return h, h_ms, f_ms, c_ms, r_ms


def map_query(env: str, free: np.ndarray, name: str, start=None, goal=None):
    """The (start, goal) of one map: the given cells, else the protocol's query of ``env``;
    FieldError ``start``/``goal`` for a cell outside the map."""
    s0, g0 = default_query(env, free.shape)
    s = tuple(start) if start is not None else s0
    g = tuple(goal) if goal is not None else g0
    for label, cell in (("start", s), ("goal", g)):
        if not (0 <= cell[0] < free.shape[0] and 0 <= cell[1] < free.shape[1]):
            raise FieldError(label, f"{cell} is outside the {free.shape[0]}x{free.shape[1]} map {name}")
    return s, g


def exact_field(free: np.ndarray, goal, corner_cutting: bool):
    """(the BD cost-to-go to ``goal``, inf everywhere when the goal is blocked; ms it took)."""
    t0 = time.perf_counter()
    if free[goal]:
        ctg = cost_to_go_batch(free[None], np.array([goal]), corner_cutting)[0]
    else:
        ctg = np.full(free.shape, np.inf, np.float32)
    return ctg, (time.perf_counter() - t0) * 1e3


def evaluate_maps(
    env: str,
    maps: Sequence[np.ndarray],
    names: Sequence[str],
    methods: Sequence[Method],
    start=None,
    goal=None,
    corner_cutting: bool = True,
    max_expansions: Optional[int] = None,
    providers: Optional[Dict[str, Callable]] = None,
    progress: bool = True,
    trace_limit: int = 0,
    on_map: Optional[Callable] = None,
    td_sweeps: int = 100,
    weight: float = 2.0,
    focal_w: float = 1.1,
    td_kind: str = "gauss-seidel",
    queries: Optional[Sequence[tuple]] = None,
) -> List[MapRow]:
    """Run every method on every map of one env; return one :class:`MapRow` per (map, method).

    ``queries``, if given, holds one (start, goal) per map (a benchmark's scenarios, several on one
    map); otherwise every map takes ``start`` and ``goal`` (None: the protocol's query of ``env``).

    A map is solvable iff start and goal are free and the BD cost-to-go at the start is finite;
    methods are still run on unsolvable maps with free ends (they must report found=False).
    ``providers`` maps a heuristic name to ``f(free, start, goal) -> (h float (H, W), timing)``
    where timing has ``features_ms`` and ``cnn_ms`` (see ``tkheur.learning.heuristic``).
    ``on_map(MapOutcome)``, if given, receives each map's heuristics, results and (with
    ``trace_limit`` > 0) expansion orders, e.g. for a recording; searches are timed without it.
    ``td_sweeps`` (of kind ``td_kind``) is the refinement of the ``refine`` methods, ``weight`` the w of
    the ``weighted`` ones, ``focal_w`` the bound of the focal ones (path cost at most ``focal_w`` x optimal).
    """
    providers = providers or {}
    warm_up_kernels(corner_cutting)  # compilation and first launches stay out of every timing
    rows: List[MapRow] = []
    prog = Progress(len(maps), env, enabled=progress)
    buffers: Dict[int, SearchBuffers] = {}  # the search's work arrays, per map size, kept across maps
    for index, (free, name) in enumerate(zip(maps, names)):
        s, g = map_query(env, free, name, *(queries[index] if queries is not None else (start, goal)))
        ctg, ctg_ms = exact_field(free, g, corner_cutting)
        opt = float(ctg[s])
        solvable = bool(free[s] and free[g]) and math.isfinite(opt)
        outcome = MapOutcome(env, index, name, free, s, g, {"optimal": ctg}, {}, {})
        for m in methods:
            if not solvable:  # counted, left out of the means, not searched (see plan())
                rows.append(MapRow(env, name, m.name, False, False, 0, 0, math.inf, math.nan, math.nan, opt))
                continue
            if m.planner == "sail":  # the heuristic depends on the search state: computed inside the search
                row, outcome.results[m.name] = sail_row(m, env, name, free, s, g, opt, providers, corner_cutting,
                                                        max_expansions)  # fmt: skip
                rows.append(row)
                continue
            h, h_ms, f_ms, c_ms, r_ms = method_heuristic(
                m, env, free, s, g, ctg, ctg_ms, providers, corner_cutting, td_sweeps, td_kind, weight
            )
            t1 = time.perf_counter()
            search = dict(reopen=m.reopen, corner_cutting=corner_cutting, max_expansions=max_expansions, w=focal_w)
            if trace_limit and on_map is not None:  # the same search, also writing its expansion order
                res, outcome.orders[m.name] = trace_search(
                    free, s, g, PLANNERS[m.planner], h, limit=trace_limit, **search
                )
            else:
                kept = buffers.setdefault(free.size, SearchBuffers(free.size))
                res = run_search(free, s, g, PLANNERS[m.planner], h, buffers=kept, **search)
            t_ms = (time.perf_counter() - t1) * 1e3
            if m.heuristic in providers and not (m.refine or m.weighted):
                outcome.heuristics[m.heuristic] = h
            outcome.results[m.name] = res
            timing = (t_ms, h_ms, opt, f_ms, c_ms, r_ms)
            rows.append(MapRow(env, name, m.name, solvable, res.found, res.expanded, res.evaluated, res.cost, *timing))
        if on_map is not None:
            on_map(outcome)
        prog.update()
    return rows


def evaluate_files(files: Dict[str, Sequence], methods: Sequence[Method], providers=None) -> List[MapRow]:
    """:func:`evaluate_maps` over ``files`` ({env: [map files]}), each env under its own query, without
    progress lines: the rows of every env, in order."""
    rows = []
    for env, fs in files.items():
        maps = [load_map(f) for f in fs]
        rows += evaluate_maps(env, maps, [f.name for f in fs], methods, providers=providers, progress=False)
    return rows


def sail_row(m: Method, env, name, free, s, g, opt, providers, corner_cutting, max_expansions):
    """(MapRow, SearchResult) of ``sail-greedy`` on one map: the map's static features (its feature
    time, the obstacle distance among them), then Algorithm 1 calling the MLP once per expansion (its
    search time, the MLP's calls included). FieldError ``sail_model`` when ``env`` has no SaIL model."""
    if "sail" not in providers:
        raise FieldError("sail_model", f"no SaIL model for env {env} (sail-greedy needs one)")
    from tkheur.learning.sail import greedy_search

    t0 = time.perf_counter()
    scorer = providers["sail"].scorer(free, g)
    f_ms = (time.perf_counter() - t0) * 1e3
    t1 = time.perf_counter()
    res = greedy_search(
        free, s, g, scorer, reopen=m.reopen, corner_cutting=corner_cutting, max_expansions=max_expansions
    ).result
    t_ms = (time.perf_counter() - t1) * 1e3
    row = MapRow(env, name, m.name, True, res.found, res.expanded, res.evaluated, res.cost, t_ms, f_ms, opt, f_ms)
    return row, res


def summarize(rows: Sequence[MapRow]) -> List[dict]:
    """Per (env, method) summary; means are over solvable maps the method solved, timings (search,
    features, CNN) over every map it ran on."""
    out = []
    keys = []
    for r in rows:
        if (r.env, r.method) not in keys:
            keys.append((r.env, r.method))
    for env, method in keys:
        rs = [r for r in rows if r.env == env and r.method == method]
        solved = [r for r in rs if r.solvable and r.found]
        failed = [r for r in rs if r.solvable and not r.found]
        ran = [r for r in rs if not math.isnan(r.search_ms)]  # timings: every map the method ran on
        mean = lambda xs: float(np.mean(xs)) if len(xs) else math.nan  # noqa: E731
        med = lambda xs: float(np.median(xs)) if len(xs) and not np.isnan(xs).all() else math.nan  # noqa: E731
        out.append(
            dict(
                env=env,
                method=method,
                n_maps=len(rs),
                n_solvable=sum(r.solvable for r in rs),
                n_solved=len(solved),
                n_failed=len(failed),
                search_cost_mean=mean([r.expanded for r in solved]),
                search_cost_max=float(max([r.expanded for r in solved], default=math.nan)),
                evaluated_mean=mean([r.evaluated for r in solved]),
                path_quality_mean=mean([r.path_quality for r in solved]),
                path_ratio_mean=mean([r.path_quality / r.optimal_cost for r in solved if r.optimal_cost > 0]),
                optimal_cost_mean=mean([r.optimal_cost for r in solved]),
                search_ms_median=med([r.search_ms for r in ran]),
                heuristic_ms_median=med([r.heuristic_ms for r in ran]),
                total_ms_median=med([r.total_ms for r in ran]),
                features_ms_median=med([r.features_ms for r in ran]),
                cnn_ms_median=med([r.cnn_ms for r in ran]),
                refine_ms_median=med([r.refine_ms for r in ran]),
            )
        )
    return out


def summary_value(summary: Sequence[dict], method: str, key: str):
    """``key`` of ``method``'s row in a :func:`summarize` output (None when the method has no row)."""
    r = next((s for s in summary if s["method"] == method), None)
    return None if r is None else r[key]
