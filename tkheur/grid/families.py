"""Seeded generators of map families beyond the dataset's 8 environments, for a model of any map.

Each draws a bool (H, W) map (True = free) of a family that the Moving AI benchmarks hold, at a
feature scale drawn per map, so that one map size covers what several map sizes show:

- random: obstacles placed cell by cell, independently, at a density drawn in [0.05, 0.35].
- rooms: a grid of square rooms (side drawn in [8, 40]) with 1-cell walls; each wall between two
  rooms has a door (width 1-4) with probability 0.7, and a spanning tree of doors keeps every room
  reachable.
- maze: a perfect maze (depth-first carving) whose corridors are w cells wide (w drawn from 1-6) and
  whose walls are 1-w cells thick.
- game: open, cave-like levels with irregular walls: random fill smoothed by a cellular automaton on
  a coarse grid (cell drawn in [2, 6]), upsampled, plus a few rectangular pillars.
- street: blocks of buildings between roads of varied width (2-8 cells) at varied spacing; blocks
  are split into buildings by alleys, and some blocks are open squares.

Every map keeps only its largest 4-connected free component, with the four corners carved free and
joined to it by short tunnels, so every free cell can reach every other one under either edge rule,
and the protocol's corner-to-corner query is solvable. Real Moving AI
maps of these families are never read here: they are what a model trained on these maps is checked
on.
"""

from typing import Callable, Dict, List

import numpy as np
from scipy import ndimage

from tkheur.grid.maps import FAMILIES

_CROSS = ndimage.generate_binary_structure(2, 1)  # 4-connectivity: valid under both edge rules


def _random(rng: np.random.Generator, shape) -> np.ndarray:
    density = rng.uniform(0.05, 0.35)
    return rng.random(shape) >= density


def _rooms(rng: np.random.Generator, shape) -> np.ndarray:
    H, W = shape
    side = int(rng.integers(8, 41))
    free = np.ones(shape, bool)
    rows, cols = list(range(side, H, side + 1)), list(range(side, W, side + 1))
    for r in rows:
        free[r, :] = False
    for c in cols:
        free[:, c] = False
    nr, nc = len(rows) + 1, len(cols) + 1  # rooms per column and per row
    r0 = [0] + [r + 1 for r in rows]  # first row of each band of rooms
    c0 = [0] + [c + 1 for c in cols]
    r1, c1 = rows + [H], cols + [W]  # one past the last row of each band
    walls = [("h", i, j) for i in range(nr - 1) for j in range(nc)] + [
        ("v", i, j) for i in range(nr) for j in range(nc - 1)
    ]
    parent = list(range(nr * nc))

    def root(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for k in rng.permutation(len(walls)):
        kind, i, j = walls[k]
        a, b = i * nc + j, (i + 1) * nc + j if kind == "h" else i * nc + j + 1
        joins = root(a) != root(b)
        if not joins and rng.random() > 0.7:
            continue
        parent[root(a)] = root(b)
        width = int(rng.integers(1, 5))
        if kind == "h":  # a door in the wall row below band i, inside column band j
            span = c1[j] - c0[j]
            at = c0[j] + int(rng.integers(0, max(1, span - width + 1)))
            free[rows[i], at : min(at + width, c1[j])] = True
        else:
            span = r1[i] - r0[i]
            at = r0[i] + int(rng.integers(0, max(1, span - width + 1)))
            free[at : min(at + width, r1[i]), cols[j]] = True
    return free


def _maze(rng: np.random.Generator, shape) -> np.ndarray:
    H, W = shape
    w = int(rng.integers(1, 7))
    t = int(rng.integers(1, w + 1))
    pitch = w + t
    nr, nc = -(-H // pitch), -(-W // pitch)  # the last row and column of maze cells may be cut off
    free = np.zeros((nr * pitch, nc * pitch), bool)
    seen = np.zeros((nr, nc), bool)
    stack = [(int(rng.integers(nr)), int(rng.integers(nc)))]
    seen[stack[0]] = True
    free[stack[0][0] * pitch : stack[0][0] * pitch + w, stack[0][1] * pitch : stack[0][1] * pitch + w] = True
    while stack:
        i, j = stack[-1]
        options = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))]
        options = [(a, b) for a, b in options if 0 <= a < nr and 0 <= b < nc and not seen[a, b]]
        if not options:
            stack.pop()
            continue
        a, b = options[int(rng.integers(len(options)))]
        seen[a, b] = True
        top, left = min(i, a) * pitch, min(j, b) * pitch
        bottom, right = max(i, a) * pitch + w, max(j, b) * pitch + w  # the two cells and the wall between
        free[top:bottom, left:right] = True
        stack.append((a, b))
    return free[:H, :W]


def _game(rng: np.random.Generator, shape) -> np.ndarray:
    H, W = shape
    cell = int(rng.integers(2, 7))
    h, w = -(-H // cell), -(-W // cell)
    wall = rng.random((h, w)) < rng.uniform(0.38, 0.50)
    for _ in range(4):  # a cell is wall where most of its 3x3 neighbourhood is
        n = ndimage.convolve(wall.astype(np.int32), np.ones((3, 3), np.int32), mode="constant", cval=1)
        wall = n >= 5
    free = ~np.repeat(np.repeat(wall, cell, 0), cell, 1)[:H, :W]
    for _ in range(int(rng.integers(0, 12))):  # pillars and crates
        ph, pw = int(rng.integers(2, 12)), int(rng.integers(2, 12))
        r, c = int(rng.integers(0, max(1, H - ph))), int(rng.integers(0, max(1, W - pw)))
        free[r : r + ph, c : c + pw] = False
    return free


def _cuts(rng: np.random.Generator, n: int, lo: int, hi: int, road: tuple) -> List[tuple]:
    """(start, end) spans of roads across an axis of ``n`` cells, blocks lo-hi cells apart."""
    out, at = [], int(rng.integers(0, lo))
    while at < n:
        width = int(rng.integers(*road))
        out.append((at, min(n, at + width)))
        at += width + int(rng.integers(lo, hi + 1))
    return out


def _street(rng: np.random.Generator, shape) -> np.ndarray:
    H, W = shape
    lo = int(rng.integers(10, 30))
    hi = lo + int(rng.integers(5, 30))
    road = (2, int(rng.integers(3, 9)))
    free = np.zeros(shape, bool)
    row_roads, col_roads = _cuts(rng, H, lo, hi, road), _cuts(rng, W, lo, hi, road)
    for a, b in row_roads:
        free[a:b, :] = True
    for a, b in col_roads:
        free[:, a:b] = True
    rb = [0] + [b for _, b in row_roads] + [H]
    cb = [0] + [b for _, b in col_roads] + [W]
    ra = [a for a, _ in row_roads] + [H]
    ca = [a for a, _ in col_roads] + [W]
    for i in range(len(ra)):  # each block: open square, or buildings split by alleys
        for j in range(len(ca)):
            top, bottom, left, right = rb[i], ra[i], cb[j], ca[j]
            if bottom - top < 3 or right - left < 3:
                continue
            if rng.random() < 0.1:
                free[top:bottom, left:right] = True
            elif rng.random() < 0.5:
                cut = int(rng.integers(top + 1, bottom - 1))
                free[cut : cut + 1, left:right] = True
            else:
                cut = int(rng.integers(left + 1, right - 1))
                free[top:bottom, cut : cut + 1] = True
    return free


GENERATORS: Dict[str, Callable] = {"random": _random, "rooms": _rooms, "maze": _maze, "game": _game, "street": _street}


def _connected_part(free: np.ndarray) -> np.ndarray:
    """``free`` reduced to its largest 4-connected component, with the four corners joined to it: each
    corner is carved free (3x3) and, outside the component, joined to its nearest cell by a 2-cell-wide
    L-shaped tunnel (down or up its column, then along that cell's row). Every cell outside is blocked."""
    H, W = free.shape
    free = free.copy()
    lab, n = ndimage.label(free, structure=_CROSS)
    if n == 0:
        free[:] = True
        return free
    big = lab == 1 + int(np.argmax(np.bincount(lab.ravel())[1:]))
    cells = np.argwhere(big)
    for r, c in ((0, 0), (0, W - 1), (H - 1, 0), (H - 1, W - 1)):
        free[max(0, r - 2) : r + 3, max(0, c - 2) : c + 3] = True
        if big[r, c]:
            continue
        tr, tc = cells[np.argmin((cells[:, 0] - r) ** 2 + (cells[:, 1] - c) ** 2)]
        c0 = min(c, W - 2)
        free[min(r, tr) : max(r, tr) + 1, c0 : c0 + 2] = True  # along the corner's column
        r0 = min(tr, H - 2)
        free[r0 : r0 + 2, min(c, tc) : max(c, tc) + 1] = True  # along the component cell's row
    lab, _ = ndimage.label(free, structure=_CROSS)
    return lab == lab[0, 0]


def generate_family_map(family: str, rng: np.random.Generator, shape=(201, 201)) -> np.ndarray:
    """Draw one bool (H, W) map of ``family`` from ``rng``: redrawn until its corners connect, its
    free cells one 4-connected component (redrawn while under a fifth of it is free)."""
    if family not in GENERATORS:
        raise ValueError(f"family: unknown map family {family!r}; choose from {', '.join(FAMILIES)}")
    H, W = (int(s) for s in shape)
    if min(H, W) < 16:
        raise ValueError(f"shape: each side must be at least 16 cells, got {H}x{W}")
    for _ in range(100):
        free = _connected_part(GENERATORS[family](rng, (H, W)))
        if free.mean() > 0.2:
            break
    return free


def generate_family_maps(family: str, n: int, seed: int = 0, shape=(201, 201)) -> List[np.ndarray]:
    """``n`` maps of ``family``; the same (family, n, seed, shape) always gives the same maps."""
    key = FAMILIES.index(family) if family in FAMILIES else len(FAMILIES)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1000 + key]))
    return [generate_family_map(family, rng, shape) for _ in range(n)]


__all__ = ["FAMILIES", "GENERATORS", "generate_family_map", "generate_family_maps"]
