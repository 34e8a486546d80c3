"""Distance features: exact Euclidean distance from obstacles, and distance from the goal.

The obstacle distance is the exact Euclidean distance transform of Felzenszwalb & Huttenlocher
(2012): a 1D pass down every column (parallel over columns), then the lower envelope of parabolas
along every row (parallel over rows). It equals ``scipy.ndimage.distance_transform_edt(free)``
on maps with at least one obstacle; a map without obstacles gets inf everywhere.
"""
import functools

import taichi as ti

from kernels.common import BIG, F32_3, F64_3, I32_2, I32_3, U8_3


@functools.lru_cache(maxsize=None)
def edt_kernels():
    """Return (column_pass, row_pass) kernels of the exact EDT.

    column_pass(free u8 (B,H,W), g f32 (B,H,W)): g = squared vertical distance to an obstacle.
    row_pass(g, v i32 (B,H,W), z f64 (B,H,W+1), out f32 (B,H,W)): out = Euclidean distance.
    """

    @ti.kernel
    def column_pass(free: U8_3, g: F32_3):
        B, H, W = free.shape[0], free.shape[1], free.shape[2]
        for b, c in ti.ndrange(B, W):
            d = ti.cast(BIG, ti.f32)
            for r in range(H):
                if free[b, r, c] == 0:
                    d = 0.0
                elif d < BIG:
                    d += 1.0
                g[b, r, c] = d
            d = ti.cast(BIG, ti.f32)
            for k in range(H):
                r = H - 1 - k
                if free[b, r, c] == 0:
                    d = 0.0
                elif d < BIG:
                    d += 1.0
                if d < g[b, r, c]:
                    g[b, r, c] = d
            for r in range(H):
                if g[b, r, c] < BIG:
                    g[b, r, c] = g[b, r, c] * g[b, r, c]

    @ti.kernel
    def row_pass(g: F32_3, v: I32_3, z: F64_3, out: F32_3):
        B, H, W = g.shape[0], g.shape[1], g.shape[2]
        for b, r in ti.ndrange(B, H):
            # lower envelope of the parabolas y = (x - q)^2 + g[q] over the finite g[q]
            k = -1
            for q in range(W):
                fq = ti.cast(g[b, r, q], ti.f64)
                if fq < BIG:
                    placed = False
                    while not placed:
                        if k < 0:
                            k = 0
                            v[b, r, 0] = q
                            z[b, r, 0] = -BIG
                            z[b, r, 1] = BIG
                            placed = True
                        else:
                            p = v[b, r, k]
                            fp = ti.cast(g[b, r, p], ti.f64)
                            s = ((fq + q * q) - (fp + p * p)) / (2.0 * (q - p))
                            if s <= z[b, r, k]:
                                k -= 1
                            else:
                                k += 1
                                v[b, r, k] = q
                                z[b, r, k] = s
                                z[b, r, k + 1] = BIG
                                placed = True
            if k < 0:
                for q in range(W):
                    out[b, r, q] = ti.math.inf
            else:
                j = 0
                for q in range(W):
                    while z[b, r, j + 1] < q:
                        j += 1
                    p = v[b, r, j]
                    d2 = ti.cast((q - p) * (q - p), ti.f64) + ti.cast(g[b, r, p], ti.f64)
                    out[b, r, q] = ti.cast(ti.sqrt(d2), ti.f32)

    return column_pass, row_pass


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
