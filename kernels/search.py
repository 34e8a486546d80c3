"""The search of Algorithm 1 of the paper, compiled: a heap-based best-first search on the grid.

One kernel serves dijkstra (score g), astar (g + h) and greedy (h). The priority queue is the
implicit 4-ary heap of ``kernels.heap`` over (score, push order, vertex); ties in score pop the
earliest push. Since (score, push order) is a strict total order, the pop sequence does not depend
on the heap's arity.
Stale entries stay in the heap and are skipped when popped closed (lazy deletion), exactly as
Algorithm 1 reads.

Arguments are packed into few arrays (each array argument costs launch overhead), and the kernel
body is serial top-level code (a parallel loop would cost a thread-pool dispatch per launch):

- ``io`` int64 (16,): inputs ``IO_*`` below; outputs written by the kernel after the search;
- ``wf`` float64 (N + cap,): g per cell, then the heap's scores;
- ``wp`` int64 (N + cap,): the heap's (push order << 32 | vertex) from offset N, beside its scores
  (the first N unused), as ``kernels.heap`` reads a heap;
- ``wi`` int32 (3 N,): parent per cell, then the path as (row, col) pairs from the goal back;
- ``closed`` uint8 (N,);
- ``trace`` int32 (T,): the first T expanded vertices in order, for recordings (T = 1 when unused).
"""

import functools

import taichi as ti

from kernels.common import BIG, COSTS, F64_1, F64_2, I32_1, I64_1, OFFSETS, U8_1, U8_2, GridConfig
from kernels.heap import VERTEX_MASK, heap_pop, heap_push
from kernels.search_io import (  # noqa: F401
    H_ARRAY,
    H_EUCLID,
    H_OCTILE,
    H_ZERO,
    IO_CAP,
    IO_CAPPED,
    IO_EVALUATED,
    IO_EXPANDED,
    IO_FOUND,
    IO_GC,
    IO_GR,
    IO_HKIND,  # noqa: F401 (re-exported)
    IO_MAX_EXP,
    IO_MODE,
    IO_OVERFLOW,
    IO_PATH_LEN,
    IO_REOPEN,
    IO_SC,
    IO_SIZE,
    IO_SR,
    MODE_ASTAR,
    MODE_DIJKSTRA,
    MODE_GREEDY,
    SearchIO,
    SearchOutput,
    work_sizes,
)
from kernels.searchparts import close, edge_valid_func, octile, write_outputs, write_path


@functools.lru_cache(maxsize=None)
def search_kernel(cfg: GridConfig):
    """Return ``search(free u8 (H,W), h f64 (H,W) or (1,1), io i64, wf f64, wp i64, wi i32, closed u8, trace i32)``.

    ``trace`` receives the first ``len(trace)`` expanded vertices (flat indices) in expansion order.

    With ``io[IO_HKIND] == H_ARRAY`` the heuristic is read from ``h`` (inf = dead cell, never
    pushed); otherwise euclid, octile or zero is computed on the fly and ``h`` is not read.
    ``io[IO_MAX_EXP] <= 0`` means no cap.
    """
    edge_valid = edge_valid_func(cfg.corner_cutting)

    @ti.func
    def heuristic(h: ti.template(), hkind: ti.i64, r: ti.i32, c: ti.i32, gr: ti.i32, gc: ti.i32) -> ti.f64:
        out = ti.f64(0.0)
        if hkind == H_ARRAY:
            out = h[r, c]
        elif hkind != H_ZERO:
            dr = ti.abs(ti.cast(r - gr, ti.f64))
            dc = ti.abs(ti.cast(c - gc, ti.f64))
            if hkind == H_EUCLID:
                out = ti.sqrt(dr * dr + dc * dc)
            else:
                out = octile(r, c, gr, gc)
        return out

    @ti.kernel
    def search(free: U8_2, h: F64_2, io: I64_1, wf: F64_1, wp: I64_1, wi: I32_1, closed: U8_1, trace: I32_1):
        H, W = free.shape[0], free.shape[1]
        N = H * W
        ti.loop_config(serialize=True)
        for i in range(N):
            wf[i] = BIG
            wi[i] = -1
            closed[i] = ti.u8(0)
        cap = io[IO_CAP]
        K = ti.i64(N)  # the heap starts here in wf and wp
        P = N  # path starts here in wi
        mode, reopen, max_exp, hkind = io[IO_MODE], io[IO_REOPEN], io[IO_MAX_EXP], io[IO_HKIND]
        sr, sc = ti.cast(io[IO_SR], ti.i32), ti.cast(io[IO_SC], ti.i32)
        gr, gc = ti.cast(io[IO_GR], ti.i32), ti.cast(io[IO_GC], ti.i32)
        start = sr * W + sc
        goal = gr * W + gc
        expanded = ti.i64(0)
        found = 0
        overflow = 0
        capped = 0
        wf[start] = 0.0
        key0 = heuristic(h, hkind, sr, sc, gr, gc)
        if mode == MODE_DIJKSTRA:
            key0 = 0.0
        size = heap_push(wf, wp, K, 0, key0, ti.i64(start))  # push order 0
        pushes = ti.i64(1)
        while size > 0:
            v = ti.cast(wp[K] & ti.i64(VERTEX_MASK), ti.i32)  # pop the root
            size = heap_pop(wf, wp, K, size)
            if closed[v] != 0:
                continue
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
                    if ng < wf[u] and (reopen != 0 or closed[u] == 0) and overflow == 0:
                        hu = heuristic(h, hkind, nr, nc, gr, gc)
                        if hu < BIG:  # inf marks a dead cell: never pushed
                            wf[u] = ng
                            wi[u] = v
                            key = hu
                            if mode == MODE_DIJKSTRA:
                                key = ng
                            elif mode == MODE_ASTAR:
                                key = ng + hu
                            if size >= cap:
                                overflow = 1
                            else:
                                size = heap_push(wf, wp, K, size, key, (pushes << 32) | ti.cast(u, ti.i64))
                                pushes += 1
                                closed[u] = ti.u8(0)
            if overflow != 0:
                break
        n_path = 0
        if found == 1:
            n_path = write_path(wi, goal, W, P)
        write_outputs(io, found, expanded, pushes, n_path, overflow, capped)

    return search
