"""The search of Algorithm 1 of the paper, compiled: a heap-based best-first search on the grid.

One kernel serves dijkstra (score g), astar (g + h) and greedy (h). The priority queue is the
implicit binary heap of ``kernels.heap`` over (score, push order, vertex); ties in score pop the
earliest push. Since (score, push order) is a strict total order, the pop sequence does not depend
on the heap's arity.
Stale entries stay in the heap and are skipped when popped closed (lazy deletion), exactly as
Algorithm 1 reads.

The kernel takes three arrays (each array argument costs launch overhead): the map, the heuristic
map and ``work``, which holds the inputs, the outputs and every per-cell array (layout in
``kernels.search_io``). The body is serial top-level code (a parallel loop would cost a thread-pool
dispatch per launch), and no per-cell array is cleared: a cell carries the stamp of the query that
last pushed it, and reads as unreached in any other (``kernels.search_io``).
"""

import functools

import taichi as ti

from kernels import search_io as sio
from kernels import searchparts as sp
from kernels.common import BIG, F64_1, I64_1, U8_1, GridConfig
from kernels.heap import heap_pop, heap_push, heap_top


@functools.lru_cache(maxsize=None)
def search_kernel(cfg: GridConfig):
    """Return ``search(free u8 (H*W), h f64 (H*W) or (1,), work i64)``, the map and the heuristic flat
    (row-major), ``work`` as ``kernels.search_io`` lays it out, with one heap and the map's shape.

    With ``IO_HKIND == H_ARRAY`` the heuristic is read from ``h`` (inf = dead cell, never pushed);
    otherwise euclid, octile or zero is computed on the fly and ``h`` is not read. ``IO_MAX_EXP <= 0``
    means no cap.
    """
    neighbour = sp.neighbour_func(cfg.corner_cutting)

    @ti.func
    def heuristic(h: ti.template(), hkind: ti.i64, x: ti.i32, r: ti.i32, c: ti.i32, gr: ti.i32, gc: ti.i32) -> ti.f64:
        out = ti.f64(0.0)
        if hkind == sio.H_ARRAY:
            out = h[x]
        elif hkind == sio.H_EUCLID:
            dr = ti.cast(r - gr, ti.f64)
            dc = ti.cast(c - gc, ti.f64)
            out = ti.sqrt(dr * dr + dc * dc)
        elif hkind != sio.H_ZERO:
            out = sp.octile(r, c, gr, gc)
        return out

    @ti.kernel
    def search(free: U8_1, h: F64_1, work: I64_1):
        H, W = sp.map_shape(work)
        cap, mode, reopen = work[sio.IO_CAP], work[sio.IO_MODE], work[sio.IO_REOPEN]
        max_exp, hkind = work[sio.IO_MAX_EXP], work[sio.IO_HKIND]
        cells, stamp, B = work[sio.IO_AT_CELLS], work[sio.IO_STAMP], sp.heap_base(work, 0)
        start, goal, sr, sc, gr, gc = sp.start_search(work, W)
        expanded = ti.i64(0)
        found, overflow, capped = 0, 0, 0
        key0 = heuristic(h, hkind, start, sr, sc, gr, gc)
        if mode == sio.MODE_DIJKSTRA:
            key0 = 0.0
        size = heap_push(work, B, 0, key0, ti.i64(start))  # push order 0
        pushes = ti.i64(1)
        while size > 0 and found + capped + overflow == 0:
            v = heap_top(work, B)
            size = heap_pop(work, B, size)
            if sp.closed_of(work, cells, v) != 0:
                continue
            expanded, found, capped, gv = sp.settle(work, cells, stamp, v, goal, expanded, max_exp)
            vr = v // W  # once per expansion
            vc = v - vr * W
            for n in ti.static(range(8)):  # none once the search stops (found or capped)
                stop = found + capped + overflow
                u, ur, uc, ng, _ = neighbour(free, work, cells, stamp, H, W, v, vr, vc, gv, n, reopen, stop)
                if u >= 0:
                    hu = heuristic(h, hkind, u, ur, uc, gr, gc)
                    if hu < BIG:  # inf marks a dead cell: never pushed
                        sp.put_f(work, sp.cell(cells, u, sio.CELL_G), ng)
                        sp.set_state(work, cells, stamp, u, 0, v)  # open (again, when re-opened)
                        key = hu
                        if mode == sio.MODE_DIJKSTRA:
                            key = ng
                        elif mode == sio.MODE_ASTAR:
                            key = ng + hu
                        if size >= cap:
                            overflow = 1
                        else:
                            size = heap_push(work, B, size, key, (pushes << 32) | ti.cast(u, ti.i64))
                            pushes += 1
        sp.finish(work, W, found, goal, expanded, pushes, overflow, capped)

    return search
