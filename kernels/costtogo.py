"""Backward cost-to-go fields and TD sweeps on the 8-connected grid.

An edge (u, v) is valid iff both ends are free; with ``corner_cutting=False`` a diagonal edge also
needs both cardinal cells beside it free. Edge cost is 1 (cardinal) or sqrt(2) (diagonal).

``sweep_kernel``: Bellman-Ford relaxation ordered as alternating row sweeps (Gauss-Seidel). A
downward sweep relaxes row r from row r-1 and then along row r in both directions, so one sweep
settles every shortest path that is monotone in the row; up and down sweeps alternate until a full
round changes nothing, which is the Bellman-Ford fixed point, i.e. the exact shortest distances.
Parallel over the maps of a batch; each map is swept by one thread, in cache order.

``td_step_kernel``: one Jacobi Bellman step, parallel over every cell of every map:
h'(v) = min over valid successors v' of (cost(v, v') + h(v')), h'(goal) = 0, inf at blocked cells.
It is the TD update of the paper (eq. 5), and iterated to its fixed point it is also a fully parallel
backward cost-to-go for devices with many threads.
"""

import functools

import taichi as ti

from kernels.common import (
    BIG,
    F32_1,
    F64_1,
    I32_1,
    I32_2,
    MAP_STRIDE,
    OFFSETS,
    SQRT2,
    U8_1,
    GridConfig,
    edge_valid_func,
)


def _bellman_func(corner_cutting: bool):
    """``bellman(free, h, H, W, x, r, c) -> f32``: eq. 5's update at free cell x = (r, c), the min over
    valid successors v' of cost(v, v') + h(v') (inf with none); the TD step and the in-place sweeps."""
    edge_valid = edge_valid_func(corner_cutting)

    @ti.func
    def bellman(free: ti.template(), h: ti.template(), H: ti.i32, W: ti.i32, x: ti.i32, r: ti.i32, c: ti.i32) -> ti.f32:
        out = ti.math.inf
        for i in ti.static(range(8)):
            dr, dc = ti.static(OFFSETS[i][0], OFFSETS[i][1])
            if edge_valid(free, H, W, x, r, c, dr, dc):
                out = ti.min(out, h[x + dr * W + dc] + ti.static(1.0 if (dr == 0 or dc == 0) else SQRT2))
        return out

    return bellman


@functools.lru_cache(maxsize=None)
def sweep_kernel(cfg: GridConfig):
    """cost_to_go(free u8 (B,H,W), goals i32 (B,2), dist f64 (B,H,W), out f32 (B,H,W), rounds i32 (B,),
    B, H, W), the maps and fields flat (row-major; see ``kernels.distance``).

    Relaxes in ``dist`` (float64 scratch, so sums of sqrt(2) do not drift), then writes the exact
    backward cost-to-go of each map to ``out`` (inf where unreachable) and the number of up+down
    rounds it took to ``rounds``.
    """
    edge_valid = edge_valid_func(cfg.corner_cutting)

    @ti.func
    def relax_row(free: ti.template(), dist: ti.template(), H, W, m, r, drow: ti.template()) -> ti.i32:
        """Row r of the map at flat index m, from row r + drow and then along itself both ways: 1 if
        anything changed."""
        changed = 0
        row = m + r * W
        if 0 <= r + drow < H:
            for c in range(W):
                x = row + c
                if free[x] != 0:
                    best = dist[x]
                    for dc in ti.static(range(-1, 2)):
                        if edge_valid(free, H, W, x, r, c, drow, dc):
                            cand = dist[x + drow * W + dc] + ti.f64(ti.static(1.0 if dc == 0 else SQRT2))
                            if cand < best:
                                best = cand
                    if best < dist[x]:
                        dist[x] = best
                        changed = 1
        for c in range(1, W):
            x = row + c
            if free[x] != 0 and free[x - 1] != 0:
                cand = dist[x - 1] + ti.f64(1.0)
                if cand < dist[x]:
                    dist[x] = cand
                    changed = 1
        for j in range(1, W):
            x = row + W - 1 - j
            if free[x] != 0 and free[x + 1] != 0:
                cand = dist[x + 1] + ti.f64(1.0)
                if cand < dist[x]:
                    dist[x] = cand
                    changed = 1
        return changed

    @ti.kernel
    def cost_to_go(free: U8_1, goals: I32_2, dist: F64_1, out: F32_1, rounds: I32_1, B: ti.i32, H: ti.i32, W: ti.i32):
        for t in range(B * MAP_STRIDE):  # one map per CPU chunk (see kernels.common.MAP_STRIDE)
            if t % MAP_STRIDE == 0:
                b = t // MAP_STRIDE
                m = b * H * W
                for i in range(H * W):
                    dist[m + i] = BIG
                goal = m + goals[b, 0] * W + goals[b, 1]
                n_rounds = 0
                if free[goal] != 0:
                    dist[goal] = 0.0
                    changed = 1
                    while changed:
                        changed = 0
                        n_rounds += 1
                        for k in range(H):  # down: row r from row r - 1
                            changed |= relax_row(free, dist, H, W, m, k, -1)
                        for k in range(H):  # up: row r from row r + 1
                            changed |= relax_row(free, dist, H, W, m, H - 1 - k, 1)
                rounds[b] = n_rounds
                for i in range(H * W):
                    d = dist[m + i]
                    out[m + i] = ti.cast(d, ti.f32) if d < BIG / 2 else ti.math.inf

    return cost_to_go


@functools.lru_cache(maxsize=None)
def td_step_kernel(cfg: GridConfig):
    """td_step(free u8 (B,H,W), goals i32 (B,2), src f32 (B,H,W), dst f32 (B,H,W), B, H, W), flat.

    One Bellman step: dst(v) = min over valid successors (cost + src(v')); dst(goal) = 0; inf at
    blocked cells and at free cells with no valid successor.
    """
    bellman = _bellman_func(cfg.corner_cutting)

    @ti.kernel
    def td_step(free: U8_1, goals: I32_2, src: F32_1, dst: F32_1, B: ti.i32, H: ti.i32, W: ti.i32):
        for x in range(B * H * W):
            b, rc = x // (H * W), x % (H * W)
            r, c = rc // W, rc % W
            out = ti.math.inf
            if free[x] != 0:
                if r == goals[b, 0] and c == goals[b, 1]:
                    out = 0.0
                else:
                    out = bellman(free, src, H, W, x, r, c)
            dst[x] = out

    return td_step


@functools.lru_cache(maxsize=None)
def td_gauss_seidel_kernel(cfg: GridConfig):
    """td_gs(free u8 (B,H,W), goals i32 (B,2), h f32 (B,H,W), passes i32, B, H, W), flat: TD sweeps in place.

    The update of ``td_step_kernel`` applied cell by cell in raster order, each cell reading its
    neighbours' newest values (Gauss-Seidel), so one pass carries a change across the whole map in its
    direction. Pass p uses ordering p % 4: rows down and columns right, rows down and columns left,
    rows up and columns right, rows up and columns left (the fast sweeping method's four orders).
    ``h`` must already hold 0 at the goal and inf at blocked cells. One thread per map.
    """
    bellman = _bellman_func(cfg.corner_cutting)

    @ti.kernel
    def td_gs(free: U8_1, goals: I32_2, h: F32_1, passes: ti.i32, B: ti.i32, H: ti.i32, W: ti.i32):
        for t in range(B * MAP_STRIDE):  # one map per CPU chunk (see kernels.common.MAP_STRIDE)
            if t % MAP_STRIDE == 0:
                b = t // MAP_STRIDE
                m = b * H * W
                gr, gc = goals[b, 0], goals[b, 1]
                for p in range(passes):
                    down = (p % 4) < 2
                    right = (p % 2) == 0
                    for k in range(H):
                        r = k if down else H - 1 - k
                        for j in range(W):
                            c = j if right else W - 1 - j
                            x = m + r * W + c
                            if free[x] != 0 and not (r == gr and c == gc):
                                h[x] = bellman(free, h, H, W, x, r, c)

    return td_gs
