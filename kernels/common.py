"""Shared constants of the 8-connected grid graph used by every kernel, and its edge rule.

Neighbour order (also the order in which the search pushes successors, which matters for ties):
N, S, W, E, NW, NE, SW, SE, as (d_row, d_col).
"""

import functools
import math
from dataclasses import dataclass

import taichi as ti

OFFSETS = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))
COSTS = (1.0, 1.0, 1.0, 1.0, math.sqrt(2.0), math.sqrt(2.0), math.sqrt(2.0), math.sqrt(2.0))
SQRT2 = math.sqrt(2.0)
# Taichi's CPU backend hands a range-for to its threads in chunks of about 512 iterations, so a
# loop over a batch of 32 maps runs on one thread. Batched kernels whose iterations are whole maps
# loop over B * MAP_STRIDE iterations and work on every MAP_STRIDE-th one: one map per chunk.
MAP_STRIDE = 512
BIG = 1e30  # "infinity" inside kernels; wrappers turn values >= BIG / 2 into inf


@dataclass(frozen=True)
class GridConfig:
    """Static (compile-time) options of a grid kernel.

    corner_cutting: when False a diagonal move also needs both adjacent cardinal cells free.
    """

    corner_cutting: bool = True


def _nd(dtype, ndim: int):
    return ti.types.ndarray(dtype=dtype, ndim=ndim)


# Kernel argument types: numpy arrays (or torch tensors) of this dtype and rank, passed zero-copy.
U8_1, U8_2, U8_3 = _nd(ti.u8, 1), _nd(ti.u8, 2), _nd(ti.u8, 3)
I32_1, I32_2, I32_3 = _nd(ti.i32, 1), _nd(ti.i32, 2), _nd(ti.i32, 3)
I64_1 = _nd(ti.i64, 1)
F32_1, F32_3 = _nd(ti.f32, 1), _nd(ti.f32, 3)
F64_1, F64_2, F64_3 = _nd(ti.f64, 1), _nd(ti.f64, 2), _nd(ti.f64, 3)


@functools.lru_cache(maxsize=None)
def edge_valid_func(corner_cutting: bool):
    """``edge_valid(free (H * W) flat, H, W, v, r, c, dr, dc) -> 1 | 0``: the protocol's edge rule from free
    cell v = (r, c) of an H x W map to the cell (dr, dc) away (static offsets). The one rule of the
    search kernels and the cost-to-go and TD kernels; for a batch, v indexes the whole batch and r, c
    the map."""

    @ti.func
    def edge_valid(
        free: ti.template(), H: ti.i32, W: ti.i32, v: ti.i32, r: ti.i32, c: ti.i32, dr: ti.template(), dc: ti.template()
    ) -> ti.i32:
        nr, nc = r + dr, c + dc
        valid = 0
        if 0 <= nr < H and 0 <= nc < W:
            if free[v + dr * W + dc] != 0:
                valid = 1
                if ti.static(not corner_cutting and dr != 0 and dc != 0):
                    if free[v + dr * W] == 0 or free[v + dc] == 0:
                        valid = 0
        return valid

    return edge_valid
