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
from typing import NamedTuple

import numpy as np
import taichi as ti

from kernels.common import BIG, COSTS, OFFSETS, SQRT2, GridConfig
from kernels.heap import VERTEX_MASK, heap_pop, heap_push

MODE_DIJKSTRA, MODE_ASTAR, MODE_GREEDY = 0, 1, 2
H_ARRAY, H_EUCLID, H_OCTILE, H_ZERO = 0, 1, 2, 3
# io layout
IO_SR, IO_SC, IO_GR, IO_GC, IO_MODE, IO_REOPEN, IO_MAX_EXP, IO_HKIND, IO_CAP = range(9)
IO_FOUND, IO_EXPANDED, IO_EVALUATED, IO_PATH_LEN, IO_OVERFLOW, IO_CAPPED = range(9, 15)
IO_SIZE = 16


class SearchIO(NamedTuple):
    """The ``io`` array of the kernel, typed: inputs (``pack``) and outputs (``unpack``)."""

    start: tuple
    goal: tuple
    mode: int
    reopen: bool
    max_expansions: int  # <= 0: no cap
    hkind: int
    cap: int

    def pack(self) -> np.ndarray:
        """The int64 (IO_SIZE,) array the kernel reads."""
        io = np.zeros(IO_SIZE, np.int64)
        io[[IO_SR, IO_SC, IO_GR, IO_GC]] = self.start[0], self.start[1], self.goal[0], self.goal[1]
        io[IO_MODE], io[IO_REOPEN], io[IO_HKIND] = self.mode, int(bool(self.reopen)), self.hkind
        io[IO_MAX_EXP], io[IO_CAP] = self.max_expansions, self.cap
        return io


class SearchOutput(NamedTuple):
    """What the kernel wrote: counters from ``io``, g per cell and the path from the work arrays."""

    found: bool
    expanded: int
    evaluated: int
    overflow: bool
    capped: bool
    g: np.ndarray  # float64 (N,): cost-so-far per cell (BIG where never reached)
    path: np.ndarray  # int64 (K, 2), start first; (0, 2) when not found

    @staticmethod
    def unpack(io: np.ndarray, wf: np.ndarray, wi: np.ndarray, n_cells: int) -> "SearchOutput":
        """Read the outputs of a kernel call on a map of ``n_cells`` cells (layout in the module docstring)."""
        k = int(io[IO_PATH_LEN]) if io[IO_FOUND] else 0
        path = wi[n_cells : n_cells + 2 * k].reshape(k, 2)[::-1].astype(np.int64)
        return SearchOutput(bool(io[IO_FOUND]), int(io[IO_EXPANDED]), int(io[IO_EVALUATED]), bool(io[IO_OVERFLOW]),
                            bool(io[IO_CAPPED]), wf[:n_cells], path)


def work_sizes(n_cells: int, cap: int):
    """(len(wf), len(wp), len(wi)) for a map of ``n_cells`` cells and a heap of ``cap`` entries."""
    return n_cells + cap, n_cells + cap, 3 * n_cells


@functools.lru_cache(maxsize=None)
def search_kernel(cfg: GridConfig):
    """Return ``search(free u8 (H,W), h f64 (H,W) or (1,1), io i64, wf f64, wp i64, wi i32, closed u8, trace i32)``.

    ``trace`` receives the first ``len(trace)`` expanded vertices (flat indices) in expansion order.

    With ``io[IO_HKIND] == H_ARRAY`` the heuristic is read from ``h`` (inf = dead cell, never
    pushed); otherwise euclid, octile or zero is computed on the fly and ``h`` is not read.
    ``io[IO_MAX_EXP] <= 0`` means no cap.
    """
    corner_cutting = cfg.corner_cutting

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
                out = ti.max(dr, dc) + ti.f64(SQRT2 - 1.0) * ti.min(dr, dc)
        return out

    @ti.kernel
    def search(
        free: ti.types.ndarray(dtype=ti.u8, ndim=2),
        h: ti.types.ndarray(dtype=ti.f64, ndim=2),
        io: ti.types.ndarray(dtype=ti.i64, ndim=1),
        wf: ti.types.ndarray(dtype=ti.f64, ndim=1),
        wp: ti.types.ndarray(dtype=ti.i64, ndim=1),
        wi: ti.types.ndarray(dtype=ti.i32, ndim=1),
        closed: ti.types.ndarray(dtype=ti.u8, ndim=1),
        trace: ti.types.ndarray(dtype=ti.i32, ndim=1),
    ):
        H, W = free.shape[0], free.shape[1]
        T = trace.shape[0]  # record the first T expanded vertices, in order (T = 1 and unused: off)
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
            closed[v] = ti.u8(1)
            if expanded < T:
                trace[expanded] = v
            expanded += 1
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
                nr, nc = r + dr, c + dc
                valid = 0
                if 0 <= nr < H and 0 <= nc < W:
                    if free[nr, nc] != 0:
                        valid = 1
                        if ti.static(not corner_cutting and dr != 0 and dc != 0):
                            if free[r + dr, c] == 0 or free[r, c + dc] == 0:
                                valid = 0
                if valid == 1:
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
            x = goal
            while x >= 0:
                xr = x // W
                wi[P + 2 * n_path] = xr
                wi[P + 2 * n_path + 1] = x - xr * W
                n_path += 1
                x = wi[x]
        io[IO_FOUND] = found
        io[IO_EXPANDED] = expanded
        io[IO_EVALUATED] = pushes
        io[IO_PATH_LEN] = n_path
        io[IO_OVERFLOW] = overflow
        io[IO_CAPPED] = capped

    return search
