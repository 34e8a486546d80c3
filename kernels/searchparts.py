"""``ti.func`` pieces shared by the search kernels (``kernels.search``, ``kernels.focal``): the octile
distance, the work array's cells (``kernels.search_io``), the expansion of a vertex and its neighbour
loop (on ``kernels.common.edge_valid_func``), the path read back from the parents, and the output
counters."""

import functools

import taichi as ti

from kernels import search_io as sio
from kernels.common import BIG, COSTS, OFFSETS, SQRT2, edge_valid_func


@ti.func
def octile(r: ti.i32, c: ti.i32, gr: ti.i32, gc: ti.i32) -> ti.f64:
    """Octile distance from (r, c) to (gr, gc), float64."""
    dr = ti.abs(ti.cast(r - gr, ti.f64))
    dc = ti.abs(ti.cast(c - gc, ti.f64))
    return ti.max(dr, dc) + ti.f64(SQRT2 - 1.0) * ti.min(dr, dc)


@ti.func
def get_f(work: ti.template(), i: ti.i64) -> ti.f64:
    """The float64 stored at ``work[i]``."""
    return ti.bit_cast(work[i], ti.f64)


@ti.func
def put_f(work: ti.template(), i: ti.i64, x: ti.f64):
    """Store the float64 ``x`` at ``work[i]``."""
    work[i] = ti.bit_cast(x, ti.i64)


# The cell pieces take the header's ``cells`` offset and ``stamp`` as arguments, read once per
# kernel: the kernel writes ``work``, so a value read from it inside the loop is read again each time.


@ti.func
def cell(cells: ti.i64, x: ti.i32, field: ti.template()) -> ti.i64:
    """Where ``field`` (a ``CELL_*``) of cell ``x``'s record is in the work array."""
    return cells + sio.CELL_SIZE * ti.cast(x, ti.i64) + field


@ti.func
def closed_of(work: ti.template(), cells: ti.i64, x: ti.i32) -> ti.i64:
    """0 open, 1 closed, 2 re-opened after closing, for a cell of this query (pushed at least once)."""
    return (work[cell(cells, x, sio.CELL_STATE)] >> 32) & 3


@ti.func
def set_state(work: ti.template(), cells: ti.i64, stamp: ti.i64, x: ti.i32, c: ti.i64, parent: ti.i32):
    """Make cell ``x`` this query's with closed state ``c`` and ``parent``."""
    low = ti.cast(parent, ti.i64) & ti.i64(0xFFFFFFFF)
    work[cell(cells, x, sio.CELL_STATE)] = (stamp << sio.STAMP_SHIFT) | (c << 32) | low


@ti.func
def set_closed(work: ti.template(), cells: ti.i64, stamp: ti.i64, x: ti.i32, c: ti.i64):
    """Set the closed state of a cell of this query, keeping its parent."""
    s = cell(cells, x, sio.CELL_STATE)
    work[s] = (stamp << sio.STAMP_SHIFT) | (c << 32) | (work[s] & ti.i64(0xFFFFFFFF))


@ti.func
def map_shape(work: ti.template()):
    """The map's (rows, cols) as the header holds them."""
    return ti.cast(work[sio.IO_ROWS], ti.i32), ti.cast(work[sio.IO_COLS], ti.i32)


@ti.func
def start_search(work: ti.template(), W: ti.i32):
    """Give the start g = 0, no parent and push order 0; return (start, goal) as flat indices, then
    the start's and the goal's (row, col) as the header holds them: (start, goal, sr, sc, gr, gc)."""
    sr, sc = ti.cast(work[sio.IO_SR], ti.i32), ti.cast(work[sio.IO_SC], ti.i32)
    gr, gc = ti.cast(work[sio.IO_GR], ti.i32), ti.cast(work[sio.IO_GC], ti.i32)
    start = sr * W + sc
    cells = work[sio.IO_AT_CELLS]
    set_state(work, cells, work[sio.IO_STAMP], start, 0, -1)
    put_f(work, cell(cells, start, sio.CELL_G), 0.0)
    work[work[sio.IO_AT_CUR] + start] = 0
    return start, gr * W + gc, sr, sc, gr, gc


@ti.func
def settle(
    work: ti.template(), cells: ti.i64, stamp: ti.i64, v: ti.i32, goal: ti.i32, expanded: ti.i64, max_exp: ti.i64
):
    """Expand ``v``, the ``expanded``-th expansion: close it and trace it while there is room.
    Return (expansions, found, capped, g of v): found when ``v`` is the goal, capped at ``max_exp`` (> 0)."""
    set_closed(work, cells, stamp, v, 1)
    if expanded < work[sio.IO_TRACE]:
        work[work[sio.IO_AT_TRACE] + expanded] = v
    n = expanded + 1
    found, capped = 0, 0
    if v == goal:
        found = 1
    elif max_exp > 0 and n >= max_exp:
        capped = 1
    return n, found, capped, get_f(work, cell(cells, v, sio.CELL_G))


@functools.lru_cache(maxsize=None)
def neighbour_func(corner_cutting: bool):
    """``neighbour(free, work, cells, stamp, H, W, v, vr, vc, gv, n, reopen, stop) -> (u, ur, uc, g, closed)``:
    the ``n``-th neighbour (a static index into ``kernels.common.OFFSETS``), as a flat index ``u`` and
    as (``ur``, ``uc``), of the expanded vertex ``v`` at (``vr``, ``vc``) with cost-so-far ``gv``, when
    the edge is valid, the path through ``v`` improves its cost-so-far to ``g``, it is not closed (or
    ``reopen``), and ``stop`` is 0 (nonzero once the search has stopped: goal found, capped or heap
    overflowed); u = -1 otherwise. ``closed`` is the neighbour's closed state (0 for one this query
    has not reached). The caller divides ``v`` by the width once per expansion, so no neighbour
    does. The loop over ``n`` is the caller's, so that the push stays its own."""
    edge_valid = edge_valid_func(corner_cutting)

    @ti.func
    def neighbour(
        free: ti.template(),
        work: ti.template(),
        cells: ti.i64,
        stamp: ti.i64,
        H: ti.i32,
        W: ti.i32,
        v: ti.i32,
        vr: ti.i32,
        vc: ti.i32,
        gv: ti.f64,
        n: ti.template(),
        reopen: ti.i64,
        stop: ti.i32,
    ):
        dr, dc = ti.static(OFFSETS[n][0], OFFSETS[n][1])
        u = -1
        ng = gv + ti.f64(ti.static(COSTS[n]))
        closed = ti.i64(0)
        if stop == 0 and edge_valid(free, H, W, v, vr, vc, dr, dc) == 1:
            x = v + dr * W + dc  # (vr + dr) * W + vc + dc, with no division per neighbour
            s = cell(cells, x, sio.CELL_STATE)
            word = work[s]
            gx = ti.f64(BIG)  # a cell of an older query: unreached and open
            if (word >> sio.STAMP_SHIFT) == stamp:
                gx = get_f(work, s + sio.CELL_G)
                closed = (word >> 32) & 3
            if ng < gx and (reopen != 0 or closed != 1):
                u = x
        return u, vr + dr, vc + dc, ng, closed

    return neighbour


@ti.func
def heap_base(work: ti.template(), k: ti.i64) -> ti.i64:
    """Where the ``k``-th heap of the work array starts."""
    return work[sio.IO_AT_HEAP] + 2 * k * work[sio.IO_CAP]


@ti.func
def finish(
    work: ti.template(),
    W: ti.i32,
    found: ti.i32,
    goal: ti.i32,
    expanded: ti.i64,
    pushes: ti.i64,
    overflow: ti.i32,
    capped: ti.i32,
):
    """Write the path ((row, col) pairs from the goal back along the parents) and the counters."""
    n_path = 0
    if found == 1:
        x = goal
        cells, X = work[sio.IO_AT_CELLS], work[sio.IO_AT_PATH]
        while x >= 0:
            xr = x // W
            work[X + 2 * n_path] = xr
            work[X + 2 * n_path + 1] = x - xr * W
            n_path += 1
            x = ti.cast(work[cell(cells, x, sio.CELL_STATE)] & ti.i64(0xFFFFFFFF), ti.i32)  # the parent
    work[sio.IO_FOUND] = found
    work[sio.IO_EXPANDED] = expanded
    work[sio.IO_EVALUATED] = pushes
    work[sio.IO_PATH_LEN] = n_path
    work[sio.IO_OVERFLOW] = overflow
    work[sio.IO_CAPPED] = capped
