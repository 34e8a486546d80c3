"""Focal search (A*_eps of Pearl & Kim), compiled: a bounded-suboptimal search led by a heuristic map.

OPEN is ordered by f = g + octile (admissible and consistent on the grid under both edge rules).
FOCAL holds the open vertices with f <= w * f_min and is ordered by the heuristic map ``h`` (the
learned cost-to-go; ties pop the earliest push). Each step expands FOCAL's best, except that a
vertex re-opened after its closing (its g improved) never enters FOCAL: it waits on OPEN and is
expanded when it holds f_min, in A*'s order. Re-opening keeps a vertex of every optimal path on
OPEN with its optimal g, so f_min <= C*; every expanded vertex has f <= w * f_min, so the goal costs
g <= w * C*. Deferring re-opened vertices to f_min keeps that bound and stops the cascades of
re-expansions that FOCAL's order would cause in the basins of a learned heuristic (measured in
docs/planning.md).

f_min never decreases (octile is consistent), so a vertex that enters FOCAL stays eligible. Three
lazy-deletion heaps (``kernels.heap``) share the work arrays:

- OPEN_F (offset N): every push, by f, for f_min;
- PEND (offset N + cap): pushes not yet eligible for FOCAL, by f;
- FOCAL (offset N + 2 cap): eligible pushes, by h.

An entry (push order, vertex) is live iff the vertex is open (``closed`` 0, or 2 for re-opened
after closing) and its latest push has that order (``cur``). Arguments, besides the scalar ``w``:

- ``io`` int64 (IO_SIZE,): the layout of ``kernels.search`` (``IO_MODE`` unused);
- ``wf`` float64 (N + 3 cap,): g per cell, then the three heaps' scores;
- ``wp`` int64 (N + 3 cap,): the three heaps' packed entries (the first N unused, so that a heap's
  scores and entries share offsets);
- ``wi`` int32 (3 N,): parent per cell, then the path as (row, col) pairs from the goal back;
- ``cur`` int64 (N,): the push order of each cell's latest push;
- ``closed`` uint8 (N,): 0 open or unseen, 1 closed, 2 re-opened; ``trace`` int32 (T,) as in ``kernels.search``.
"""

import functools

import taichi as ti

from kernels.common import BIG, COSTS, F64_1, F64_2, I32_1, I64_1, OFFSETS, U8_1, U8_2, GridConfig
from kernels.heap import VERTEX_MASK, heap_pop, heap_push
from kernels.search_io import IO_CAP, IO_GC, IO_GR, IO_MAX_EXP, IO_REOPEN, IO_SC, IO_SR
from kernels.searchparts import close, edge_valid_func, octile, write_outputs, write_path

MODE_FOCAL = 3  # beside kernels.search's MODE_* constants


def focal_work_sizes(n_cells: int, cap: int):
    """(len(wf), len(wp), len(wi), len(cur)) for a map of ``n_cells`` cells and heaps of ``cap`` entries."""
    return n_cells + 3 * cap, n_cells + 3 * cap, 3 * n_cells, n_cells


@functools.lru_cache(maxsize=None)
def focal_kernel(cfg: GridConfig):
    """Return ``focal(free u8 (H,W), h f64 (H,W), w f64, io i64, wf f64, wp i64, wi i32, cur i64, closed u8,
    trace i32)``.

    ``h`` = inf marks a dead cell, never pushed. ``io[IO_MAX_EXP] <= 0`` means no cap.
    """
    edge_valid = edge_valid_func(cfg.corner_cutting)

    @ti.kernel
    def focal(
        free: U8_2,
        h: F64_2,
        w: ti.f64,
        io: I64_1,
        wf: F64_1,
        wp: I64_1,
        wi: I32_1,
        cur: I64_1,
        closed: U8_1,
        trace: I32_1,
    ):
        H, W = free.shape[0], free.shape[1]
        N = H * W
        ti.loop_config(serialize=True)
        for i in range(N):
            wf[i] = BIG
            wi[i] = -1
            cur[i] = -1
            closed[i] = ti.u8(0)
        cap = io[IO_CAP]
        BO = ti.i64(N)  # heap offsets, the same in wf and wp
        BP = BO + cap
        BF = BP + cap
        reopen, max_exp = io[IO_REOPEN], io[IO_MAX_EXP]
        sr, sc = ti.cast(io[IO_SR], ti.i32), ti.cast(io[IO_SC], ti.i32)
        gr, gc = ti.cast(io[IO_GR], ti.i32), ti.cast(io[IO_GC], ti.i32)
        start = sr * W + sc
        goal = gr * W + gc
        expanded = ti.i64(0)
        found = 0
        overflow = 0
        capped = 0
        wf[start] = 0.0
        cur[start] = 0
        n_open = heap_push(wf, wp, BO, 0, octile(sr, sc, gr, gc), ti.i64(start))
        n_pend = ti.i64(0)
        n_focal = heap_push(wf, wp, BF, 0, h[sr, sc], ti.i64(start))
        pushes = ti.i64(1)
        while True:
            # ---- f_min: drop dead entries from OPEN_F's top
            while n_open > 0:
                pk = wp[BO]
                x = ti.cast(pk & ti.i64(VERTEX_MASK), ti.i32)
                if closed[x] != 1 and cur[x] == (pk >> 32):
                    break
                n_open = heap_pop(wf, wp, BO, n_open)
            if n_open == 0:
                break
            bound = w * wf[BO]
            v = -1
            top = ti.cast(wp[BO] & ti.i64(VERTEX_MASK), ti.i32)
            if closed[top] == 2:  # a re-opened vertex holds f_min: expand it
                v = top
                n_open = heap_pop(wf, wp, BO, n_open)
            # ---- move the pushes that became eligible from PEND to FOCAL
            while v < 0 and n_pend > 0:
                if wf[BP] > bound:
                    break
                pk = wp[BP]
                n_pend = heap_pop(wf, wp, BP, n_pend)
                x = ti.cast(pk & ti.i64(VERTEX_MASK), ti.i32)
                if closed[x] == 0 and cur[x] == (pk >> 32):
                    xr = x // W
                    n_focal = heap_push(wf, wp, BF, n_focal, h[xr, x - xr * W], pk)
            # ---- pop FOCAL's best live entry (OPEN_F's live top is in FOCAL, so there is one)
            while v < 0 and n_focal > 0:
                pk = wp[BF]
                n_focal = heap_pop(wf, wp, BF, n_focal)
                x = ti.cast(pk & ti.i64(VERTEX_MASK), ti.i32)
                if closed[x] == 0 and cur[x] == (pk >> 32):
                    v = x
                    break
            if v < 0:
                break
            expanded = close(closed, trace, v, expanded)
            if v == goal:
                found = 1
                break
            if max_exp > 0 and expanded >= max_exp:
                capped = 1
                break
            r = v // W
            c = v - r * W
            gv = wf[v]
            for n in ti.static(range(8)):
                dr, dc = ti.static(OFFSETS[n][0], OFFSETS[n][1])
                if edge_valid(free, r, c, dr, dc) == 1:
                    nr, nc = r + dr, c + dc
                    u = nr * W + nc
                    ng = gv + ti.f64(ti.static(COSTS[n]))
                    if ng < wf[u] and (reopen != 0 or closed[u] != 1) and overflow == 0:
                        hu = h[nr, nc]
                        if hu < BIG:  # inf marks a dead cell: never pushed
                            if n_open >= cap or n_pend >= cap or n_focal >= cap:
                                overflow = 1
                            else:
                                wf[u] = ng
                                wi[u] = v
                                cur[u] = pushes
                                packed = (pushes << 32) | ti.cast(u, ti.i64)
                                fu = ng + octile(nr, nc, gr, gc)
                                n_open = heap_push(wf, wp, BO, n_open, fu, packed)
                                if closed[u] != 0:  # re-opened after closing: OPEN only
                                    closed[u] = ti.u8(2)
                                elif fu <= bound:
                                    n_focal = heap_push(wf, wp, BF, n_focal, hu, packed)
                                else:
                                    n_pend = heap_push(wf, wp, BP, n_pend, fu, packed)
                                pushes += 1
            if overflow != 0:
                break
        n_path = 0
        if found == 1:
            n_path = write_path(wi, goal, W, N)
        write_outputs(io, found, expanded, pushes, n_path, overflow, capped)

    return focal
