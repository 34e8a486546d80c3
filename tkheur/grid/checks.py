"""Argument checks shared by the public API. Every failure is a ``ValueError`` naming the input."""

import numbers

import numpy as np


def as_free(free, name: str = "free") -> np.ndarray:
    """Return ``free`` as a C-contiguous bool (H, W) array, or raise ValueError."""
    arr = np.asarray(free)
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected a 2D occupancy grid, got an array of shape {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{name}: the grid is empty (shape {arr.shape})")
    if arr.dtype != np.bool_:
        if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.bool_)):
            raise ValueError(f"{name}: expected a bool grid (True = free), got dtype {arr.dtype}")
        arr = arr != 0
    return np.ascontiguousarray(arr)


def as_free_batch(free, name: str = "free") -> np.ndarray:
    """Return ``free`` as a C-contiguous bool (B, H, W) array, or raise ValueError."""
    arr = np.asarray(free)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3:
        raise ValueError(f"{name}: expected (B, H, W) grids, got an array of shape {arr.shape}")
    if arr.dtype != np.bool_:
        arr = arr != 0
    return np.ascontiguousarray(arr)


def as_cell(cell, shape, name: str) -> tuple:
    """Return ``cell`` as an in-bounds (row, col) tuple of ints, or raise ValueError."""
    try:
        items = list(cell)
    except TypeError:
        raise ValueError(f"{name}: expected a (row, col) pair, got {cell!r}") from None
    if len(items) != 2:
        raise ValueError(f"{name}: expected a (row, col) pair, got {cell!r}")
    out = []
    for x in items:
        if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Integral):
            if isinstance(x, numbers.Real) and float(x).is_integer():
                raise ValueError(f"{name}: coordinates must be integers, got {cell!r}")
            raise ValueError(f"{name}: coordinates must be integers, got {cell!r}")
        out.append(int(x))
    r, c = out
    if not (0 <= r < shape[0] and 0 <= c < shape[1]):
        raise ValueError(f"{name}: {tuple(out)} is outside the {shape[0]}x{shape[1]} map")
    return r, c


def as_free_cell(cell, free: np.ndarray, name: str) -> tuple:
    """Like :func:`as_cell`, and also require the cell to be free."""
    r, c = as_cell(cell, free.shape, name)
    if not free[r, c]:
        raise ValueError(f"{name}: {(r, c)} is on an obstacle")
    return r, c
