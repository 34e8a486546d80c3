"""Training targets of the paper's three methods, for a batch of maps.

- ``bd``: the dense backward cost-to-go from a random goal; the mask is every reachable free cell (eq. 4).
- ``sparse``: a random start and goal, resampled until A* finds a path; the target is the
  cost-to-go along that path (suffix sums of its edge costs) and the mask is 1 only on the path.
  Two options add labels without any whole-map search: more paths to the same goal
  (``paths``), and ``labels="closed"``, which runs the A* backward (goal -> start) and labels
  every vertex it closed with its g-value, the exact cost-to-go (see
  :func:`tkheur.planning.closed_cost_to_go`).
- ``sparse-td``: ``sparse`` plus the TD term of eq. 6, built from the current prediction during
  training (see :func:`td_targets`).

All values are in cells; the trainer divides them by ``target_scale``.
"""
import math
from typing import List, NamedTuple

import numpy as np

from tkheur.fields import cost_to_go_batch, td_sweep
from tkheur.planning import MODE_ASTAR, closed_cost_to_go, run_search

TARGETS = ("bd", "sparse", "sparse-td")
SPARSE_LABELS = ("path", "closed")


class Batch(NamedTuple):
    """Targets of B maps; arrays are (B, H, W) unless said otherwise."""

    free: np.ndarray  # bool
    starts: np.ndarray  # int (B, 2)
    goals: np.ndarray  # int (B, 2)
    target: np.ndarray  # float32, cells; 0 where the mask is 0
    mask: np.ndarray  # bool
    paths: List[np.ndarray]  # (K_i, 2) per map for sparse targets; empty for bd (no path is searched)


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


def sample_path(free: np.ndarray, rng: np.random.Generator, corner_cutting=True, tries: int = 100):
    """Random (start, goal, path) with start != goal, resampled until A* (octile) finds a path."""
    cells = _free_cells(free)
    for _ in range(tries):
        i, j = rng.choice(len(cells), size=2, replace=False)
        s, g = tuple(int(x) for x in cells[i]), tuple(int(x) for x in cells[j])
        res = run_search(free, s, g, MODE_ASTAR, "octile", True, corner_cutting)
        if res.found:
            return s, g, res.path
    raise ValueError(f"map: no connected start/goal pair found in {tries} tries")


def bd_targets(free: np.ndarray, rng: np.random.Generator, corner_cutting=True) -> Batch:
    """Dense targets: BD cost-to-go of B maps (bool (B, H, W)) from random goals, batched."""
    B = free.shape[0]
    goals = np.array([_free_cells(f)[rng.integers(int(f.sum()))] for f in free], np.int64)
    ctg = cost_to_go_batch(free, goals, corner_cutting)  # (B, H, W)
    mask = np.isfinite(ctg)
    starts = np.empty_like(goals)
    for b in range(B):
        reach = np.argwhere(mask[b])
        starts[b] = reach[rng.integers(len(reach))]
    return Batch(free, starts, goals, np.where(mask, ctg, 0.0).astype(np.float32), mask, [])


def sparse_targets(free: np.ndarray, rng: np.random.Generator, corner_cutting=True, paths: int = 1, labels: str = "path") -> Batch:
    """Sparse targets from A* searches; the mask is the labelled cells.

    The first search of each map joins a random start and goal (the paper's one path per map);
    ``paths - 1`` more join further random starts to the same goal. ``labels`` "path" labels the
    A* paths (the paper); "closed" runs each A* backward from the goal and labels its whole closed
    set. Overlapping labels agree: each is the exact cost-to-go.
    """
    if paths < 1:
        raise ValueError(f"paths: must be >= 1, got {paths}")
    if labels not in SPARSE_LABELS:
        raise ValueError(f"labels: unknown sparse labels {labels!r}; choose from {', '.join(SPARSE_LABELS)}")
    B, H, W = free.shape
    target = np.zeros((B, H, W), np.float32)
    mask = np.zeros((B, H, W), bool)
    starts, goals, out_paths = np.empty((B, 2), np.int64), np.empty((B, 2), np.int64), []
    for b in range(B):
        if labels == "path":
            s, g, path = sample_path(free[b], rng, corner_cutting)
        else:
            s, g, path, ctg, closed = _sample_closed(free[b], rng, corner_cutting)
            target[b][closed], mask[b] = ctg[closed], closed
        starts[b], goals[b] = s, g
        found = [path]
        if paths > 1:
            cells = _free_cells(free[b])
            for i in rng.choice(len(cells), size=paths - 1):
                s2 = tuple(int(x) for x in cells[i])
                if s2 == g or mask[b, s2[0], s2[1]]:
                    continue
                if labels == "path":
                    res = run_search(free[b], s2, g, MODE_ASTAR, "octile", True, corner_cutting)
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


def _sample_closed(free, rng, corner_cutting, tries: int = 100):
    """Like :func:`sample_path`, by a backward A*: (start, goal, path, cost-to-go, closed mask)."""
    cells = _free_cells(free)
    for _ in range(tries):
        i, j = rng.choice(len(cells), size=2, replace=False)
        s, g = tuple(int(x) for x in cells[i]), tuple(int(x) for x in cells[j])
        res, ctg, closed = closed_cost_to_go(free, s, g, corner_cutting)
        if res.found:
            return s, g, res.path, ctg, closed
    raise ValueError(f"map: no connected start/goal pair found in {tries} tries")


def make_targets(kind: str, free: np.ndarray, rng: np.random.Generator, corner_cutting=True, paths: int = 1,
                 labels: str = "path") -> Batch:
    """Targets of ``kind`` ("bd", "sparse" or "sparse-td") for B maps; ``paths`` and ``labels`` as in
    :func:`sparse_targets`."""
    if kind == "bd":
        return bd_targets(free, rng, corner_cutting)
    if kind in ("sparse", "sparse-td"):
        return sparse_targets(free, rng, corner_cutting, paths, labels)
    raise ValueError(f"target: unknown target {kind!r}; choose from {', '.join(TARGETS)}")


def td_targets(pred_cells: np.ndarray, batch: Batch, steps: int = 3, corner_cutting=True):
    """The TD target h~ and its mask M_TD (eq. 6) from a prediction in cells, (B, H, W).

    h~ starts from the prediction with h~(goal) = 0 and inf at blocked cells, then takes ``steps``
    Taichi TD sweeps. M_TD is 1 on free cells off the path where h~ is finite.
    """
    h = td_sweep(pred_cells.astype(np.float32), batch.free, batch.goals, steps, corner_cutting)
    m = batch.free & ~batch.mask & np.isfinite(h)
    return np.where(m, h, 0.0).astype(np.float32), m


__all__ = ["Batch", "TARGETS", "SPARSE_LABELS", "bd_targets", "sparse_targets", "make_targets", "td_targets", "path_cost_to_go", "sample_path"]
