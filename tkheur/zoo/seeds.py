"""Seeds of one recipe, side by side: each run's pick read on the selection split and on the
validation split, the spread over seeds, and the seed to ship, chosen on selection alone.

A recipe is a run's config less its seed and its output folder (:data:`NOT_RECIPE`). Runs of one
recipe differ only in their seed, so the spread of their figures is what the recipe gives, not what
a pick among runs gives. Each run's checkpoint is its ``best.pt``, picked by the run on the
selection split (``--selection true``); the validation split is read once per seed, for the report.
"""

import math
import statistics
from pathlib import Path
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from tkheur.core.errors import FieldError
from tkheur.evaluation.protocol import METHODS, MapRow, Method, evaluate_maps
from tkheur.grid.maps import dataset_files, load_map
from tkheur.learning.checkpoint import load_checkpoint

NOT_RECIPE = ("seed", "out", "threads", "device", "data_dir")  # what may differ between seeds of one recipe
SPLITS = ("selection", "validation")


class SeedRun(NamedTuple):
    """One run of a recipe: its folder, its seed, env, target, the checkpoint it picked and its recipe."""

    run: Path
    seed: int
    env: str
    target: str
    step: int  # the picked checkpoint's step
    checkpoint: Path
    recipe: Optional[dict] = None  # its config less NOT_RECIPE (recipe_of), read with it


class SeedFigures(NamedTuple):
    """One seed's pick on one split: mean search cost over optimal-greedy's, and the per-map tail."""

    maps: int
    ratio: float  # mean learned-greedy search cost / mean optimal-greedy search cost
    median: float  # per-map ratios (learned / optimal-greedy on the same map)
    p90: float
    worst: float
    worst_map: str


class Spread(NamedTuple):
    """Mean and sample standard deviation over seeds (sd nan for one seed)."""

    mean: float
    sd: float
    n: int


def recipe_of(cfg: dict) -> dict:
    """A run's recipe: its config less what may differ between seeds (:data:`NOT_RECIPE`)."""
    return {k: v for k, v in cfg.items() if k not in NOT_RECIPE}


def _differs(a: dict, b: dict) -> str:
    return ", ".join(sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k)))


def read_runs(runs: Sequence, against: Optional[Tuple[str, dict]] = None) -> List[SeedRun]:
    """The runs of one recipe, each with its ``best.pt``; :class:`FieldError` (naming the run) when a
    run has no pick, picked on validation, or differs from the first run (or from ``against``'s
    recipe, ``(where it is from, recipe)``) in more than its seed."""
    out, first = [], against
    for run in map(Path, runs):
        ckpt_path = run / "best.pt"
        if not ckpt_path.is_file():
            raise FieldError(None, f"{run}: no best.pt (a run folder of python -m train, after its first validation)")
        ckpt = load_checkpoint(ckpt_path)
        cfg = ckpt["config"]
        if not cfg.get("selection", False):
            raise FieldError("selection", f"false in {run}: it picked on the validation split; seeds pick on selection")
        recipe = recipe_of(cfg)
        if first is None:
            first = (run, recipe)
        elif recipe != first[1]:
            raise FieldError(None, f"{run}: not the recipe of {first[0]} (differs in {_differs(recipe, first[1])})")
        out.append(SeedRun(run, int(cfg["seed"]), cfg["env"], cfg["target"], int(ckpt["step"]), ckpt_path, recipe))
    seeds = [r.seed for r in out]
    if len(set(seeds)) != len(seeds):
        raise FieldError(None, f"runs: seed repeated ({', '.join(map(str, seeds))}); each run must be its own seed")
    return out


def figures(rows: Sequence[MapRow], method: str, against: str = "optimal-greedy") -> SeedFigures:
    """``method``'s figures over the maps that both it and ``against`` solved."""
    by: Dict[str, Dict[str, MapRow]] = {}
    for r in rows:
        if r.solvable and r.found:
            by.setdefault(r.map, {})[r.method] = r
    pairs = [(name, v[method].expanded, v[against].expanded) for name, v in by.items() if method in v and against in v]
    if not pairs:
        return SeedFigures(0, math.nan, math.nan, math.nan, math.nan, "")
    names = [n for n, _, _ in pairs]
    cost = np.array([a for _, a, _ in pairs], float)
    base = np.array([b for _, _, b in pairs], float)
    per_map = cost / np.maximum(base, 1)
    k = int(np.argmax(per_map))
    return SeedFigures(
        len(pairs),
        float(cost.mean() / base.mean()),
        float(np.median(per_map)),
        float(np.percentile(per_map, 90)),
        float(per_map[k]),
        names[k],
    )


def evaluate_seed(
    run: SeedRun, root, splits=SPLITS, limit: Optional[int] = None, backend: str = "auto"
) -> Dict[str, SeedFigures]:
    """{split: figures} of optimal-greedy and learned-greedy with ``run``'s pick on the first ``limit``
    maps (None: all) of each of ``splits`` of its env, under the protocol's query; the model is built
    (and compiled) once for every split."""
    from tkheur.learning.heuristic import LearnedHeuristic

    providers = {"seed": LearnedHeuristic(run.checkpoint, backend=backend)}
    methods = [METHODS["optimal-greedy"], Method("seed", "greedy", "seed")]
    out = {}
    for split in splits:
        files = dataset_files(root, run.env, split)[:limit]
        maps = [load_map(f) for f in files]
        rows = evaluate_maps(run.env, maps, [f.name for f in files], methods, providers=providers, progress=False)
        out[split] = figures(rows, "seed")
    return out


def spread(values: Sequence[float]) -> Spread:
    """Mean and sample sd of ``values``."""
    vs = [float(v) for v in values]
    return Spread(statistics.fmean(vs), statistics.stdev(vs) if len(vs) > 1 else math.nan, len(vs))


def format_spread(sp: Spread) -> str:
    """``mean ± sd`` to 3 decimals; the mean alone for one seed."""
    return f"{sp.mean:.3f} ± {sp.sd:.3f}" if sp.n > 1 else f"{sp.mean:.3f}"


def ship_choice(runs: Sequence[SeedRun], on_selection: Sequence[SeedFigures]) -> int:
    """The index of the seed to ship: the lowest selection ratio (the earliest run of equal ones)."""
    return min(range(len(runs)), key=lambda i: (on_selection[i].ratio, i))


def format_seeds(runs: Sequence[SeedRun], table: Dict[str, List[SeedFigures]]) -> str:
    """A Markdown table, one line per seed (both splits, the validation tail), then the spread over
    seeds on each split and the seed that ships."""
    sel, val = table["selection"], table["validation"]
    lines = [
        "| run | seed | step | selection / optimal-greedy | validation / optimal-greedy | median | p90 | worst map |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r, s, v in zip(runs, sel, val):
        lines.append(
            f"| {r.run.name} | {r.seed} | {r.step} | {s.ratio:.3f} | {v.ratio:.3f} | {v.median:.3f} | {v.p90:.3f} "
            f"| {v.worst:.3f} ({v.worst_map}) |"
        )
    lines.append("")
    for split, figs in (("selection", sel), ("validation", val)):
        sp = spread([f.ratio for f in figs])
        worst = spread([f.worst for f in figs])
        over = format_spread(sp) + (f" over {sp.n} seeds" if sp.n > 1 else " (one seed)")
        tail = format_spread(worst)
        lines.append(f"{split} ({figs[0].maps} maps): {over}; worst map {tail}")
    k = ship_choice(runs, sel)
    lines.append(
        f"ships: seed {runs[k].seed} ({runs[k].run.name}), lowest on selection ({sel[k].ratio:.3f}); "
        f"its validation figure {val[k].ratio:.3f}"
    )
    return "\n".join(lines)


def seeds_record(
    runs: Sequence[SeedRun], table: Dict[str, List[SeedFigures]], command: str, limit: Optional[int]
) -> dict:
    """The figures file of one recipe's seeds (``python -m train.seeds --out``): its env and target,
    the command that read it, the recipe (the first run's), the maps (``limit``: the first of each split, None for
    all), every run, each split's figures per seed, and the seed that ships."""
    return {
        "env": runs[0].env,
        "target": runs[0].target,
        "command": command,
        "recipe": runs[0].recipe,
        "limit": limit,
        "runs": [_run_entry(r) for r in runs],
        **{split: [f._asdict() for f in figs] for split, figs in table.items()},
        "ships": runs[ship_choice(runs, table["selection"])].seed,
    }


def _run_entry(r: SeedRun) -> dict:
    """One run of a record: its fields as JSON, less the recipe (the record keeps it once)."""
    entry = {k: v for k, v in r._asdict().items() if k != "recipe"}
    return {**entry, "run": str(r.run), "checkpoint": str(r.checkpoint)}


def record_runs(record: dict) -> Tuple[List[SeedRun], Dict[str, List[SeedFigures]]]:
    """A seeds record's runs and figures, as :func:`read_runs` and :func:`evaluate_seed` gave them."""
    runs = [SeedRun(Path(r["run"]), int(r["seed"]), r["env"], r["target"], int(r["step"]), Path(r["checkpoint"]),
                    record.get("recipe")) for r in record["runs"]]  # fmt: skip
    return runs, {split: [SeedFigures(**f) for f in record[split]] for split in SPLITS}


def record_recipe(record: dict, where: str) -> Tuple[str, dict]:
    """``(where, recipe)`` of a seeds record read from ``where``, for :func:`read_runs`'s ``against``;
    :class:`FieldError` when the record predates kept recipes (its seeds must all be read again)."""
    if "recipe" not in record:
        raise FieldError(
            None, f"{where}: a record without its recipe (written before records kept it); read every seed again"
        )
    return where, record["recipe"]


def check_addable(record: dict, runs: Sequence[SeedRun], limit: Optional[int]) -> None:
    """:class:`FieldError` unless ``runs`` can join ``record`` (:func:`add_to_record`): new seeds, read
    on the record's maps (``limit``, the first maps of each split or None for all). Their recipe is
    :func:`read_runs`'s check against :func:`record_recipe`."""
    have = {int(r["seed"]) for r in record["runs"]}
    again = sorted(r.seed for r in runs if r.seed in have)
    if again:
        raise FieldError(
            None, f"runs: seed {', '.join(map(str, again))} already in the record; each run must be its own seed"
        )
    if record.get("limit") != limit:
        raise FieldError("limit", f"{limit} here, {record.get('limit')} in the record: read the new seeds on the "
                         "record's maps")  # fmt: skip


def add_to_record(
    record: dict, runs: Sequence[SeedRun], table: Dict[str, List[SeedFigures]], command: str, limit: Optional[int]
) -> dict:
    """``record`` with the seeds ``runs`` (read by ``command`` on the first ``limit`` maps, checked by
    :func:`check_addable`) added: each split's figures per seed, the spread over all of them and the
    seed that ships, chosen again on selection over all. The record's command becomes the chain of
    both."""
    check_addable(record, runs, limit)
    old_runs, old_table = record_runs(record)
    all_runs = [*old_runs, *runs]
    all_table = {split: [*old_table[split], *table[split]] for split in SPLITS}
    return seeds_record(all_runs, all_table, f"{record['command']} && {command}", limit)


def format_records(records: Sequence[dict]) -> Optional[str]:
    """A Markdown table of seeds records (:func:`seeds_record`), one line per (env, target): how many
    seeds, mean ± sd of the ratio to optimal-greedy on selection and on validation, the worst
    validation map's ratio (mean ± sd), and the shipped seed with both its figures. None when empty."""
    if not records:
        return None
    lines = [
        "| env | target | seeds | selection / optimal-greedy | validation / optimal-greedy | worst validation map "
        "| ships | its selection | its validation |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        sel, val = r["selection"], r["validation"]
        k = [run["seed"] for run in r["runs"]].index(r["ships"])
        over = lambda figs, key: format_spread(spread([f[key] for f in figs]))  # noqa: E731
        lines.append(
            f"| {r['env']} | {r['target']} | {len(r['runs'])} | {over(sel, 'ratio')} "
            f"| {over(val, 'ratio')} | {over(val, 'worst')}x "
            f"| seed {r['ships']} | {sel[k]['ratio']:.3f} | {val[k]['ratio']:.3f} |"
        )
    return "\n".join(lines)
