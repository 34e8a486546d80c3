"""The search kernels' one work array, typed: its ``io`` header (``IO_*``), the layout of the rest
(:class:`WorkLayout`), the inputs written into it (:class:`SearchIO`) and the outputs read back
(:class:`SearchOutput`).

Taichi's Python launch costs time per array argument, so the search kernels take three:
the map, the heuristic map and ``work``, an int64 array that holds everything else (float64 values
are stored as their bits). The map and the heuristic come flat (1D, row-major): an (H, W) ndarray
reloads its shape at every access, and a flat index needs only the vertex plus the neighbour's
offset. ``work`` is laid out as:

- ``[0, IO_SIZE)``: the header, inputs ``IO_SR`` .. ``IO_W``, the offsets ``IO_AT_*`` and the map's
  shape ``IO_ROWS``, ``IO_COLS`` written by :meth:`SearchIO.pack`, outputs ``IO_FOUND`` .. ``IO_CAPPED``
  written by the kernel;
- ``cells``: a record of two int64 per cell, at ``cells + 2 x``:
  - ``CELL_STATE``: ``stamp << 34 | closed << 32 | parent``, closed 0 (open), 1 (closed) or 2
    (re-opened after closing, focal search only) and the parent's flat index in the low 32 bits
    (all ones, -1, for the start). A cell belongs to this query iff its stamp is the query's; one
    that does not reads as unreached and open. So a kept work array needs no clearing between
    queries, and a cell is written only when the search pushes or expands it;
  - ``CELL_G``: the cost-so-far (float64 bits), valid for this query's cells;
- ``cur``: the push order of each cell's latest push (focal search only; written with each push);
- ``path``: the path as (row, col) pairs, goal first;
- ``heap``: ``heaps`` implicit heaps of ``cap`` entries each, an entry two int64s (score bits, then
  ``push order << 32 | vertex``; ``kernels.heap``);
- ``trace``: the first ``IO_TRACE`` expanded vertices (flat indices), in order.
"""

import struct
from typing import NamedTuple

import numpy as np

MODE_DIJKSTRA, MODE_ASTAR, MODE_GREEDY = 0, 1, 2
H_ARRAY, H_EUCLID, H_OCTILE, H_ZERO = 0, 1, 2, 3
# header: inputs
IO_SR, IO_SC, IO_GR, IO_GC, IO_MODE, IO_REOPEN, IO_MAX_EXP, IO_HKIND, IO_CAP = range(9)
IO_STAMP, IO_TRACE, IO_W = 9, 10, 11  # the query's stamp (>= 1), trace length, focal bound (float64 bits)
IO_AT_CELLS, IO_AT_CUR, IO_AT_PATH, IO_AT_HEAP, IO_AT_TRACE = range(12, 17)
# header: outputs
IO_FOUND, IO_EXPANDED, IO_EVALUATED, IO_PATH_LEN, IO_OVERFLOW, IO_CAPPED = range(17, 23)
# header: inputs again, the map's shape (the kernels index the map and the heuristic flat)
IO_ROWS, IO_COLS = 23, 24
IO_SIZE = 32
# a cell's record
CELL_STATE, CELL_G = range(2)
CELL_SIZE = 2
STAMP_SHIFT = 34  # the state word: stamp << 34 | closed << 32 | parent (32 bits)
MAX_STAMP = 2**29  # a kept work array is cleared once its stamps reach this (the word stays positive)


class WorkLayout(NamedTuple):
    """Where each part of ``work`` starts, for a map of ``n`` cells (see the module docstring)."""

    n: int
    cells: int
    cur: int
    path: int
    heap: int
    trace: int
    size: int  # len(work)

    @staticmethod
    def of(n_cells: int, cap: int, heaps: int, trace: int) -> "WorkLayout":
        """The layout for ``heaps`` heaps of ``cap`` entries and a trace of ``trace`` vertices."""
        n = int(n_cells)
        cur = IO_SIZE + CELL_SIZE * n
        path = cur + n
        heap = path + 2 * n
        at_trace = heap + 2 * heaps * int(cap)
        return WorkLayout(n, IO_SIZE, cur, path, heap, at_trace, at_trace + int(trace))

    def g_and_closed(self, work: np.ndarray):
        """(g float64 (n,), closed bool (n,)) of the last query on ``work``: g is inf where that query
        never reached a cell."""
        cells = work[self.cells : self.cells + CELL_SIZE * self.n].reshape(self.n, CELL_SIZE)
        state = cells[:, CELL_STATE]
        mine = (state >> STAMP_SHIFT) == work[IO_STAMP]
        g = np.where(mine, cells[:, CELL_G].view(np.float64), np.inf)
        return g, mine & (((state >> 32) & 3) == 1)


class SearchIO(NamedTuple):
    """The inputs of a search, written into the header of ``work``."""

    start: tuple
    goal: tuple
    mode: int
    reopen: bool
    max_expansions: int  # <= 0: no cap
    hkind: int
    cap: int
    shape: tuple  # the map's (rows, cols)

    def pack(self, work: np.ndarray, layout: WorkLayout, stamp: int, w: float = 1.0) -> None:
        """Write the header: these inputs, the query's ``stamp``, focal's bound ``w`` and the layout."""
        wbits = struct.unpack("<q", struct.pack("<d", float(w)))[0]  # the float64's bits
        (sr, sc), (gr, gc) = self.start, self.goal
        head = [sr, sc, gr, gc, self.mode, int(bool(self.reopen)), self.max_expansions, self.hkind, self.cap]
        head += [stamp, layout.size - layout.trace, wbits, layout.cells, layout.cur, layout.path, layout.heap]
        head += [layout.trace]
        head += [0] * (IO_ROWS - len(head))  # in IO_* order: IO_SR .. IO_AT_TRACE, the outputs, the shape
        head += list(self.shape)
        head += [0] * (IO_SIZE - len(head))
        work[:IO_SIZE] = head


class SearchOutput(NamedTuple):
    """What the kernel wrote: the header's counters and the path."""

    found: bool
    expanded: int
    evaluated: int
    overflow: bool
    capped: bool
    path: np.ndarray  # int64 (K, 2), start first; (0, 2) when not found

    @staticmethod
    def unpack(work: np.ndarray, layout: WorkLayout) -> "SearchOutput":
        """Read the outputs of a kernel call."""
        io = work[:IO_SIZE].tolist()
        k = io[IO_PATH_LEN] if io[IO_FOUND] else 0
        path = work[layout.path : layout.path + 2 * k].reshape(k, 2)[::-1].copy()
        return SearchOutput(
            bool(io[IO_FOUND]), io[IO_EXPANDED], io[IO_EVALUATED], bool(io[IO_OVERFLOW]), bool(io[IO_CAPPED]), path
        )
