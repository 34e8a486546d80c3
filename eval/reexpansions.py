"""The ``python -m eval.reexpansions`` command: how much of a method's search cost is re-expansion.

    python -m eval.reexpansions --env multiple_bugtraps --method learned-sparse-greedy [--top 10]

Algorithm 1 re-opens a closed vertex when it finds a cheaper way to it, and the search cost counts
every closing (docs/protocol.md). This command runs one method on the maps of one env, as
``python -m eval`` does (the same query, models and search), records each search's expansion
order, and prints per map the search cost, the distinct vertices it closed and the share of
closings that were re-expansions: the ``--top`` costliest maps, then the whole split's figures. A
heavy tail made of re-expansions is a heuristic that sends greedy into a region first by a long way
round, so that every shorter way in found later re-opens and re-expands it.
"""

import argparse
import sys
from pathlib import Path
from typing import List, NamedTuple, Sequence

import numpy as np

from eval.cli import UsageError, run_cli
from tkheur.core import runtime
from tkheur.core.files import absolute
from tkheur.evaluation.protocol import METHODS, evaluate_maps
from tkheur.grid.generators import generate_maps
from tkheur.grid.maps import ENVS, data_dir, dataset_files, load_map

TRACE_LIMIT = 4_000_000  # expansions recorded per search (16 MB); a search beyond it reports a lower bound


class Reexpansions(NamedTuple):
    """One map's search: ``expanded`` closings, ``distinct`` vertices among them (a lower bound
    when ``traced`` < ``expanded``), and the share of closings that re-closed a vertex."""

    map: str
    found: bool
    expanded: int
    distinct: int
    traced: int

    @property
    def share(self) -> float:
        return 1.0 - self.distinct / self.expanded if self.expanded else 0.0


def distinct_vertices(order: np.ndarray) -> int:
    """The number of distinct cells in an expansion order (K, 2)."""
    return int(len(np.unique(np.asarray(order).reshape(-1, 2), axis=0)))


def count_reexpansions(
    env: str,
    maps: Sequence[np.ndarray],
    names: Sequence[str],
    method,
    providers=None,
    max_expansions=None,
    trace_limit: int = TRACE_LIMIT,
    progress: bool = True,
) -> List[Reexpansions]:
    """Run ``method`` on every solvable map (as :func:`tkheur.evaluation.protocol.evaluate_maps`) and count
    each search's distinct closed vertices from its expansion order."""
    out: List[Reexpansions] = []

    def on_map(o):
        res = o.results.get(method.name)
        if res is None:  # unsolvable: not searched
            return
        order = o.orders[method.name]
        out.append(Reexpansions(o.name, bool(res.found), int(res.expanded), distinct_vertices(order), len(order)))

    evaluate_maps(
        env,
        maps,
        names,
        [method],
        max_expansions=max_expansions,
        providers=providers,
        progress=progress,
        trace_limit=trace_limit,
        on_map=on_map,
    )
    return out


def format_report(rows: Sequence[Reexpansions], top: int) -> str:
    """The ``top`` costliest maps as a Markdown table, then the figures over every map."""
    if not rows:
        return "no solvable maps"
    ranked = sorted(rows, key=lambda r: -r.expanded)
    lines = ["| map | search cost | distinct vertices | re-expansions |", "|---|---|---|---|"]
    for r in ranked[:top]:
        bound = "" if r.traced >= r.expanded else " (at least)"
        lines.append(f"| {r.map} | {r.expanded:,} | {r.distinct:,}{bound} | {100 * r.share:.1f}% |")
    total = sum(r.expanded for r in rows)
    distinct = sum(r.distinct for r in rows)
    held = sum(r.expanded for r in ranked[:top])
    n = len(rows)
    lines.append("")
    lines.append(
        f"{n} maps: mean search cost {total / n:,.1f}, mean distinct vertices {distinct / n:,.1f}; "
        f"re-expansions are {100 * (1 - distinct / total) if total else 0.0:.1f}% of all closings; "
        f"the {min(top, n)} costliest maps hold {100 * held / total if total else 0.0:.1f}% of them"
    )
    failed = [r.map for r in rows if not r.found]
    if failed:
        lines.append(f"not found (capped by --max-expansions): {', '.join(failed)}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m eval.reexpansions", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--env", required=True, help=f"one environment, from {', '.join(ENVS)}")
    p.add_argument("--method", default="learned-greedy", help="a method of python -m eval (default learned-greedy)")
    p.add_argument("--model", metavar="PATH", help="checkpoint for a learned method (default: the shipped model)")
    p.add_argument("--models-dir", help="shipped models (default: $TKHEUR_MODELS or models/)")
    p.add_argument("--data-dir", help="dataset folder (default: $TKHEUR_DATA; none: generated maps)")
    p.add_argument("--split", default="validation", help="dataset split (default validation)")
    p.add_argument("--maps", help="comma list of map files of the split, e.g. 813.png,855.png (default: all)")
    p.add_argument("--limit", type=int, help="only the first N maps")
    p.add_argument("--generated", type=int, default=20, help="generated maps when no dataset is given (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the generated maps (default 0)")
    p.add_argument("--top", type=int, default=10, help="costliest maps to list (default 10)")
    p.add_argument("--max-expansions", type=int, help="cap on expansions per search")
    p.add_argument("--cnn-backend", default="eager", help="how the CNN runs (default eager; see python -m eval --help)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    args = p.parse_args(argv)
    if args.env not in ENVS:
        raise UsageError(f"--env: unknown environment {args.env!r}; choose from {', '.join(ENVS)}")
    if args.method not in METHODS:
        raise UsageError(f"--method: unknown method {args.method!r}; choose from {', '.join(METHODS)}")
    for flag, v, least in (
        ("--limit", args.limit, 1),
        ("--generated", args.generated, 1),
        ("--top", args.top, 1),
        ("--max-expansions", args.max_expansions, 1),
    ):
        if v is not None and v < least:
            raise UsageError(f"{flag}: must be >= {least}, got {v}")
    from tkheur.learning.heuristic import BACKENDS

    if args.cnn_backend not in BACKENDS:
        raise UsageError(f"--cnn-backend: unknown backend {args.cnn_backend!r}; choose from {', '.join(BACKENDS)}")
    model = absolute(args.model)
    if model and not Path(model).is_file():
        raise UsageError(f"--model: {model} is not a file")
    method = METHODS[args.method]
    root = data_dir(absolute(args.data_dir))
    if root is None:
        if args.maps:
            raise UsageError("--maps: names maps of a dataset; give --data-dir or set $TKHEUR_DATA")
        maps = generate_maps(args.env, args.generated, seed=args.seed)
        names = [f"generated-{i}" for i in range(len(maps))]
    else:
        files = dataset_files(root, args.env, args.split)
        if args.maps:
            want = [m for m in args.maps.split(",") if m]
            by_name = {f.name: f for f in files}
            missing = [m for m in want if m not in by_name]
            if missing:
                raise UsageError(f"--maps: {', '.join(missing)} not in {root / args.env / args.split}")
            files = [by_name[m] for m in want]
        maps, names = [load_map(f) for f in files], [f.name for f in files]
    if args.limit:
        maps, names = maps[: args.limit], names[: args.limit]
    runtime.init("cpu")
    providers, label = {}, method.name
    if method.heuristic.startswith("learned"):  # the models python -m eval would use, found as it finds them
        from tkheur.zoo.registry import resolve_models

        found = resolve_models(
            [args.env],
            {method.name: method.heuristic},
            [model] if model else [],
            absolute(args.models_dir),
            "cpu",
            args.cnn_backend,
            say=lambda *a: None,
        )
        providers = found.providers.get(args.env, {})
        if method.heuristic not in providers:
            raise UsageError(f"--model: no model for {method.name} on {args.env}; pass --model PATH")
        label = f"{method.name} ({providers[method.heuristic].path})"
    rows = count_reexpansions(args.env, maps, names, method, providers, args.max_expansions, progress=not args.quiet)
    print(f"{args.env}, {label}, {'generated maps' if root is None else args.split}:")
    print(format_report(rows, args.top))
    return 0


__all__ = ["Reexpansions", "distinct_vertices", "count_reexpansions", "format_report", "TRACE_LIMIT"]


if __name__ == "__main__":
    sys.exit(run_cli(main, "eval.reexpansions"))
