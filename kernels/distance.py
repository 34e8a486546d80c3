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

from kernels.common import F32_1, F32_3, I32_1, I32_2, MAP_STRIDE, U8_1

LINES = 16  # lines (columns or rows) per parallel work unit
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
    (1 when serial). Each needs its own scratch row (``scratch_size``)."""
    B, H, _ = shape
    return 1 if cfg.serial else (B * H + LINES - 1) // LINES


def scratch_size(shape, cfg: DistanceConfig):
    """The length of the row pass's scratch array (int32) for (B, H, W) maps: per work unit, the lower
    envelope of the row in hand: its apexes (W), then the numerators (W + 1) and the denominators
    (W + 1) of the boundaries between them."""
    W = shape[2]
    return work_units(shape, cfg) * (3 * W + 2)


@ti.func
def _columns(free: ti.template(), g: ti.template(), m: ti.i32, H: ti.i32, W: ti.i32, c0: ti.i32, c1: ti.i32):
    """g = squared vertical distance to the nearest obstacle (``NONE`` where a column has none) in
    columns [c0, c1) of the H x W map that starts at flat index m, walked row by row, so every access
    is contiguous."""
    for c in range(c0, c1):
        g[m + c] = 0 if free[m + c] == 0 else NONE
    for r in range(1, H):  # downward: distance to the nearest obstacle above
        row = m + r * W
        for c in range(c0, c1):
            d = ti.min(g[row - W + c] + 1, NONE)
            g[row + c] = 0 if free[row + c] == 0 else d
    for k in range(1, H):  # upward: the nearest obstacle below; row r + 1 is final, square it
        row = m + (H - 1 - k) * W
        for c in range(c0, c1):
            below = g[row + W + c]
            g[row + c] = ti.min(g[row + c], below + 1)
            g[row + W + c] = below * below if below < NONE else NONE
    for c in range(c0, c1):
        top = g[m + c]
        g[m + c] = top * top if top < NONE else NONE


@ti.func
def _envelope(g: ti.template(), e: ti.template(), row: ti.i32, W: ti.i32, u: ti.i32) -> ti.i32:
    """Build the lower envelope of the parabolas y = (x - q)^2 + g[row + q] over the finite g of the row
    that starts at flat index ``row``, in the scratch row that starts at ``u``: the apexes in
    e[u : u+k+1]; the boundary between apexes i - 1 and i (i >= 1) is the fraction
    e[u + W + i] / e[u + 2W + 1 + i], with a positive denominator. Returns k (-1: no finite g).

    Exact and without a division: two parabolas q > p meet at s = n / d with the integers
    n = (g[q] + q^2) - (g[p] + p^2) and d = 2 (q - p), and s <= s' is n d' <= n' d in int64. The top of
    the stack (apex p, its height, its left boundary n_p / d_p) is kept in registers."""
    num, den = u + W, u + 2 * W + 1
    k = -1
    p, fp = 0, 0
    n_p, d_p = 0, 1
    for q in range(W):
        fq = g[row + q]
        if fq < NONE:
            while True:
                if k < 0:
                    k, p, fp = 0, q, fq
                    e[u] = q
                    break
                n = (fq + q * q) - (fp + p * p)
                d = 2 * (q - p)
                if k > 0 and ti.cast(n, ti.i64) * d_p <= ti.cast(n_p, ti.i64) * d:  # the top one is hidden: pop it
                    k -= 1
                    p = e[u + k]
                    fp = g[row + p]
                    n_p, d_p = e[num + k], e[den + k]
                else:
                    k += 1
                    e[u + k], e[num + k], e[den + k] = q, n, d
                    p, fp, n_p, d_p = q, fq, n, d
                    break
    return k


@ti.func
def _row_distances(g: ti.template(), e: ti.template(), row, W, u, k, out: ti.template(), o, scale, clip: ti.template()):
    """out[o + q] = the distance of cell q of the row at flat index ``row`` from the nearest obstacle,
    times ``scale`` (and at most 1 with ``clip``), from the envelope with k + 1 apexes in the scratch
    row at ``u`` (``_envelope``). The segment of column q moves on while the next boundary n / d lies
    left of q; its apex and height stay in registers. The squared distance is an integer below 2^24,
    exact in float32, so one float32 square root rounds it."""
    num, den = u + W, u + 2 * W + 1
    j = 0
    p = e[u]
    gp = g[row + p]
    n_next, d_next = e[num + 1], e[den + 1]
    for q in range(W):
        while j < k and n_next < q * d_next:
            j += 1
            p = e[u + j]
            gp = g[row + p]
            n_next, d_next = e[num + j + 1], e[den + j + 1]
        d = ti.sqrt(ti.cast((q - p) * (q - p) + gp, ti.f32)) * scale
        out[o + q] = ti.min(d, 1.0) if ti.static(clip) else d


def _passes_func(cfg: DistanceConfig, row_out):
    """``passes(free, goals, g, e, out, B, H, W, inv_d, inv_g)`` over flat arrays of B maps of H x W:
    both passes. The column pass runs on chunks of ``LINES`` columns, then the row pass on chunks of
    ``LINES`` rows, each chunk one work unit with its own scratch row; with ``cfg.serial``, whole maps
    in order on the calling thread. ``row_out(free, goals, g, e, out, b, r, H, W, u, k, inv_d, inv_g)``
    writes row r of map b from its envelope (k + 1 apexes in the scratch row at u)."""

    @ti.func
    def passes(
        free: ti.template(),
        goals: ti.template(),
        g: ti.template(),
        e: ti.template(),
        out: ti.template(),
        B,
        H,
        W,
        inv_d,
        inv_g,
    ):
        S = 3 * W + 2  # one scratch row
        if ti.static(cfg.serial):
            ti.loop_config(serialize=True)
            for b in range(B):
                _columns(free, g, b * H * W, H, W, 0, W)
            ti.loop_config(serialize=True)
            for i in range(B * H):
                row_out(free, goals, g, e, out, i // H, i % H, H, W, 0, _envelope(g, e, i * W, W, 0), inv_d, inv_g)
        else:
            per_map = (W + LINES - 1) // LINES
            for t in range(B * per_map * MAP_STRIDE):  # one chunk per CPU work unit (the module docstring)
                if t % MAP_STRIDE == 0:
                    chunk = t // MAP_STRIDE
                    c0 = (chunk % per_map) * LINES
                    _columns(free, g, (chunk // per_map) * H * W, H, W, c0, ti.min(W, c0 + LINES))
            n = B * H
            for t in range(((n + LINES - 1) // LINES) * MAP_STRIDE):
                if t % MAP_STRIDE == 0:
                    u = (t // MAP_STRIDE) * S
                    for i in range((t // MAP_STRIDE) * LINES, ti.min(n, (t // MAP_STRIDE + 1) * LINES)):
                        k = _envelope(g, e, i * W, W, u)
                        row_out(free, goals, g, e, out, i // H, i % H, H, W, u, k, inv_d, inv_g)

    return passes


@ti.func
def _edt_row(
    free: ti.template(),
    goals: ti.template(),
    g: ti.template(),
    e: ti.template(),
    out: ti.template(),
    b,
    r,
    H,
    W,
    u,
    k,
    inv_d,
    inv_g,
):
    """Row r of map b of the EDT's output (B, H, W), flat."""
    row = (b * H + r) * W
    if k < 0:
        for q in range(W):
            out[row + q] = ti.math.inf
    else:
        _row_distances(g, e, row, W, u, k, out, row, 1.0, False)


@ti.func
def _feature_row(
    free: ti.template(),
    goals: ti.template(),
    g: ti.template(),
    e: ti.template(),
    out: ti.template(),
    b,
    r,
    H,
    W,
    u,
    k,
    inv_d,
    inv_g,
):
    """Row r of map b of the three feature channels (B, 3, H, W), flat."""
    row = (b * H + r) * W
    o = ((b * 3) * H + r) * W  # channel 0 of this row; channel c is c * H * W further
    dr = ti.cast(r - goals[b, 0], ti.f32)
    for q in range(W):  # channels 0 and 2: no branches
        dc = ti.cast(q - goals[b, 1], ti.f32)
        out[o + q] = 1.0 - ti.cast(free[row + q], ti.f32)
        out[o + 2 * H * W + q] = ti.sqrt(dr * dr + dc * dc) * inv_g
    if k < 0:  # no obstacle in the map: the clipped value
        for q in range(W):
            out[o + H * W + q] = 1.0
    else:
        _row_distances(g, e, row, W, u, k, out, o + H * W, inv_d, True)


@functools.lru_cache(maxsize=None)
def edt_kernel(cfg: DistanceConfig = DistanceConfig()):
    """edt(free u8 (B,H,W), g i32 (B,H,W), e i32 ``scratch_size``, out f32 (B,H,W)), all flat (1D) and
    C-ordered, and B, H, W: out = the Euclidean distance of every cell from the nearest obstacle (inf on
    a map with none); g = the squared vertical distance to one (``_columns``). Flat arrays index with one
    addition, where an (B, H, W) ndarray reloads its shape at every access."""
    passes = _passes_func(cfg, _edt_row)

    @ti.kernel
    def edt(free: U8_1, g: I32_1, e: I32_1, out: F32_1, B: ti.i32, H: ti.i32, W: ti.i32):
        passes(free, free, g, e, out, B, H, W, 1.0, 1.0)  # no goals: the map stands in for them

    return edt


@functools.lru_cache(maxsize=None)
def features_kernel(cfg: DistanceConfig = DistanceConfig()):
    """features(free u8 (B,H,W) flat, goals i32 (B,2), g, e (flat, as in ``edt_kernel``), out f32
    (B,3,H,W) flat, B, H, W, dist_scale f32, goal_scale f32): the CNN's three feature channels in one
    launch,
      out[:, 0] = 1 on obstacles, 0 on free cells;
      out[:, 1] = min(obstacle distance / dist_scale, 1);
      out[:, 2] = Euclidean distance to the goal / goal_scale.
    """
    passes = _passes_func(cfg, _feature_row)

    @ti.kernel
    def features(
        free: U8_1,
        goals: I32_2,
        g: I32_1,
        e: I32_1,
        out: F32_1,
        B: ti.i32,
        H: ti.i32,
        W: ti.i32,
        dist_scale: ti.f32,
        goal_scale: ti.f32,
    ):
        passes(free, goals, g, e, out, B, H, W, 1.0 / dist_scale, 1.0 / goal_scale)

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
