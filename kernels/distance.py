"""Distance features: exact Euclidean distance from obstacles, and distance from the goal.

The obstacle distance is the exact Euclidean distance transform of Felzenszwalb & Huttenlocher
(2012): a 1D pass down every column, then the lower envelope of parabolas along every row. It
equals ``scipy.ndimage.distance_transform_edt(free)`` on maps with at least one obstacle; a map
without obstacles gets inf everywhere.

Parallelism. Both passes work on whole lines, and a single 224 x 224 map has only 224 of them:
Taichi's CPU backend would hand all of them to one thread (see ``kernels.common.MAP_STRIDE``).
So the work is cut into chunks of ``LINES`` lines (columns or rows) and the kernels loop over
``chunks * MAP_STRIDE`` iterations, one chunk per CPU work unit. The column pass walks its chunk
of columns row by row, so every access is contiguous.

``features_kernels`` fuses the CNN's three input channels into the row pass: one launch writes the
obstacle map, the scaled and clipped obstacle distance and the scaled goal distance
(``tkheur.learning.features`` documents the channels).
"""

import functools

import taichi as ti

from kernels.common import BIG, F32_3, F64_3, I32_2, I32_3, MAP_STRIDE, U8_3

LINES = 32  # lines (columns or rows) per parallel work unit
F32_4 = ti.types.ndarray(dtype=ti.f32, ndim=4)


@ti.func
def _column_chunk(free: ti.template(), g: ti.template(), chunk: ti.i32):
    """g = squared vertical distance to the nearest obstacle (BIG where a column has none), for
    the chunk of ``LINES`` columns numbered ``chunk`` (chunks run over every map's columns)."""
    H, W = free.shape[1], free.shape[2]
    per_map = (W + LINES - 1) // LINES
    b = chunk // per_map
    c0 = (chunk % per_map) * LINES
    c1 = ti.min(W, c0 + LINES)
    for c in range(c0, c1):
        g[b, 0, c] = 0.0 if free[b, 0, c] == 0 else BIG
    for r in range(1, H):  # downward: distance to the nearest obstacle above
        for c in range(c0, c1):
            d = ti.min(g[b, r - 1, c] + 1.0, BIG)
            g[b, r, c] = 0.0 if free[b, r, c] == 0 else d
    for k in range(1, H):  # upward: the nearest obstacle below; row r + 1 is final, square it
        r = H - 1 - k
        for c in range(c0, c1):
            below = g[b, r + 1, c]
            g[b, r, c] = ti.min(g[b, r, c], below + 1.0)
            g[b, r + 1, c] = below * below if below < BIG else BIG
    for c in range(c0, c1):
        top = g[b, 0, c]
        g[b, 0, c] = top * top if top < BIG else BIG


@ti.func
def _envelope(g: ti.template(), v: ti.template(), z: ti.template(), b: ti.i32, r: ti.i32) -> ti.i32:
    """Build the lower envelope of the parabolas y = (x - q)^2 + g[q] over the finite g[q] of row r
    of map b: their apexes in v[b, r, :k+1], the boundaries in z[b, r, :k+2]. Returns k (-1: none).
    The top of the stack (apex p, its height, its left boundary) is kept in registers."""
    W = g.shape[2]
    k = -1
    p = 0
    fp = ti.cast(0.0, ti.f64)
    zp = ti.cast(-BIG, ti.f64)
    for q in range(W):
        fq = ti.cast(g[b, r, q], ti.f64)
        if fq < BIG:
            while True:
                if k < 0:
                    k, p, fp, zp = 0, q, fq, -BIG
                    v[b, r, 0] = q
                    z[b, r, 0] = -BIG
                    z[b, r, 1] = BIG
                    break
                s = ((fq + q * q) - (fp + p * p)) / (2.0 * (q - p))
                if s <= zp:  # the top parabola is hidden: pop it
                    k -= 1
                    if k >= 0:
                        p = v[b, r, k]
                        fp = ti.cast(g[b, r, p], ti.f64)
                        zp = z[b, r, k]
                else:
                    k += 1
                    v[b, r, k] = q
                    z[b, r, k] = s
                    z[b, r, k + 1] = BIG
                    p, fp, zp = q, fq, s
                    break
    return k


@ti.func
def _chunk_rows(t: ti.i32, n: ti.i32):
    """The rows [lo, hi) of the ``n`` rows of all maps that loop iteration ``t`` of the row passes
    works on: chunk ``t // MAP_STRIDE`` when ``t`` is a multiple of ``MAP_STRIDE``, none otherwise."""
    lo, hi = 0, 0
    if t % MAP_STRIDE == 0:
        lo = (t // MAP_STRIDE) * LINES
        hi = ti.min(n, lo + LINES)
    return lo, hi


@ti.func
def _row_envelope(g: ti.template(), v: ti.template(), z: ti.template(), i: ti.i32):
    """(b, r, k): row ``i`` of all maps as (map, row), and its envelope (``_envelope``)."""
    H = g.shape[1]
    b, r = i // H, i % H
    return b, r, _envelope(g, v, z, b, r)


@ti.func
def _segment(z: ti.template(), b: ti.i32, r: ti.i32, j: ti.i32, q: ti.i32) -> ti.i32:
    """The envelope segment that holds column q, searching on from segment j (q ascends)."""
    while z[b, r, j + 1] < q:
        j += 1
    return j


@ti.func
def _distance(g: ti.template(), v: ti.template(), b: ti.i32, r: ti.i32, j: ti.i32, q: ti.i32) -> ti.f32:
    """Distance at (r, q) from the apex of segment j. The squared distance is an integer, exact in
    float32 below 2^24 (maps up to 2896 cells a side), so one float32 square root rounds it."""
    p = v[b, r, j]
    return ti.sqrt(ti.cast((q - p) * (q - p), ti.f32) + g[b, r, p])


@functools.lru_cache(maxsize=None)
def column_pass_kernel():
    """column_pass(free u8 (B,H,W), g f32 (B,H,W)): g = squared vertical distance to an obstacle."""

    @ti.kernel
    def column_pass(free: U8_3, g: F32_3):
        B, W = free.shape[0], free.shape[2]
        chunks = B * ((W + LINES - 1) // LINES)
        for t in range(chunks * MAP_STRIDE):  # one chunk per CPU work unit (see the module docstring)
            if t % MAP_STRIDE == 0:
                _column_chunk(free, g, t // MAP_STRIDE)

    return column_pass


@functools.lru_cache(maxsize=None)
def edt_kernels():
    """Return (column_pass, row_pass) kernels of the exact EDT.

    column_pass(free u8 (B,H,W), g f32 (B,H,W)): g = squared vertical distance to an obstacle.
    row_pass(g, v i32 (B,H,W), z f64 (B,H,W+1), out f32 (B,H,W)): out = Euclidean distance.
    """

    @ti.kernel
    def row_pass(g: F32_3, v: I32_3, z: F64_3, out: F32_3):
        n, W = g.shape[0] * g.shape[1], g.shape[2]
        for t in range(((n + LINES - 1) // LINES) * MAP_STRIDE):  # one chunk of rows per work unit
            lo, hi = _chunk_rows(t, n)
            for i in range(lo, hi):
                b, r, k = _row_envelope(g, v, z, i)
                j = 0
                for q in range(W):
                    if k < 0:
                        out[b, r, q] = ti.math.inf
                    else:
                        j = _segment(z, b, r, j, q)
                        out[b, r, q] = _distance(g, v, b, r, j, q)

    return column_pass_kernel(), row_pass


@functools.lru_cache(maxsize=None)
def features_kernels():
    """Return (column_pass, feature_rows): the EDT's column pass, and a row pass that writes the
    CNN's three feature channels at once.

    feature_rows(free u8 (B,H,W), goals i32 (B,2), g, v, z (as in ``edt_kernels``),
    dist_scale f32, goal_scale f32, out f32 (B,3,H,W)):
      out[:, 0] = 1 on obstacles, 0 on free cells;
      out[:, 1] = min(obstacle distance / dist_scale, 1);
      out[:, 2] = Euclidean distance to the goal / goal_scale.
    """

    @ti.kernel
    def feature_rows(
        free: U8_3, goals: I32_2, g: F32_3, v: I32_3, z: F64_3, dist_scale: ti.f32, goal_scale: ti.f32, out: F32_4
    ):
        n, W = g.shape[0] * g.shape[1], g.shape[2]
        inv_d, inv_g = 1.0 / dist_scale, 1.0 / goal_scale
        for t in range(((n + LINES - 1) // LINES) * MAP_STRIDE):
            lo, hi = _chunk_rows(t, n)
            for i in range(lo, hi):
                b, r, k = _row_envelope(g, v, z, i)
                dr = ti.cast(r - goals[b, 0], ti.f32)
                for q in range(W):  # channels 0 and 2: no branches, so the loop vectorizes
                    dc = ti.cast(q - goals[b, 1], ti.f32)
                    out[b, 0, r, q] = 1.0 - ti.cast(free[b, r, q], ti.f32)
                    out[b, 2, r, q] = ti.sqrt(dr * dr + dc * dc) * inv_g
                if k < 0:  # no obstacle in the map: the clipped value
                    for q in range(W):
                        out[b, 1, r, q] = 1.0
                else:
                    j = 0
                    for q in range(W):
                        j = _segment(z, b, r, j, q)
                        out[b, 1, r, q] = ti.min(_distance(g, v, b, r, j, q) * inv_d, 1.0)

    return column_pass_kernel(), feature_rows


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
