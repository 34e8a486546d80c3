"""Distance features: exact Euclidean distance from obstacles, and distance from the goal.

The obstacle distance is the exact Euclidean distance transform of Felzenszwalb & Huttenlocher
(2012): a 1D pass down every column, then the lower envelope of parabolas along every row. It
equals ``scipy.ndimage.distance_transform_edt(free)`` on maps with at least one obstacle; a map
without obstacles gets inf everywhere.

Exact in integers. The squared vertical distances are int32, and the boundary where two parabolas
meet is kept as a fraction of two integers: the row pass compares boundaries by cross-multiplying in
int64, with no division and no rounding (``_envelope``).

Schedules (``DistanceConfig``). Both passes work on whole lines, and a single 224 x 224 map has only
224 of them: Taichi's CPU backend would hand all of them to one thread (see
``kernels.common.MAP_STRIDE``). So the parallel schedule cuts the work into chunks of ``LINES`` lines
(columns, then rows) and loops over ``chunks * MAP_STRIDE`` iterations, one chunk per CPU work unit.
The column pass walks its chunk of columns row by row, so every access is contiguous. On one small
map the dispatch of a parallel loop costs more than the work it shares, so the serial schedule runs
both passes on the calling thread; the wrappers pick it up to ``SERIAL_CELLS`` cells.

``features_kernel`` fuses the CNN's three input channels into the row pass: one launch runs both
passes and writes the obstacle map, the scaled and clipped obstacle distance and the scaled goal distance
(``tkheur.learning.features`` documents the channels).
"""

import functools
from dataclasses import dataclass

import taichi as ti

from kernels.common import F32_3, I32_2, I32_3, MAP_STRIDE, U8_3

LINES = 16  # lines (columns or rows) per parallel work unit
F32_4 = ti.types.ndarray(dtype=ti.f32, ndim=4)
NONE = 1 << 30
"""The squared vertical distance of a column without obstacles: larger than any real one (maps up to
2896 cells a side keep every squared distance below 2^24, exact in float32)."""


@dataclass(frozen=True)
class DistanceConfig:
    """Static (compile-time) options of the distance kernels.

    serial: run both passes on the calling thread, in order. A parallel loop costs a dispatch to
    Taichi's thread pool; on one 224 x 224 map that costs more than the work it shares
    (``SERIAL_CELLS``; both schedules are timed by ``python -m eval.bench``)."""

    serial: bool = False


SERIAL_CELLS = 1 << 16
"""Up to this many cells in a batch (one 256 x 256 map), the wrappers run the serial kernels."""


def work_units(shape, cfg: DistanceConfig) -> int:
    """How many parallel work units the row pass of (B, H, W) maps has: one per chunk of ``LINES`` rows
    (1 when serial). Each needs its own scratch row (``scratch_shape``)."""
    B, H, _ = shape
    return 1 if cfg.serial else (B * H + LINES - 1) // LINES


def scratch_shape(shape, cfg: DistanceConfig):
    """The shape of the row pass's scratch array (int32) for (B, H, W) maps: per work unit, the lower
    envelope of the row in hand: its apexes (W), then the numerators (W + 1) and the denominators
    (W + 1) of the boundaries between them."""
    W = shape[2]
    return work_units(shape, cfg), 3 * W + 2


@ti.func
def _columns(free: ti.template(), g: ti.template(), b: ti.i32, c0: ti.i32, c1: ti.i32):
    """g = squared vertical distance to the nearest obstacle (``NONE`` where a column has none) in
    columns [c0, c1) of map b, walked row by row, so every access is contiguous."""
    H = free.shape[1]
    for c in range(c0, c1):
        g[b, 0, c] = 0 if free[b, 0, c] == 0 else NONE
    for r in range(1, H):  # downward: distance to the nearest obstacle above
        for c in range(c0, c1):
            d = ti.min(g[b, r - 1, c] + 1, NONE)
            g[b, r, c] = 0 if free[b, r, c] == 0 else d
    for k in range(1, H):  # upward: the nearest obstacle below; row r + 1 is final, square it
        r = H - 1 - k
        for c in range(c0, c1):
            below = g[b, r + 1, c]
            g[b, r, c] = ti.min(g[b, r, c], below + 1)
            g[b, r + 1, c] = below * below if below < NONE else NONE
    for c in range(c0, c1):
        top = g[b, 0, c]
        g[b, 0, c] = top * top if top < NONE else NONE


@ti.func
def _envelope(g: ti.template(), e: ti.template(), u: ti.i32, b: ti.i32, r: ti.i32) -> ti.i32:
    """Build the lower envelope of the parabolas y = (x - q)^2 + g[q] over the finite g[q] of row r
    of map b in scratch row u: the apexes in e[u, :k+1]; the boundary between apexes i - 1 and i
    (i >= 1) is the fraction e[u, W + i] / e[u, 2W + 1 + i], with a positive denominator. Returns k
    (-1: the row has no finite g).

    Exact and without a division: two parabolas q > p meet at s = n / d with the integers
    n = (g[q] + q^2) - (g[p] + p^2) and d = 2 (q - p), and s <= s' is n d' <= n' d in int64. The top of
    the stack (apex p, its height, its left boundary n_p / d_p) is kept in registers."""
    W = g.shape[2]
    k = -1
    p, fp = 0, 0
    n_p, d_p = 0, 1
    for q in range(W):
        fq = g[b, r, q]
        if fq < NONE:
            while True:
                if k < 0:
                    k, p, fp = 0, q, fq
                    e[u, 0] = q
                    break
                n = (fq + q * q) - (fp + p * p)
                d = 2 * (q - p)
                if k > 0 and ti.cast(n, ti.i64) * d_p <= ti.cast(n_p, ti.i64) * d:  # the top one is hidden: pop it
                    k -= 1
                    p = e[u, k]
                    fp = g[b, r, p]
                    n_p, d_p = e[u, W + k], e[u, 2 * W + 1 + k]
                else:
                    k += 1
                    e[u, k] = q
                    e[u, W + k] = n
                    e[u, 2 * W + 1 + k] = d
                    p, fp, n_p, d_p = q, fq, n, d
                    break
    return k


def _row_distances_func(store):
    """``row_distances(g, e, u, b, r, k, out, scale)``: the distance of every cell (r, q) of row r of map b
    from the nearest obstacle, from the envelope with k + 1 apexes in scratch row u (``_envelope``),
    handed to ``store(out, b, r, q, distance, scale)``. The segment of column q moves on while the next
    boundary n / d lies left of q; its apex and height stay in registers. The squared distance is an
    integer below 2^24, exact in float32, so one float32 square root rounds it."""

    @ti.func
    def row_distances(g: ti.template(), e: ti.template(), u, b, r, k, out: ti.template(), scale):
        W = g.shape[2]
        j = 0
        p = e[u, 0]
        gp = g[b, r, p]
        n_next, d_next = e[u, W + 1], e[u, 2 * W + 2]
        for q in range(W):
            while j < k and n_next < q * d_next:
                j += 1
                p = e[u, j]
                gp = g[b, r, p]
                n_next, d_next = e[u, W + j + 1], e[u, 2 * W + 2 + j]
            store(out, b, r, q, ti.sqrt(ti.cast((q - p) * (q - p) + gp, ti.f32)), scale)

    return row_distances


@ti.func
def _store_distance(out: ti.template(), b, r, q, d, scale):
    out[b, r, q] = d


@ti.func
def _store_feature(out: ti.template(), b, r, q, d, scale):
    out[b, 1, r, q] = ti.min(d * scale, 1.0)


def _passes_func(cfg: DistanceConfig, row_out):
    """``passes(free, goals, g, e, out, inv_d, inv_g)``: both passes over every map. The column pass runs
    on chunks of ``LINES`` columns, then the row pass on chunks of ``LINES`` rows, each chunk one work unit
    with its own scratch row; with ``cfg.serial``, whole maps in order on the calling thread.
    ``row_out(free, goals, g, e, u, b, r, k, out, inv_d, inv_g)`` writes row r of map b from its envelope."""

    @ti.func
    def passes(
        free: ti.template(), goals: ti.template(), g: ti.template(), e: ti.template(), out: ti.template(), inv_d, inv_g
    ):
        B, H, W = free.shape[0], free.shape[1], free.shape[2]
        if ti.static(cfg.serial):
            ti.loop_config(serialize=True)
            for b in range(B):
                _columns(free, g, b, 0, W)
            ti.loop_config(serialize=True)
            for i in range(B * H):
                b, r = i // H, i % H
                row_out(free, goals, g, e, 0, b, r, _envelope(g, e, 0, b, r), out, inv_d, inv_g)
        else:
            per_map = (W + LINES - 1) // LINES
            for t in range(B * per_map * MAP_STRIDE):  # one chunk per CPU work unit (the module docstring)
                if t % MAP_STRIDE == 0:
                    chunk = t // MAP_STRIDE
                    c0 = (chunk % per_map) * LINES
                    _columns(free, g, chunk // per_map, c0, ti.min(W, c0 + LINES))
            n = B * H
            for t in range(((n + LINES - 1) // LINES) * MAP_STRIDE):
                if t % MAP_STRIDE == 0:
                    u = t // MAP_STRIDE
                    for i in range(u * LINES, ti.min(n, (u + 1) * LINES)):
                        b, r = i // H, i % H
                        row_out(free, goals, g, e, u, b, r, _envelope(g, e, u, b, r), out, inv_d, inv_g)

    return passes


@functools.lru_cache(maxsize=None)
def edt_kernel(cfg: DistanceConfig = DistanceConfig()):
    """edt(free u8 (B,H,W), g i32 (B,H,W), e i32 ``scratch_shape``, out f32 (B,H,W)): out = the Euclidean
    distance of every cell from the nearest obstacle (inf on a map with none); g = the squared vertical
    distance to one (``_columns``)."""
    row_distances = _row_distances_func(_store_distance)

    @ti.func
    def row_out(
        free: ti.template(),
        goals: ti.template(),
        g: ti.template(),
        e: ti.template(),
        u,
        b,
        r,
        k,
        out: ti.template(),
        inv_d,
        inv_g,
    ):
        if k < 0:
            for q in range(g.shape[2]):
                out[b, r, q] = ti.math.inf
        else:
            row_distances(g, e, u, b, r, k, out, 1.0)

    passes = _passes_func(cfg, row_out)

    @ti.kernel
    def edt(free: U8_3, g: I32_3, e: I32_2, out: F32_3):
        passes(free, free, g, e, out, 1.0, 1.0)  # no goals: the map stands in for them

    return edt


@functools.lru_cache(maxsize=None)
def features_kernel(cfg: DistanceConfig = DistanceConfig()):
    """features(free u8 (B,H,W), goals i32 (B,2), g, e (as in ``edt_kernel``), dist_scale f32,
    goal_scale f32, out f32 (B,3,H,W)): the CNN's three feature channels in one launch,
      out[:, 0] = 1 on obstacles, 0 on free cells;
      out[:, 1] = min(obstacle distance / dist_scale, 1);
      out[:, 2] = Euclidean distance to the goal / goal_scale.
    """
    row_distances = _row_distances_func(_store_feature)

    @ti.func
    def row_out(
        free: ti.template(),
        goals: ti.template(),
        g: ti.template(),
        e: ti.template(),
        u,
        b,
        r,
        k,
        out: ti.template(),
        inv_d,
        inv_g,
    ):
        W = g.shape[2]
        dr = ti.cast(r - goals[b, 0], ti.f32)
        for q in range(W):  # channels 0 and 2: no branches
            dc = ti.cast(q - goals[b, 1], ti.f32)
            out[b, 0, r, q] = 1.0 - ti.cast(free[b, r, q], ti.f32)
            out[b, 2, r, q] = ti.sqrt(dr * dr + dc * dc) * inv_g
        if k < 0:  # no obstacle in the map: the clipped value
            for q in range(W):
                out[b, 1, r, q] = 1.0
        else:
            row_distances(g, e, u, b, r, k, out, inv_d)

    passes = _passes_func(cfg, row_out)

    @ti.kernel
    def features(free: U8_3, goals: I32_2, g: I32_3, e: I32_2, dist_scale: ti.f32, goal_scale: ti.f32, out: F32_4):
        passes(free, goals, g, e, out, 1.0 / dist_scale, 1.0 / goal_scale)

    return features


@functools.lru_cache(maxsize=None)
def goal_distance_kernel():
    """goal_distance(goals i32 (B,2), out f32 (B,H,W)): Euclidean distance of each cell to its goal."""

    @ti.kernel
    def goal_distance(goals: I32_2, out: F32_3):
        B, H, W = out.shape[0], out.shape[1], out.shape[2]
        for b, r, c in ti.ndrange(B, H, W):
            dr = ti.cast(r - goals[b, 0], ti.f32)
            dc = ti.cast(c - goals[b, 1], ti.f32)
            out[b, r, c] = ti.sqrt(dr * dr + dc * dc)

    return goal_distance
