"""Seeded procedural generators for the 8 environment types of the Bhardwaj et al. dataset.

Each generator draws a 201x201 bool map (True = free) whose layout follows what the real train
split shows (measured on it; the geometry constants below are in cells of a 201x201 map and scale
with ``size``):

- shifting_gaps: one 41-cell-wide vertical wall (cols 80-120) with a 19-cell gap, uniform in rows 11-171.
- alternating_gaps: the same wall, the gap either near the top (rows 11-50, 30%) or the bottom (140-171).
- single_bugtrap: one C-shaped trap, 76-86 cells outside, walls 11 thick, random opening and place.
- multiple_bugtraps: three C-shaped traps, 45-100 cells outside, walls 6 thick, across the middle band.
- forest: two fixed 11x71 bars (rows 40-50 left edge, rows 140-150 right edge) and clustered 21x21 squares.
- bugtrap_forest: one large C trap (walls 11 thick) and about 8 scattered 21x21 squares.
- gaps_and_forest: two 31-wide vertical walls (cols 45-75, 125-155) with a 19-cell gap each, plus squares.
- mazes: two full-height walls (cols 65-69, 131-135) with a 19-cell door each; a wall from the left
  edge above the left door and one to the right edge below the right door close the (0,0) and
  (H-1,W-1) corners into rooms; one more segment between the walls beside each door.

Everything except gaps_and_forest and mazes is redrawn until (0, 0) and (H-1, W-1) are connected,
as every real map of those types is; gaps_and_forest keeps its unsolvable draws (about one in ten of
the real ones is unsolvable); mazes are redrawn until the mirrored query (H-1, 0) -> (0, W-1) of the
protocol is connected (it is on every real one), and (0, 0) is never connected to (H-1, W-1).
"""

from typing import Callable, Dict, List

import numpy as np

from tkheur.grid.maps import ENVS

REF = 201  # the size the geometry constants are measured on


class _Canvas:
    def __init__(self, size: int):
        self.size = size
        self.s = size / REF
        self.occ = np.zeros((size, size), bool)

    def px(self, x: float) -> int:
        return int(round(x * self.s))

    def rect(self, r0, r1, c0, c1):
        """Block rows [r0, r1) and cols [c0, c1), in 201-grid units, clipped to the map."""
        n = self.size
        a, b = max(0, self.px(r0)), min(n, self.px(r1))
        c, d = max(0, self.px(c0)), min(n, self.px(c1))
        if a < b and c < d:
            self.occ[a:b, c:d] = True

    def free(self) -> np.ndarray:
        return ~self.occ


def _wall_with_gap(cv: _Canvas, c0, c1, gap_start, gap_len=19):
    cv.rect(0, gap_start, c0, c1)
    cv.rect(gap_start + gap_len, REF, c0, c1)


def _bugtrap(cv: _Canvas, r, c, length, width, t, opening):
    """A C-shaped trap with outer box rows [r, r+length) x cols [c, c+width), open on one side."""
    r1, c1 = r + length, c + width
    sides = {
        "top": (r, r + t, c, c1),
        "bottom": (r1 - t, r1, c, c1),
        "left": (r, r1, c, c + t),
        "right": (r, r1, c1 - t, c1),
    }
    for name, box in sides.items():
        if name != opening:
            cv.rect(*box)


def _squares(cv: _Canvas, rng, n, side=21, clusters=None):
    centers = []
    if clusters:
        for _ in range(clusters):
            centers.append(rng.uniform(10, REF - 10, size=2))
    for i in range(n):
        if clusters:
            cr, cc = centers[i % clusters] + rng.uniform(-18, 18, size=2)
        else:
            cr, cc = rng.uniform(0, REF, size=2)
        r0, c0 = cr - side / 2, cc - side / 2
        cv.rect(r0, r0 + side, c0, c0 + side)


def _shifting_gaps(rng, size):
    cv = _Canvas(size)
    _wall_with_gap(cv, 80, 121, int(rng.integers(11, 172)))
    return cv.free()


def _alternating_gaps(rng, size):
    cv = _Canvas(size)
    start = int(rng.integers(11, 51)) if rng.random() < 0.3 else int(rng.integers(140, 172))
    _wall_with_gap(cv, 80, 121, start)
    return cv.free()


def _random_trap(rng, cv, length, width, t, r_range, c_range):
    opening = ("top", "bottom", "left", "right")[int(rng.integers(4))]
    if opening in ("left", "right"):
        length, width = width, length  # the open side is the long side's neighbour
    r = rng.uniform(*r_range) - length / 2
    c = rng.uniform(*c_range) - width / 2
    _bugtrap(cv, r, c, length, width, t, opening)


def _single_bugtrap(rng, size):
    cv = _Canvas(size)
    _random_trap(rng, cv, float(rng.uniform(76, 87)), 76.0, 11, (40, 161), (38, 163))
    return cv.free()


def _multiple_bugtraps(rng, size):
    cv = _Canvas(size)
    thirds = rng.permutation(3)
    for k in range(3):
        length = float(rng.uniform(45, 100))
        width = float(rng.uniform(45, 77))
        lo = thirds[k] * REF / 3
        _random_trap(rng, cv, length, width, 6, (80, 130), (lo + 25, lo + REF / 3 - 25))
    return cv.free()


def _forest(rng, size):
    cv = _Canvas(size)
    cv.rect(40, 51, 0, 71)
    cv.rect(140, 151, 130, REF)
    _squares(cv, rng, int(rng.integers(12, 19)), clusters=int(rng.integers(4, 7)))
    return cv.free()


def _bugtrap_forest(rng, size):
    cv = _Canvas(size)
    _random_trap(rng, cv, float(rng.uniform(100, 126)), float(rng.uniform(65, 81)), 11, (80, 121), (80, 121))
    _squares(cv, rng, int(rng.integers(5, 12)))
    return cv.free()


def _gaps_and_forest(rng, size):
    cv = _Canvas(size)
    _wall_with_gap(cv, 45, 76, int(rng.integers(11, 172)))
    _wall_with_gap(cv, 125, 156, int(rng.integers(11, 172)))
    _squares(cv, rng, int(rng.integers(7, 13)))
    return cv.free()


def _mazes(rng, size):
    cv = _Canvas(size)
    t, door = 5, 19
    left, right = 65, 131  # the two full-height walls, t thick, one door each
    d1 = int(rng.integers(10, 172))  # left wall's door rows [d1, d1 + door)
    d2 = int(rng.integers(10, 172))
    _wall_with_gap(cv, left, left + t, d1, door)
    _wall_with_gap(cv, right, right + t, d2, door)
    cv.rect(d1 - t, d1, 0, left + t)  # closes the top-left room above the left door
    cv.rect(d2 + door, d2 + door + t, right, REF)  # closes the bottom-right room below the right door
    for d in (d1, d2):  # a segment between the walls, just above or just below each door
        r = d - t if rng.random() < 0.5 else d + door
        cv.rect(r, r + t, left, right + t)
    return cv.free()


GENERATORS: Dict[str, Callable] = {
    "alternating_gaps": _alternating_gaps,
    "bugtrap_forest": _bugtrap_forest,
    "forest": _forest,
    "gaps_and_forest": _gaps_and_forest,
    "mazes": _mazes,
    "multiple_bugtraps": _multiple_bugtraps,
    "shifting_gaps": _shifting_gaps,
    "single_bugtrap": _single_bugtrap,
}


def corner_connected(free: np.ndarray) -> bool:
    """True iff (0, 0) and (H-1, W-1) are free and 8-connected through free cells."""
    from scipy.ndimage import label

    if not (free[0, 0] and free[-1, -1]):
        return False
    lab, _ = label(free, structure=np.ones((3, 3)))
    return bool(lab[0, 0] == lab[-1, -1])


def generate_map(env: str, rng: np.random.Generator, size: int = REF) -> np.ndarray:
    """Draw one bool (size, size) map of type ``env`` from ``rng``."""
    if env not in GENERATORS:
        raise ValueError(f"env: unknown environment {env!r}; choose from {', '.join(ENVS)}")
    if size < 16:
        raise ValueError(f"size: must be at least 16, got {size}")
    gen = GENERATORS[env]
    for _ in range(1000):
        m = gen(rng, size)
        if env == "gaps_and_forest" or corner_connected(m[::-1] if env == "mazes" else m):
            return m
    return m


def generate_maps(env: str, n: int, seed: int = 0, size: int = REF) -> List[np.ndarray]:
    """``n`` maps of type ``env``; the same (env, n, seed, size) always gives the same maps."""
    ss = np.random.SeedSequence([seed, ENVS.index(env) if env in ENVS else 0])
    rng = np.random.default_rng(ss)
    return [generate_map(env, rng, size) for _ in range(n)]
