"""The Moving AI benchmark: maps of families the model never trained on, under Moving AI's rules.

folder of ``<family>/<name>.map`` + ``.map.scen`` -> scenarios (start, goal, optimal length) ->
every method on each scenario (8-connected, diagonal sqrt(2), no corner cutting) -> rows per family.

The scenario files' optimal lengths are the check on the planning core: the BD cost-to-go of every
scenario that runs is compared with its length (``length_mismatches``).
"""

import math
from pathlib import Path
from typing import Dict, List, NamedTuple, Sequence

import numpy as np

from tkheur.core.errors import FieldError
from tkheur.evaluation.protocol import MapRow, Method, evaluate_maps
from tkheur.grid.maps import Scenario, read_movingai_map, read_movingai_scen

LENGTH_TOLERANCE = 1e-3
"""Relative tolerance of the length check (the BD sweep sums in float32)."""


class MovingAIMap(NamedTuple):
    """One benchmark map: its family (its folder), name, bool (H, W) grid and scenarios."""

    family: str
    name: str
    free: np.ndarray
    scenarios: List[Scenario]


def find_movingai(root) -> List[MovingAIMap]:
    """The maps under ``root``: ``root/<family>/<name>.map`` with ``<name>.map.scen`` beside, and maps
    directly in ``root`` (their family is the folder's name). FieldError ``movingai`` when there is none."""
    root = Path(root)
    if not root.is_dir():
        raise FieldError("movingai", f"{root} is not a folder")
    files = sorted(root.glob("*.map")) + sorted(root.glob("*/*.map"))
    out = []
    for f in files:
        scen = f.with_name(f.name + ".scen")
        if not scen.is_file():
            raise FieldError("movingai", f"{f} has no scenario file {scen.name} beside it")
        free = read_movingai_map(f)
        out.append(MovingAIMap(f.parent.name, f.stem, free, read_movingai_scen(scen)))
    if not out:
        raise FieldError("movingai", f"no .map files in {root} or its subfolders (<family>/<name>.map)")
    return out


def pick_scenarios(scenarios: Sequence[Scenario], n: int, min_length: float = 0.0) -> List[Scenario]:
    """``n`` scenarios of optimal length at least ``min_length``, spread evenly over the file's order
    (Moving AI files list them by bucket, shortest first), so every length band is represented."""
    long = [s for s in scenarios if s.optimal >= min_length]
    if len(long) <= n:
        return list(long)
    at = np.linspace(0, len(long) - 1, n).round().astype(int)
    return [long[i] for i in at]


def evaluate_movingai(
    maps: Sequence[MovingAIMap],
    methods: Sequence[Method],
    providers: Dict[str, object],
    per_map: int = 20,
    min_length: float = 50.0,
    max_expansions=None,
    say=lambda msg: None,
):
    """Every method on ``per_map`` scenarios of each map, without corner cutting: (rows, one
    :class:`tkheur.evaluation.protocol.MapRow` per scenario and method with ``env`` the family and
    ``map`` ``<name>#<scenario index>``; mismatches, one line per scenario whose BD optimal cost
    differs from its file's length)."""
    rows: List[MapRow] = []
    mismatches: List[str] = []
    for k, m in enumerate(maps):
        picked = pick_scenarios(m.scenarios, per_map, min_length)
        say(
            f"movingai: {m.family}/{m.name} ({m.free.shape[0]}x{m.free.shape[1]}), {len(picked)} scenarios "
            f"({k + 1}/{len(maps)})"
        )
        for i, sc in enumerate(picked):
            if sc.height != m.free.shape[0] or sc.width != m.free.shape[1]:
                raise FieldError("movingai", f"{m.name}: scenario {i} is for a {sc.width}x{sc.height} map")
            got = evaluate_maps(m.family, [m.free], [f"{m.name}#{i}"], methods, sc.start, sc.goal, False,
                                max_expansions, providers, progress=False)  # fmt: skip
            opt = got[0].optimal_cost
            if not math.isclose(opt, sc.optimal, rel_tol=LENGTH_TOLERANCE, abs_tol=LENGTH_TOLERANCE):
                mismatches.append(f"{m.family}/{m.name} scenario {i}: BD {opt:.4f}, file {sc.optimal:.4f}")
            rows += got
    return rows, mismatches


__all__ = ["LENGTH_TOLERANCE", "MovingAIMap", "evaluate_movingai", "find_movingai", "pick_scenarios"]
