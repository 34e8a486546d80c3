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
lazy-deletion heaps (``kernels.heap``) live in the work array (``kernels.search_io``, with
``heaps=3``): OPEN_F (heap 0), every push, by f, for f_min; PEND (heap 1), pushes not yet eligible
for FOCAL, by f; FOCAL (heap 2), eligible pushes, by h.

An entry (push order, vertex) is live iff the vertex is open (closed state 0, or 2 for re-opened
after closing) and its latest push has that order (``cur``). The bound ``w`` is the header's
``IO_W``; ``IO_MODE`` is unused.
"""

import functools

import taichi as ti

from kernels import search_io as sio
from kernels import searchparts as sp
from kernels.common import BIG, F64_1, I64_1, U8_1, GridConfig
from kernels.heap import VERTEX_MASK, heap_pop, heap_push, heap_top

MODE_FOCAL = 3  # beside kernels.search's MODE_* constants


@functools.lru_cache(maxsize=None)
def focal_kernel(cfg: GridConfig):
    """Return ``focal(free u8 (H*W), h f64 (H*W), work i64)``, the map and the heuristic flat (row-major),
    ``work`` as ``kernels.search_io`` lays it out, with three heaps and the map's shape.

    ``h`` = inf marks a dead cell, never pushed. ``IO_MAX_EXP <= 0`` means no cap.
    """
    neighbour = sp.neighbour_func(cfg.corner_cutting)

    @ti.func
    def live(work: ti.template(), cells: ti.i64, CUR: ti.i64, pk: ti.i64, open_states: ti.template()) -> ti.i32:
        """1 iff the entry ``pk`` is its vertex's latest push and the vertex's closed state is open
        (``open_states`` 1: state 0; 2: state 0 or 2)."""
        x = ti.cast(pk & ti.i64(VERTEX_MASK), ti.i32)
        st = sp.closed_of(work, cells, x)
        ok = 0
        if st == 0 or (st == 2 and open_states == 2):
            if work[CUR + x] == (pk >> 32):
                ok = 1
        return ok

    @ti.kernel
    def focal(free: U8_1, h: F64_1, work: I64_1):
        H, W = sp.map_shape(work)
        cap, reopen, max_exp = work[sio.IO_CAP], work[sio.IO_REOPEN], work[sio.IO_MAX_EXP]
        w = sp.get_f(work, sio.IO_W)
        cells, stamp, CUR = work[sio.IO_AT_CELLS], work[sio.IO_STAMP], work[sio.IO_AT_CUR]
        BO, BP, BF = sp.heap_base(work, 0), sp.heap_base(work, 1), sp.heap_base(work, 2)
        start, goal, sr, sc, gr, gc = sp.start_search(work, W)
        expanded = ti.i64(0)
        found, overflow, capped = 0, 0, 0
        n_open = heap_push(work, BO, 0, sp.octile(sr, sc, gr, gc), ti.i64(start))
        n_pend = ti.i64(0)
        n_focal = heap_push(work, BF, 0, h[start], ti.i64(start))
        pushes = ti.i64(1)
        while found + capped + overflow == 0:
            # ---- f_min: drop dead entries from OPEN_F's top
            while n_open > 0:
                if live(work, cells, CUR, work[BO + 1], 2) == 1:
                    break
                n_open = heap_pop(work, BO, n_open)
            if n_open == 0:
                break
            bound = w * sp.get_f(work, BO)
            v = -1
            top = heap_top(work, BO)
            if sp.closed_of(work, cells, top) == 2:  # a re-opened vertex holds f_min: expand it
                v = top
                n_open = heap_pop(work, BO, n_open)
            # ---- move the pushes that became eligible from PEND to FOCAL
            while v < 0 and n_pend > 0:
                if sp.get_f(work, BP) > bound:
                    break
                pk = work[BP + 1]
                n_pend = heap_pop(work, BP, n_pend)
                if live(work, cells, CUR, pk, 1) == 1:
                    x = ti.cast(pk & ti.i64(VERTEX_MASK), ti.i32)
                    n_focal = heap_push(work, BF, n_focal, h[x], pk)
            # ---- pop FOCAL's best live entry (OPEN_F's live top is in FOCAL, so there is one)
            while v < 0 and n_focal > 0:
                pk = work[BF + 1]
                n_focal = heap_pop(work, BF, n_focal)
                if live(work, cells, CUR, pk, 1) == 1:
                    v = ti.cast(pk & ti.i64(VERTEX_MASK), ti.i32)
                    break
            if v < 0:
                break
            expanded, found, capped, gv = sp.settle(work, cells, stamp, v, goal, expanded, max_exp)
            vr = v // W  # once per expansion
            vc = v - vr * W
            for n in ti.static(range(8)):  # none once the search stops (found or capped)
                stop = found + capped + overflow
                u, ur, uc, ng, closed = neighbour(free, work, cells, stamp, H, W, v, vr, vc, gv, n, reopen, stop)
                if u >= 0:
                    hu = h[u]
                    if hu < BIG:  # inf marks a dead cell: never pushed
                        if n_open >= cap or n_pend >= cap or n_focal >= cap:
                            overflow = 1
                        else:
                            sp.put_f(work, sp.cell(cells, u, sio.CELL_G), ng)
                            work[CUR + u] = pushes
                            packed = (pushes << 32) | ti.cast(u, ti.i64)
                            fu = ng + sp.octile(ur, uc, gr, gc)
                            n_open = heap_push(work, BO, n_open, fu, packed)
                            sp.set_state(work, cells, stamp, u, ti.min(closed, 1) * 2, v)  # 0, or 2: re-opened
                            if closed == 0:  # a re-opened vertex waits on OPEN only
                                if fu <= bound:
                                    n_focal = heap_push(work, BF, n_focal, hu, packed)
                                else:
                                    n_pend = heap_push(work, BP, n_pend, fu, packed)
                            pushes += 1
        sp.finish(work, W, found, goal, expanded, pushes, overflow, capped)

    return focal
