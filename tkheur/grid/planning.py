"""Planning on grids: the paper's Algorithm 1 (compiled) behind :func:`plan`, and its heuristics."""

import math
from typing import NamedTuple, Optional

import numpy as np

from kernels.common import COSTS, OFFSETS, GridConfig
from kernels.focal import MODE_FOCAL, focal_kernel
from kernels.search import search_kernel
from kernels.search_io import (
    H_ARRAY,
    H_EUCLID,
    H_OCTILE,
    H_ZERO,
    MAX_STAMP,
    MODE_ASTAR,
    MODE_DIJKSTRA,
    MODE_GREEDY,
    SearchIO,
    SearchOutput,
    WorkLayout,
)
from tkheur.core import runtime
from tkheur.grid.checks import as_free, as_free_cell
from tkheur.grid.fields import cost_to_go

PLANNERS = {"dijkstra": MODE_DIJKSTRA, "astar": MODE_ASTAR, "greedy": MODE_GREEDY, "focal": MODE_FOCAL}
HEURISTICS = ("euclid", "octile", "optimal", "zero")


class SearchResult(NamedTuple):
    """What a search returns.

    found: whether the goal was closed.
    path: int64 (K, 2) of (row, col), start first; (0, 2) when not found.
    cost: sum of edge costs along ``path``; inf when not found.
    expanded: vertices closed, re-expansions, start and goal included (the search cost).
    evaluated: score evaluations, i.e. pushes, the start's included.
    """

    found: bool
    path: np.ndarray
    cost: float
    expanded: int
    evaluated: int


def euclid_heuristic(shape, goal) -> np.ndarray:
    """Straight-line distance to ``goal`` in cells, float64 (H, W)."""
    rr, cc = np.indices(shape, dtype=np.float64)
    dr, dc = rr - goal[0], cc - goal[1]
    return np.sqrt(dr * dr + dc * dc)  # the same operations as the kernel's, so bit-identical


def octile_heuristic(shape, goal) -> np.ndarray:
    """Octile distance to ``goal`` (8-connected, diagonal sqrt(2), no obstacles), float64 (H, W)."""
    rr, cc = np.indices(shape, dtype=np.float64)
    dr, dc = np.abs(rr - goal[0]), np.abs(cc - goal[1])
    return np.maximum(dr, dc) + (math.sqrt(2.0) - 1.0) * np.minimum(dr, dc)


def heuristic_map(free: np.ndarray, goal, heuristic, corner_cutting: bool = True) -> np.ndarray:
    """The heuristic as a float64 (H, W) array: a name from ``HEURISTICS`` or an array checked here.

    A heuristic array must have the map's shape, a real dtype and no NaN. inf marks a dead cell:
    the search never pushes it. Negative values are used as they are (greedy pops the lowest first;
    astar with negative values is no longer guaranteed optimal).
    """
    if isinstance(heuristic, str):
        if heuristic == "euclid":
            return euclid_heuristic(free.shape, goal)
        if heuristic == "octile":
            return octile_heuristic(free.shape, goal)
        if heuristic == "zero":
            return np.zeros(free.shape, np.float64)
        if heuristic == "optimal":
            return cost_to_go(free, goal, corner_cutting).astype(np.float64)
        raise ValueError(
            f"heuristic: unknown heuristic {heuristic!r}; choose one of {', '.join(HEURISTICS)} or pass an array"
        )
    h = np.asarray(heuristic)
    if h.shape != free.shape:
        raise ValueError(f"heuristic: expected shape {free.shape} (the map's), got {h.shape}")
    if not (np.issubdtype(h.dtype, np.floating) or np.issubdtype(h.dtype, np.integer)):
        raise ValueError(f"heuristic: expected a float array, got dtype {h.dtype}")
    h = np.ascontiguousarray(h, np.float64)
    if np.isnan(h).any():
        raise ValueError(f"heuristic: holds {int(np.isnan(h).sum())} NaN values")
    return h


def successors(free: np.ndarray, v, corner_cutting: bool = True):
    """(u, edge cost) for every valid edge from cell ``v``, in the kernels' neighbour order: the
    edge rule of ``kernels.searchparts`` in Python (a free neighbour inside the map; without corner
    cutting a diagonal also needs both cardinal cells beside it free)."""
    H, W = free.shape
    r, c = v
    for (dr, dc), cost in zip(OFFSETS, COSTS):
        nr, nc = r + dr, c + dc
        if not (0 <= nr < H and 0 <= nc < W) or not free[nr, nc]:
            continue
        if not corner_cutting and dr != 0 and dc != 0 and not (free[r + dr, c] and free[r, c + dc]):
            continue
        yield (nr, nc), cost


def path_cost(path: np.ndarray) -> float:
    """Sum of edge costs (1 cardinal, sqrt(2) diagonal) along a (K, 2) path."""
    if len(path) < 2:
        return 0.0
    d = np.abs(np.diff(np.asarray(path, np.int64), axis=0))
    diag = (d[:, 0] == 1) & (d[:, 1] == 1)
    return float(np.count_nonzero(~diag) + math.sqrt(2.0) * np.count_nonzero(diag))


def refine_heuristic(h, free, goal, sweeps: int, corner_cutting: bool = True, kind: str = "gauss-seidel") -> np.ndarray:
    """``sweeps`` TD (Bellman) sweeps of eq. 5 on a heuristic, float64 (H, W) in cells.

    Each sweep sets h(v) = min over valid successors v' of (cost(v, v') + h(v')), with h(goal) = 0
    and inf on blocked cells. ``kind`` "gauss-seidel" (the default) updates in place, cell by cell,
    in the four raster orders in turn, one pass per sweep; "jacobi" computes every cell from the
    previous sweep (:func:`tkheur.grid.fields.td_sweep`). Started from a learned heuristic, a few sweeps
    repair its local errors; enough of them give the exact cost-to-go on the goal's region.
    ``sweeps = 0`` returns ``h`` (as float64, blocked cells inf).
    """
    from tkheur.grid.fields import td_sweep

    fr = as_free(free)
    g = as_free_cell(goal, fr, "goal")
    if not isinstance(sweeps, (int, np.integer)) or sweeps < 0:
        raise ValueError(f"sweeps: must be a non-negative integer, got {sweeps!r}")
    arr = heuristic_map(fr, g, h, corner_cutting)
    finite = np.where(np.isfinite(arr), arr, np.float32(3.0e38))  # td_sweep works in float32
    out = td_sweep(finite.astype(np.float32), fr, np.array([g]), int(sweeps), corner_cutting, kind).astype(np.float64)
    out[out >= 1e38] = np.inf
    return out


def plan(
    free,
    start,
    goal,
    planner: str = "greedy",
    heuristic="euclid",
    reopen: bool = True,
    corner_cutting: bool = True,
    max_expansions=None,
    *,
    w: float = 1.1,
) -> SearchResult:
    """Search ``free`` (bool (H, W), True = free) from ``start`` to ``goal``, both (row, col).

    planner: "dijkstra" (score g), "astar" (g + h) or "greedy" (h), Algorithm 1 of the paper; or
    "focal": focal search, OPEN by g + octile, expanding from FOCAL (f <= w * f_min) the vertex of
    least ``heuristic``; with ``reopen`` its path costs at most ``w`` x optimal (``kernels.focal``).
    heuristic: "euclid", "octile", "optimal" (the BD cost-to-go), "zero", or a float (H, W) array.
    reopen: re-open closed vertices whose cost-so-far improves (Algorithm 1); False skips them.
    max_expansions: stop, with found=False, after this many expansions.
    w: focal search's suboptimality bound, a finite number >= 1 (other planners ignore it).
    An unreachable goal is not an error: the result has found=False. Searches that can re-open
    vertices (greedy, or any heuristic array, with ``reopen=True``) first check that the goal is
    reachable at all and answer found=False with ``expanded == 0`` when it is not; the other
    searches exhaust the reachable cells, as Algorithm 1 does.
    """
    if planner not in PLANNERS:
        raise ValueError(f"planner: unknown planner {planner!r}; choose one of {', '.join(PLANNERS)}")
    fr = as_free(free)
    s = as_free_cell(start, fr, "start")
    g = as_free_cell(goal, fr, "goal")
    if max_expansions is not None and (not isinstance(max_expansions, (int, np.integer)) or max_expansions < 1):
        raise ValueError(f"max_expansions: must be a positive integer or None, got {max_expansions!r}")
    if planner == "focal" and not (
        isinstance(w, (int, float, np.integer, np.floating)) and math.isfinite(w) and w >= 1
    ):
        raise ValueError(f"w: focal search needs a finite bound >= 1, got {w!r}")
    if (
        reopen
        and (planner in ("greedy", "focal") or not isinstance(heuristic, str))
        and not connected(fr, s, g, corner_cutting)
    ):
        # Re-opening makes an exhaustive search label-correcting: on a large map whose goal cannot
        # be reached it may re-expand for hours. Answer from the connected components instead.
        return SearchResult(False, np.zeros((0, 2), np.int64), math.inf, 0, 0)
    if planner == "dijkstra":
        h = "zero"
    elif isinstance(heuristic, str) and heuristic in _H_KIND and planner != "focal":
        h = heuristic  # computed on the fly inside the kernel
    else:
        h = heuristic_map(fr, g, heuristic, corner_cutting)
    return run_search(
        fr,
        s,
        g,
        PLANNERS[planner],
        h,
        reopen=reopen,
        corner_cutting=corner_cutting,
        max_expansions=max_expansions,
        w=float(w),
    )


def connected(free: np.ndarray, a, b, corner_cutting: bool = True) -> bool:
    """True iff cells ``a`` and ``b`` are joined by valid edges (8-connected free cells; without
    corner cutting, 4-connected, since a valid diagonal always has a cardinal detour)."""
    from scipy.ndimage import label

    structure = np.ones((3, 3), bool) if corner_cutting else np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], bool)
    lab, _ = label(free, structure=structure)
    return bool(lab[a] == lab[b] and lab[a] != 0)


def run_search(
    free,
    start,
    goal,
    mode,
    h,
    *,
    reopen: bool = True,
    corner_cutting: bool = True,
    max_expansions=None,
    trace=None,
    w: float = 1.1,
    buffers: Optional["SearchBuffers"] = None,
) -> SearchResult:
    """Run the compiled search on checked inputs (see :func:`plan`).

    ``h`` is a float64 (H, W) array, or one of "euclid", "octile", "zero", computed in the kernel
    (``MODE_FOCAL`` needs an array). ``trace``: an int32 array that receives the first
    ``len(trace)`` expanded vertices as flat indices (row * W + col), in expansion order; see
    :func:`trace_search`. ``w``: the bound of ``MODE_FOCAL``. ``buffers``: work arrays kept across
    queries on maps of this size (:class:`SearchBuffers`); fresh ones when None.
    """
    return _search(free, start, goal, mode, h, reopen, corner_cutting, max_expansions, trace, w, buffers)[0]


class SearchBuffers:
    """The work array of the compiled search, kept for many queries on maps of one size.

    A fresh array costs more than the search itself on a short query: the kernel's first writes
    fault its pages in (about 0.15 ms a query on 201x201, ``python -m eval.bench``). Pass one
    ``SearchBuffers`` to :func:`run_search` for every query on maps of its cell count. Nothing is
    cleared between queries: each query has a new stamp, and a cell of another stamp reads as
    unreached (``kernels.search_io``). A result never aliases the buffers. Not for two
    searches at once."""

    def __init__(self, n_cells: int):
        self.n = int(n_cells)
        self.stamp = 0
        self.array = np.zeros(0, np.int64)

    def work(self, layout: WorkLayout):
        """(work int64, stamp): an array of at least ``layout.size`` entries (the kept one when it is
        large enough) and the next query's stamp."""
        if len(self.array) < layout.size or self.stamp + 1 >= MAX_STAMP:
            self.array, self.stamp = np.zeros(layout.size, np.int64), 0  # every stamp 0: no query's
        self.stamp += 1
        return self.array, self.stamp


def _search(free, start, goal, mode, h, reopen, corner_cutting, max_expansions, trace, w=1.1, buffers=None):
    """The kernel call behind :func:`run_search`: (SearchResult, work int64, its WorkLayout), the
    work array the kept one of ``buffers`` when given (see :class:`SearchBuffers`)."""
    if isinstance(mode, bool) or not isinstance(mode, (int, np.integer)) or int(mode) not in PLANNERS.values():
        raise ValueError(
            f"mode: expected one of {', '.join(f'{v} ({k})' for k, v in PLANNERS.items())}, "
            f"got {mode!r} (plan() takes the names)"
        )
    runtime.ensure_init()
    H, W = free.shape
    n = H * W
    fu = np.ascontiguousarray(free).view(np.uint8).reshape(-1)  # the kernels index the map flat
    if isinstance(h, str):
        if mode == MODE_FOCAL:
            raise ValueError("h: focal search reads a heuristic array")
        hkind, harr = _H_KIND[h], _DUMMY_H
    else:
        hkind, harr = H_ARRAY, np.ascontiguousarray(h, np.float64).reshape(-1)
    if buffers is None or buffers.n != n:
        if buffers is not None:
            raise ValueError(f"buffers: kept for maps of {buffers.n} cells, this map has {n}")
        buffers = SearchBuffers(n)
    cfg = GridConfig(bool(corner_cutting))
    kernel = focal_kernel(cfg) if mode == MODE_FOCAL else search_kernel(cfg)
    cap = max(1024, 2 * n)
    n_trace = 0 if trace is None else len(trace)
    max_exp = 0 if max_expansions is None else int(max_expansions)
    while True:
        layout = WorkLayout.of(n, cap, 3 if mode == MODE_FOCAL else 1, n_trace)
        work, stamp = buffers.work(layout)
        SearchIO(start, goal, mode, bool(reopen), max_exp, hkind, cap, (H, W)).pack(work, layout, stamp, w)
        kernel(fu, harr, work)
        out = SearchOutput.unpack(work, layout)
        if not out.overflow:
            break
        cap *= 2  # the heap was full: rerun with twice the room (needs > 2 pushes per cell)
    if n_trace:
        k = min(out.expanded, n_trace)
        trace[:k] = work[layout.trace : layout.trace + k]
    cost = path_cost(out.path) if out.found else math.inf
    return SearchResult(out.found, out.path, cost, out.expanded, out.evaluated), work, layout


def closed_cost_to_go(free, start, goal, corner_cutting=True):
    """A* (octile, consistent) from ``goal`` towards ``start``: (path start -> goal, cost-to-go (H, W)
    float64 exact on the closed set and inf elsewhere, closed-set mask (H, W) bool).

    The graph is undirected with symmetric costs, so the g-value of a vertex the backward search
    closed is its exact cost-to-go to ``goal``; with a consistent heuristic nothing re-opens.
    """
    res, work, layout = _search(free, goal, start, MODE_ASTAR, "octile", True, corner_cutting, None, None)
    g, closed = layout.g_and_closed(work)
    mask = closed.reshape(free.shape)
    ctg = np.where(mask, g.reshape(free.shape), np.inf)
    return SearchResult(res.found, res.path[::-1].copy(), res.cost, res.expanded, res.evaluated), ctg, mask


_H_KIND = {"euclid": H_EUCLID, "octile": H_OCTILE, "zero": H_ZERO}
_DUMMY_H = np.zeros(1, np.float64)  # read-only placeholder when the kernel computes h itself


def trace_search(free, start, goal, mode, h, *, limit: int = 1_000_000, **search):
    """:func:`run_search` (``search``: its keywords ``reopen``, ``corner_cutting``, ``max_expansions``,
    ``w``), also returning the first ``limit`` expanded cells in order, int (K, 2)."""
    H, W = free.shape
    buf = np.empty(max(1, int(limit)), np.int32)
    res = run_search(free, start, goal, mode, h, trace=buf, **search)
    k = min(res.expanded, len(buf))
    flat = buf[:k].astype(np.int64)
    return res, np.stack([flat // W, flat % W], axis=1)


def is_valid_path(free, path, start, goal, corner_cutting: bool = True) -> bool:
    """True iff ``path`` runs from start to goal over free cells along valid 8-connected edges."""
    free = np.asarray(free, bool)
    p = np.asarray(path, np.int64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
        return False
    if tuple(p[0]) != tuple(start) or tuple(p[-1]) != tuple(goal):
        return False
    H, W = free.shape
    if (p[:, 0] < 0).any() or (p[:, 0] >= H).any() or (p[:, 1] < 0).any() or (p[:, 1] >= W).any():
        return False
    if not free[p[:, 0], p[:, 1]].all():
        return False
    d = np.diff(p, axis=0)
    if (np.abs(d) > 1).any() or (np.abs(d).sum(axis=1) == 0).any():
        return False
    if not corner_cutting:
        diag = (d[:, 0] != 0) & (d[:, 1] != 0)
        a = p[:-1][diag]
        dd = d[diag]
        if not (free[a[:, 0] + dd[:, 0], a[:, 1]].all() and free[a[:, 0], a[:, 1] + dd[:, 1]].all()):
            return False
    return True


__all__ = [
    "SearchResult",
    "plan",
    "run_search",
    "closed_cost_to_go",
    "heuristic_map",
    "path_cost",
    "is_valid_path",
    "OFFSETS",
    "COSTS",
]
