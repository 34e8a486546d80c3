"""``ti.func`` pieces shared by the search kernels (``kernels.search``, ``kernels.focal``): the edge
rule on one map, the octile distance, the path read back from the parents, and the output counters."""

import functools

import taichi as ti

from kernels.common import SQRT2
from kernels.search_io import IO_CAPPED, IO_EVALUATED, IO_EXPANDED, IO_FOUND, IO_OVERFLOW, IO_PATH_LEN


@functools.lru_cache(maxsize=None)
def edge_valid_func(corner_cutting: bool):
    """``edge_valid(free (H, W), r, c, dr, dc) -> 1 | 0``: the protocol's edge rule from free cell (r, c)."""

    @ti.func
    def edge_valid(free: ti.template(), r: ti.i32, c: ti.i32, dr: ti.template(), dc: ti.template()) -> ti.i32:
        H, W = free.shape[0], free.shape[1]
        nr, nc = r + dr, c + dc
        valid = 0
        if 0 <= nr < H and 0 <= nc < W:
            if free[nr, nc] != 0:
                valid = 1
                if ti.static(not corner_cutting and dr != 0 and dc != 0):
                    if free[r + dr, c] == 0 or free[r, c + dc] == 0:
                        valid = 0
        return valid

    return edge_valid


@ti.func
def octile(r: ti.i32, c: ti.i32, gr: ti.i32, gc: ti.i32) -> ti.f64:
    """Octile distance from (r, c) to (gr, gc), float64."""
    dr = ti.abs(ti.cast(r - gr, ti.f64))
    dc = ti.abs(ti.cast(c - gc, ti.f64))
    return ti.max(dr, dc) + ti.f64(SQRT2 - 1.0) * ti.min(dr, dc)


@ti.func
def close(closed: ti.template(), trace: ti.template(), v: ti.i32, expanded: ti.i64) -> ti.i64:
    """Close ``v`` (the ``expanded``-th expansion), record it in ``trace`` while there is room;
    return the new count of expansions."""
    closed[v] = ti.u8(1)
    if expanded < trace.shape[0]:
        trace[expanded] = v
    return expanded + 1


@ti.func
def write_path(wi: ti.template(), goal: ti.i32, W: ti.i32, P: ti.i32) -> ti.i32:
    """Follow the parents ``wi[:N]`` from ``goal`` and write (row, col) pairs from ``wi[P]`` on,
    goal first; return the number of cells."""
    n_path = 0
    x = goal
    while x >= 0:
        xr = x // W
        wi[P + 2 * n_path] = xr
        wi[P + 2 * n_path + 1] = x - xr * W
        n_path += 1
        x = wi[x]
    return n_path


@ti.func
def write_outputs(
    io: ti.template(), found: ti.i32, expanded: ti.i64, pushes: ti.i64, n_path: ti.i32, overflow: ti.i32, capped: ti.i32
):
    """The counters of a finished search into ``io`` (layout in ``kernels.search_io``)."""
    io[IO_FOUND] = found
    io[IO_EXPANDED] = expanded
    io[IO_EVALUATED] = pushes
    io[IO_PATH_LEN] = n_path
    io[IO_OVERFLOW] = overflow
    io[IO_CAPPED] = capped
