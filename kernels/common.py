"""Shared constants of the 8-connected grid graph used by every kernel.

Neighbour order (also the order in which the search pushes successors, which matters for ties):
N, S, W, E, NW, NE, SW, SE, as (d_row, d_col).
"""
import math
from dataclasses import dataclass

OFFSETS = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))
COSTS = (1.0, 1.0, 1.0, 1.0, math.sqrt(2.0), math.sqrt(2.0), math.sqrt(2.0), math.sqrt(2.0))
SQRT2 = math.sqrt(2.0)
BIG = 1e30  # "infinity" inside kernels; wrappers turn values >= BIG / 2 into inf


@dataclass(frozen=True)
class GridConfig:
    """Static (compile-time) options of a grid kernel.

    corner_cutting: when False a diagonal move also needs both adjacent cardinal cells free.
    """

    corner_cutting: bool = True
