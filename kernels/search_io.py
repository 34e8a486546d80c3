"""The search kernels' packed arguments, typed: the ``io`` array's layout (``IO_*``), its inputs
(:class:`SearchIO`), the outputs read back (:class:`SearchOutput`), and the work arrays' sizes.
The layout of the work arrays is in ``kernels.search``'s docstring."""

from typing import NamedTuple

import numpy as np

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
        return SearchOutput(
            bool(io[IO_FOUND]),
            int(io[IO_EXPANDED]),
            int(io[IO_EVALUATED]),
            bool(io[IO_OVERFLOW]),
            bool(io[IO_CAPPED]),
            wf[:n_cells],
            path,
        )


def work_sizes(n_cells: int, cap: int):
    """(len(wf), len(wp), len(wi)) for a map of ``n_cells`` cells and a heap of ``cap`` entries."""
    return n_cells + cap, n_cells + cap, 3 * n_cells
