"""Training targets of the paper's three methods, for a batch of maps.

- ``bd``: the dense backward cost-to-go from a random goal; the mask is every reachable free cell (eq. 4).
- ``sparse``: a random start and goal, resampled until A* finds a path; the target is the
  cost-to-go along that path (suffix sums of its edge costs) and the mask is 1 only on the path.
  Two options add labels without any whole-map search: more paths to the same goal
  (``paths``), and ``labels="closed"``, which runs the A* backward (goal -> start) and labels
  every vertex it closed with its g-value, the exact cost-to-go (see
  :func:`tkheur.grid.planning.closed_cost_to_go`).
- ``sparse-td``: ``sparse`` plus the TD term of eq. 6, built from the current prediction during
  training (see :func:`td_targets`).

All values are in cells; the trainer divides them by ``target_scale``.
"""

import math
from typing import List, NamedTuple, Optional

import numpy as np
from scipy import ndimage

from tkheur.core.errors import FieldError
from tkheur.grid.fields import cost_to_go_batch, td_sweep
from tkheur.grid.planning import MODE_ASTAR, closed_cost_to_go, euclid_heuristic, run_search

TARGETS = ("bd", "sparse", "sparse-td", "cf")
SPARSE_LABELS = ("path", "closed")
DENSE_TARGETS = ("bd", "cf")
"""The targets labelled by the whole BD field (the others label A* paths)."""


class Batch(NamedTuple):
    """Targets of B maps; arrays are (B, H, W) unless said otherwise."""

    free: np.ndarray  # bool
    starts: np.ndarray  # int (B, 2)
    goals: np.ndarray  # int (B, 2)
    target: np.ndarray  # float32, cells; 0 where the mask is 0
    mask: np.ndarray  # bool
    paths: List[np.ndarray]  # (K_i, 2) per map for sparse targets; empty for bd (no path is searched)
    weight: Optional[np.ndarray] = None  # float32, each cell's weight in the loss's sum (--visit-weight); None: 1


def _free_cells(free: np.ndarray) -> np.ndarray:
    cells = np.argwhere(free)
    if len(cells) < 2:
        raise ValueError("map: needs at least two free cells to sample a start and a goal")
    return cells


def path_cost_to_go(path: np.ndarray) -> np.ndarray:
    """Cost-to-go of every vertex of ``path`` (K, 2) to its last vertex: suffix sums of edge costs."""
    if len(path) < 2:
        return np.zeros(len(path), np.float64)
    d = np.abs(np.diff(path, axis=0))
    step = np.where((d[:, 0] == 1) & (d[:, 1] == 1), math.sqrt(2.0), 1.0)
    return np.concatenate([np.cumsum(step[::-1])[::-1], [0.0]])


def _within(cells: np.ndarray, g, reach) -> np.ndarray:
    """The rows of ``cells`` (K, 2) within straight-line distance ``reach`` of ``g``; all of them when
    ``reach`` is None or none is that near."""
    if reach is None:
        return cells
    near = cells[((cells - np.asarray(g)) ** 2).sum(1) <= reach * reach]
    return near if len(near) else cells


def _draw_pair(cells: np.ndarray, goal_cells, rng: np.random.Generator, start_cells=None, reach=None):
    """A random (start, goal) of distinct free cells; the goal from ``goal_cells`` (K, 2) when given,
    the start from ``start_cells`` (K, 2) when given and within straight-line distance ``reach`` of
    the goal when given (with either, the goal is drawn first)."""
    if start_cells is not None or reach is not None:
        gc = cells if goal_cells is None else goal_cells
        g = tuple(int(x) for x in gc[rng.integers(len(gc))])
        sc = cells if start_cells is None else start_cells
        others = _within(sc[(sc[:, 0] != g[0]) | (sc[:, 1] != g[1])], g, reach)
        pool = others if len(others) else cells[(cells[:, 0] != g[0]) | (cells[:, 1] != g[1])]
        return tuple(int(x) for x in pool[rng.integers(len(pool))]), g
    if goal_cells is None:
        i, j = rng.choice(len(cells), size=2, replace=False)
        return tuple(int(x) for x in cells[i]), tuple(int(x) for x in cells[j])
    g = tuple(int(x) for x in goal_cells[rng.integers(len(goal_cells))])
    while True:
        s = tuple(int(x) for x in cells[rng.integers(len(cells))])
        if s != g:
            return s, g


def _goal_cells(free: np.ndarray, goal_mask):
    """Candidate goals of one map, int (K, 2): free cells of ``goal_mask`` (all if None or none free)."""
    if goal_mask is None:
        return None
    cells = np.argwhere(free & goal_mask)
    return cells if len(cells) else None


def sample_path(
    free: np.ndarray,
    rng: np.random.Generator,
    corner_cutting=True,
    tries: int = 100,
    goal_mask=None,
    start_mask=None,
    reach=None,
):
    """Random (start, goal, path) with start != goal, resampled until A* (octile) finds a path.

    ``goal_mask`` (H, W) bool, optional, restricts the goal to its free cells (the start stays
    uniform); ``start_mask`` likewise the start; ``reach`` (cells), optional, draws the start within
    that straight-line distance of the goal (``--curriculum``).
    """
    cells = _free_cells(free)
    gc = _goal_cells(free, goal_mask)
    sc = _goal_cells(free, start_mask)
    for _ in range(tries):
        s, g = _draw_pair(cells, gc, rng, sc, reach)
        res = run_search(free, s, g, MODE_ASTAR, "octile", corner_cutting=corner_cutting)
        if res.found:
            return s, g, res.path
    raise ValueError(f"map: no connected start/goal pair found in {tries} tries")


def bd_targets(free: np.ndarray, rng: np.random.Generator, corner_cutting=True, goal_masks=None, reach=None) -> Batch:
    """Dense targets: BD cost-to-go of B maps (bool (B, H, W)) from random goals, batched.

    ``goal_masks`` (B, H, W) bool, optional, restricts each map's goal to its free cells there;
    ``reach`` (cells), optional, keeps only the labels within that straight-line distance of the
    goal (``--curriculum``).
    """
    B = free.shape[0]
    goals = np.empty((B, 2), np.int64)
    for b in range(B):
        gc = _goal_cells(free[b], None if goal_masks is None else goal_masks[b])
        cells = _free_cells(free[b]) if gc is None else gc
        goals[b] = cells[rng.integers(len(cells))]
    ctg = cost_to_go_batch(free, goals, corner_cutting)  # (B, H, W)
    mask = np.isfinite(ctg)
    if reach is not None:  # the labels near the goal (the goal itself always)
        for b in range(B):
            mask[b] &= euclid_heuristic(free.shape[1:], goals[b]) <= reach
    starts = np.empty_like(goals)
    for b in range(B):
        labelled = np.argwhere(mask[b])
        starts[b] = labelled[rng.integers(len(labelled))]
    return Batch(free, starts, goals, np.where(mask, ctg, 0.0).astype(np.float32), mask, [])


def sparse_targets(
    free: np.ndarray,
    rng: np.random.Generator,
    corner_cutting=True,
    paths: int = 1,
    labels: str = "path",
    goal_masks=None,
    start_masks=None,
    reach=None,
) -> Batch:
    """Sparse targets from A* searches; the mask is the labelled cells.

    The first search of each map joins a random start and goal (the paper's one path per map);
    ``paths - 1`` more join further random starts to the same goal. ``labels`` "path" labels the
    A* paths (the paper); "closed" runs each A* backward from the goal and labels its whole closed
    set. Overlapping labels agree: each is the exact cost-to-go. ``goal_masks`` as in :func:`bd_targets`;
    ``start_masks`` (B, H, W) bool, optional, restricts every search's start to its free cells
    (``--hard-starts``; path labels only); ``reach`` (cells), optional, draws every start within
    that straight-line distance of the goal (``--curriculum``; path labels only).
    """
    if start_masks is not None and labels != "path":
        raise ValueError(f"start_masks: restrict the starts of path labels, not of {labels!r} labels")
    if reach is not None and labels != "path":
        raise ValueError(f"reach: restricts the starts of path labels, not of {labels!r} labels")
    if paths < 1:
        raise ValueError(f"paths: must be >= 1, got {paths}")
    if labels not in SPARSE_LABELS:
        raise ValueError(f"labels: unknown sparse labels {labels!r}; choose from {', '.join(SPARSE_LABELS)}")
    B, H, W = free.shape
    target = np.zeros((B, H, W), np.float32)
    mask = np.zeros((B, H, W), bool)
    starts, goals, out_paths = np.empty((B, 2), np.int64), np.empty((B, 2), np.int64), []
    for b in range(B):
        gm = None if goal_masks is None else goal_masks[b]
        sm = None if start_masks is None else start_masks[b]
        if labels == "path":
            s, g, path = sample_path(free[b], rng, corner_cutting, goal_mask=gm, start_mask=sm, reach=reach)
        else:
            s, g, path, ctg, closed = _sample_closed(free[b], rng, corner_cutting, goal_mask=gm)
            target[b][closed], mask[b] = ctg[closed], closed
        starts[b], goals[b] = s, g
        found = [path]
        if paths > 1:
            cells = _free_cells(free[b])
            if sm is not None:  # the further starts from the start mask too
                sc = _goal_cells(free[b], sm)
                cells = cells if sc is None else sc
            cells = _within(cells, g, reach)  # the further starts within reach too
            for i in rng.choice(len(cells), size=paths - 1):
                s2 = tuple(int(x) for x in cells[i])
                if s2 == g or mask[b, s2[0], s2[1]]:
                    continue
                if labels == "path":
                    res = run_search(free[b], s2, g, MODE_ASTAR, "octile", corner_cutting=corner_cutting)
                else:
                    res, ctg, closed = closed_cost_to_go(free[b], s2, g, corner_cutting)
                    new = closed & ~mask[b]
                    target[b][new], mask[b] = ctg[new], mask[b] | closed
                if res.found and labels == "path":
                    found.append(res.path)
        for p in found:  # path labels; closed mode keeps only the first path (its start may end the search unclosed)
            target[b, p[:, 0], p[:, 1]] = path_cost_to_go(p)
            mask[b, p[:, 0], p[:, 1]] = True
        out_paths.append(path)
    return Batch(free, starts, goals, target, mask, out_paths)


def _sample_closed(free, rng, corner_cutting, tries: int = 100, goal_mask=None):
    """Like :func:`sample_path`, by a backward A*: (start, goal, path, cost-to-go, closed mask)."""
    cells = _free_cells(free)
    gc = _goal_cells(free, goal_mask)
    for _ in range(tries):
        s, g = _draw_pair(cells, gc, rng)
        res, ctg, closed = closed_cost_to_go(free, s, g, corner_cutting)
        if res.found:
            return s, g, res.path, ctg, closed
    raise ValueError(f"map: no connected start/goal pair found in {tries} tries")


def symmetry(a: np.ndarray, k: int) -> np.ndarray:
    """The ``k``-th of the 8 symmetries of the square grid (k in 0..7) applied to the last two axes:
    bit 0 flips rows, bit 1 flips columns, bit 2 transposes. Each keeps 8-connected move costs, so
    cost-to-go fields transform with the map."""
    if k & 4:
        a = np.swapaxes(a, -1, -2)
    if k & 1:
        a = a[..., ::-1, :]
    if k & 2:
        a = a[..., :, ::-1]
    return np.ascontiguousarray(a)


def corner_mask(shape, box: int) -> np.ndarray:
    """Cells within ``box`` cells (Chebyshev) of one of the four corners of a (H, W) map, bool (H, W)."""
    H, W = shape
    r = np.minimum(np.arange(H), np.arange(H)[::-1])[:, None]
    c = np.minimum(np.arange(W), np.arange(W)[::-1])[None, :]
    return (r < box) & (c < box)


def make_targets(kind: str, free: np.ndarray, rng: np.random.Generator, corner_cutting=True, **options) -> Batch:
    """Targets of ``kind`` ("bd", "sparse", "sparse-td" or "cf", BD's labels) for B maps. ``options``
    are :func:`sparse_targets`' keywords (``paths``, ``labels``, ``goal_masks``, ``start_masks``,
    ``reach``); dense targets take ``goal_masks`` and ``reach`` (which keeps the labels near the goal,
    as in :func:`bd_targets`), and have no starts to restrict."""
    if kind in DENSE_TARGETS:  # cf: the same dense labels, learned as a correction factor
        if options.get("start_masks") is not None:
            raise FieldError("start_masks", "BD targets have no path starts to restrict")
        return bd_targets(free, rng, corner_cutting, options.get("goal_masks"), options.get("reach"))
    if kind in ("sparse", "sparse-td"):
        return sparse_targets(free, rng, corner_cutting, **options)
    raise FieldError("target", f"unknown target {kind!r}; choose from {', '.join(TARGETS)}")


def goal_region(free: np.ndarray, goals: np.ndarray, corner_cutting=True) -> np.ndarray:
    """Cells that can reach their map's goal, bool (B, H, W), by connected-component labelling.

    With corner cutting the grid is 8-connected between free cells; without it a diagonal move
    needs both cardinal neighbours free, so a diagonal step never joins two 4-connected
    components and 4-connectivity gives the same regions. No search runs.
    """
    free = np.asarray(free, bool)
    structure = np.ones((3, 3), bool) if corner_cutting else ndimage.generate_binary_structure(2, 1)
    out = np.zeros_like(free)
    for b in range(free.shape[0]):
        r, c = int(goals[b][0]), int(goals[b][1])
        if not free[b, r, c]:
            continue
        labels, _ = ndimage.label(free[b], structure=structure)
        out[b] = labels == labels[r, c]
    return out


def td_targets(pred_cells: np.ndarray, batch: Batch, steps: int = 3, corner_cutting=True):
    """The TD target h~ and its mask M_TD (eq. 6) from a prediction in cells, (B, H, W).

    h~ starts from the prediction with h~(goal) = 0 and inf at invalid cells, then takes ``steps``
    Taichi TD sweeps. Invalid cells are the blocked ones and, as in the paper, the free cells
    closed off from the goal: a region without the goal has no finite TD fixed point, and the
    term there would drive the prediction down without bound. M_TD is 1 on the cells of the
    goal's connected region off the sparse labels.
    """
    region = goal_region(batch.free, batch.goals, corner_cutting)
    h = td_sweep(pred_cells.astype(np.float32), region, batch.goals, steps, corner_cutting)
    m = region & ~batch.mask & np.isfinite(h)
    return np.where(m, h, 0.0).astype(np.float32), m


__all__ = [
    "Batch",
    "TARGETS",
    "DENSE_TARGETS",
    "SPARSE_LABELS",
    "bd_targets",
    "sparse_targets",
    "make_targets",
    "td_targets",
    "goal_region",
    "symmetry",
    "corner_mask",
    "path_cost_to_go",
    "sample_path",
]
