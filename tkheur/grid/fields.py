"""Dense fields on grids: obstacle distance, goal distance, backward cost-to-go, TD sweeps.

Thin, checked wrappers over the Taichi kernels in ``kernels/``: they validate the input, allocate
the outputs and call the kernel.
"""

from typing import Optional

import numpy as np

from kernels.common import GridConfig
from kernels.costtogo import sweep_kernel, td_gauss_seidel_kernel, td_step_kernel
from kernels.distance import (
    SERIAL_CELLS,
    DistanceConfig,
    edt_kernel,
    features_kernel,
    goal_distance_kernel,
    scratch_size,
)
from tkheur.core import runtime
from tkheur.grid.checks import as_cell, as_free, as_free_batch


def _u8(free: np.ndarray) -> np.ndarray:
    """A bool map or batch as the kernels take it: uint8, flat (1D)."""
    return np.ascontiguousarray(free).view(np.uint8).reshape(-1)


def _flat(a: np.ndarray) -> np.ndarray:
    """An array this module allocated (C-contiguous) as the kernels take it: flat (1D), a view of the
    same memory (``kernels.distance``)."""
    return a.reshape(-1)


def distance_config(shape) -> DistanceConfig:
    """The distance kernels' config for a batch of ``shape`` (B, H, W): on the CPU, serial up to
    ``SERIAL_CELLS`` cells, where a parallel loop's dispatch costs more than it shares
    (``kernels.distance``); on CUDA always parallel."""
    B, H, W = shape
    return DistanceConfig(serial=runtime.current_arch() == "cpu" and B * H * W <= SERIAL_CELLS)


def obstacle_distance(free) -> np.ndarray:
    """Exact Euclidean distance from the nearest obstacle, float32, (H, W) or (B, H, W).

    Equals ``scipy.ndimage.distance_transform_edt(free)``; 0 on obstacles; inf on a map with no
    obstacle at all.
    """
    runtime.ensure_init()
    single = np.ndim(free) == 2
    fb = as_free_batch(free)
    B, H, W = fb.shape
    cfg = distance_config(fb.shape)
    g = np.empty((B, H, W), np.int32)
    e = np.empty(scratch_size(fb.shape, cfg), np.int32)
    out = np.empty((B, H, W), np.float32)
    edt_kernel(cfg)(_u8(fb), _flat(g), e, _flat(out), B, H, W)
    return out[0] if single else out


def feature_channels(
    free, goals, dist_scale: float, goal_scale: float, cfg: Optional[DistanceConfig] = None
) -> np.ndarray:
    """The CNN's three feature channels of B maps in one pass, float32 (B, 3, H, W).

    ``free`` bool (B, H, W), ``goals`` int (B, 2) (any cell, in or out of the map). Channel 0 is 1
    on obstacles; channel 1 is ``min(obstacle_distance / dist_scale, 1)``; channel 2 is the
    Euclidean distance to the goal / ``goal_scale``. ``cfg``: the kernel's schedule (default
    :func:`distance_config`).
    """
    runtime.ensure_init()
    fb = as_free_batch(free)
    B, H, W = fb.shape
    g = np.asarray(goals, np.int32).reshape(-1, 2)
    if g.shape[0] != B:
        raise ValueError(f"goals: expected {B} goals, got {g.shape[0]}")
    cfg = cfg or distance_config(fb.shape)
    sq = np.empty((B, H, W), np.int32)
    e = np.empty(scratch_size(fb.shape, cfg), np.int32)
    out = np.empty((B, 3, H, W), np.float32)
    features_kernel(cfg)(
        _u8(fb), np.ascontiguousarray(g), _flat(sq), e, _flat(out), B, H, W, float(dist_scale), float(goal_scale)
    )
    return out


def goal_distance(shape, goals) -> np.ndarray:
    """Euclidean distance (in cells) of every cell to the goal, float32.

    ``shape`` is (H, W) with ``goals`` one (row, col), or (B, H, W) with ``goals`` (B, 2).
    """
    runtime.ensure_init()
    single = len(shape) == 2
    g = np.asarray(goals, np.int32).reshape(-1, 2)
    B = 1 if single else shape[0]
    H, W = shape[-2:]
    if g.shape[0] != B:
        raise ValueError(f"goals: expected {B} goals, got {g.shape[0]}")
    out = np.empty((B, H, W), np.float32)
    goal_distance_kernel()(np.ascontiguousarray(g), out)
    return out[0] if single else out


def _check_goals(goals, fb: np.ndarray) -> np.ndarray:
    g = np.asarray(goals)
    if g.ndim == 1:
        g = g[None]
    if g.shape != (fb.shape[0], 2):
        raise ValueError(f"goals: expected shape ({fb.shape[0]}, 2), got {g.shape}")
    for i in range(g.shape[0]):
        as_cell(tuple(g[i].tolist()), fb.shape[1:], f"goals[{i}]")
    return np.ascontiguousarray(g, np.int32)


def cost_to_go_batch(free, goals, corner_cutting: bool = True, return_rounds: bool = False):
    """Backward cost-to-go of B maps at once: float32 (B, H, W), inf where the goal is unreachable.

    ``free`` bool (B, H, W), ``goals`` int (B, 2). The maps are relaxed in parallel, one per thread
    (see ``kernels/costtogo.py``). A blocked goal gives inf everywhere.
    """
    runtime.ensure_init()
    fb = as_free_batch(free)
    g = _check_goals(goals, fb)
    B, H, W = fb.shape
    dist = np.empty((B, H, W), np.float64)
    out = np.empty((B, H, W), np.float32)
    rounds = np.empty((B,), np.int32)
    sweep_kernel(GridConfig(bool(corner_cutting)))(_u8(fb), g, _flat(dist), _flat(out), rounds, B, H, W)
    return (out, rounds) if return_rounds else out


def cost_to_go(free, goal, corner_cutting: bool = True) -> np.ndarray:
    """Backward cost-to-go to ``goal`` of every cell: float32 (H, W), inf where unreachable.

    This is the "BD" field of the paper, the ``optimal`` heuristic and the dense training target,
    over the 8-connected grid of the evaluation protocol (see docs/protocol.md).
    """
    fr = as_free(free)
    r, c = as_cell(goal, fr.shape, "goal")
    return cost_to_go_batch(fr[None], np.array([[r, c]]), corner_cutting)[0]


def cost_to_go_jacobi(free, goals, corner_cutting: bool = True, check_every: int = 32) -> np.ndarray:
    """Backward cost-to-go by iterating the fully parallel Bellman step to its fixed point.

    Same result as :func:`cost_to_go_batch`; this form has one thread per cell, for devices with
    many threads (CUDA). float32 (B, H, W).
    """
    runtime.ensure_init()
    fb = as_free_batch(free)
    g = _check_goals(goals, fb)
    a = np.full(fb.shape, np.inf, np.float32)
    b = np.empty_like(a)
    step = td_step_kernel(GridConfig(bool(corner_cutting)))
    fu = _u8(fb)
    while True:
        prev = a.copy()
        for _ in range(check_every):
            step(fu, g, _flat(a), _flat(b), *fb.shape)
            a, b = b, a
        if np.array_equal(prev, a):
            return a


TD_KINDS = ("jacobi", "gauss-seidel")


def td_sweep(h, free, goals, steps: int = 3, corner_cutting: bool = True, kind: str = "jacobi") -> np.ndarray:
    """``steps`` TD updates of eq. 5 of the paper, float32 (B, H, W) (or (H, W) for one map).

    h~ starts from ``h`` with h~(goal) = 0 and inf at blocked cells; each step sets
    h~(v) = min over valid successors v' of (cost(v, v') + h~(v')).
    kind: "jacobi" (every cell from the previous step, parallel over cells: the training's TD
    target) or "gauss-seidel" (in place, cell by cell, the four raster orders in turn; a step is
    one pass over the map, and a change crosses the whole map in one pass).
    """
    runtime.ensure_init()
    if kind not in TD_KINDS:
        raise ValueError(f"kind: unknown TD sweep kind {kind!r}; choose one of {', '.join(TD_KINDS)}")
    single = np.ndim(free) == 2
    fb = as_free_batch(free)
    g = _check_goals(goals, fb)
    hb = np.array(h, np.float32, copy=True).reshape(fb.shape)
    if steps < 0:
        raise ValueError(f"steps: must be >= 0, got {steps}")
    hb[~fb] = np.inf
    hb[np.arange(fb.shape[0]), g[:, 0], g[:, 1]] = np.where(fb[np.arange(fb.shape[0]), g[:, 0], g[:, 1]], 0.0, np.inf)
    fu = _u8(fb)
    if kind == "gauss-seidel":
        if steps:
            td_gauss_seidel_kernel(GridConfig(bool(corner_cutting)))(fu, g, _flat(hb), int(steps), *fb.shape)
        return hb[0] if single else hb
    other = np.empty_like(hb)
    step = td_step_kernel(GridConfig(bool(corner_cutting)))
    for _ in range(steps):
        step(fu, g, _flat(hb), _flat(other), *fb.shape)
        hb, other = other, hb
    return hb[0] if single else hb
