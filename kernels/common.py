"""Shared constants of the 8-connected grid graph used by every kernel.

Neighbour order (also the order in which the search pushes successors, which matters for ties):
N, S, W, E, NW, NE, SW, SE, as (d_row, d_col).
"""
import math
from dataclasses import dataclass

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
