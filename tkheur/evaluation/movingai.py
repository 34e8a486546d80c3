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
    weight: float = 2.0,
    focal_w: float = 1.1,
):
    """Every method on ``per_map`` scenarios of each map, without corner cutting: (rows, one
    :class:`tkheur.evaluation.protocol.MapRow` per scenario and method with ``env`` the family and
    ``map`` ``<name>#<scenario index>``; mismatches, one line per scenario whose BD optimal cost
    differs from its file's length). ``weight`` and ``focal_w`` as in
    :func:`tkheur.evaluation.protocol.evaluate_maps`."""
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
        names = [f"{m.name}#{i}" for i in range(len(picked))]
        got = evaluate_maps(m.family, [m.free] * len(picked), names, methods, corner_cutting=False,
                            max_expansions=max_expansions, providers=providers, progress=False, weight=weight,
                            focal_w=focal_w, queries=[(sc.start, sc.goal) for sc in picked])  # fmt: skip
        for i, sc in enumerate(picked):  # each scenario's BD length against its file's
            opt = next(r.optimal_cost for r in got if r.map == names[i])
            if not math.isclose(opt, sc.optimal, rel_tol=LENGTH_TOLERANCE, abs_tol=LENGTH_TOLERANCE):
                mismatches.append(f"{m.family}/{m.name} scenario {i}: BD {opt:.4f}, file {sc.optimal:.4f}")
        rows += got
    return rows, mismatches


def movingai_text(free: np.ndarray) -> str:
    """A bool (H, W) grid as a Moving AI ``.map`` file ('.' free, '@' blocked)."""
    H, W = free.shape
    body = "\n".join("".join("." if v else "@" for v in row) for row in free)
    return f"type octile\nheight {H}\nwidth {W}\nmap\n{body}\n"


def scenario_text(map_name: str, shape, scenarios: Sequence[Scenario]) -> str:
    """Scenarios as a Moving AI ``.scen`` file (x the column, y the row)."""
    H, W = shape
    lines = ["version 1"]
    for s in scenarios:
        lines.append(
            f"{s.bucket}\t{map_name}\t{W}\t{H}\t{s.start[1]}\t{s.start[0]}\t{s.goal[1]}\t{s.goal[0]}\t{s.optimal:.8f}"
        )
    return "\n".join(lines) + "\n"


def draw_scenarios(free: np.ndarray, rng: np.random.Generator, n: int, min_length: float = 50.0) -> List[Scenario]:
    """``n`` random scenarios of a map whose free cells are one component: a goal and a start drawn
    uniformly among the free cells at least ``min_length`` away (fewer where none is), their octile
    length without corner cutting from the BD field; sorted by Moving AI's bucket (length // 4)."""
    from tkheur.grid.fields import cost_to_go

    cells = np.argwhere(free)
    out = []
    for _ in range(n):
        g = tuple(int(v) for v in cells[rng.integers(len(cells))])
        ctg = cost_to_go(free, g, corner_cutting=False)
        far = np.argwhere(np.isfinite(ctg) & (ctg >= min_length))
        if not len(far):
            continue
        s = tuple(int(v) for v in far[rng.integers(len(far))])
        out.append(Scenario(int(ctg[s] // 4), "", free.shape[1], free.shape[0], s, g, float(ctg[s])))
    return sorted(out, key=lambda s: s.optimal)


def write_generated_benchmark(root, families: Sequence[str], shape, maps: int, scenarios: int, seed: int) -> List[Path]:
    """Generated maps of ``families`` (map families, or the dataset's envs, square maps of their
    geometry scaled to the size) written as a Moving AI benchmark under ``root``:
    ``<family>/<family>-<seed>-<i>.map`` and its ``.map.scen`` (:func:`draw_scenarios`). Their seeds are
    offset from training's (which draws from ``seed`` 0 up), so a benchmark of seed >= 1000 holds maps
    no run trained on. Each file is written to a temporary name, then renamed."""
    from tkheur.core.files import atomic_write_text
    from tkheur.grid.families import generate_family_maps
    from tkheur.grid.generators import generate_maps
    from tkheur.grid.maps import ENVS

    written = []
    for fam in families:
        rng = np.random.default_rng(np.random.SeedSequence([seed, 7, len(written)]))
        if fam in ENVS:
            if shape[0] != shape[1]:
                raise FieldError("shape", f"the {fam} generator draws square maps, got {shape[0]}x{shape[1]}")
            drawn = generate_maps(fam, maps, seed=seed, size=shape[0])
        else:
            drawn = generate_family_maps(fam, maps, seed=seed, shape=shape)
        for i, free in enumerate(drawn):
            path = Path(root) / fam / f"{fam}-{seed}-{i}.map"
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(path, movingai_text(free))
            atomic_write_text(path.with_name(path.name + ".scen"),
                              scenario_text(path.name, free.shape, draw_scenarios(free, rng, scenarios)))  # fmt: skip
            written.append(path)
    return written


__all__ = [
    "LENGTH_TOLERANCE",
    "MovingAIMap",
    "draw_scenarios",
    "evaluate_movingai",
    "find_movingai",
    "movingai_text",
    "pick_scenarios",
    "scenario_text",
    "write_generated_benchmark",
]
