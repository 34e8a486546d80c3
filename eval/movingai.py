"""``python -m eval --movingai DIR``: the Moving AI benchmark, per family (tkheur.evaluation.movingai).

Methods: learned-greedy with ``--model PATH`` (else ``models/general.pt`` when it ships), and the
baselines euclid-greedy, octile-astar and optimal-greedy (exact BD + greedy); ``--methods`` picks
others. The CNN runs ``--cnn-backend`` (default eager: the maps come in many sizes, and a compiled
backend would compile once per size).
"""

import sys
from pathlib import Path

from eval.cli import UsageError, parse_list
from tkheur.core import runtime
from tkheur.core.files import absolute, atomic_write_json, check_writable
from tkheur.evaluation.movingai import LENGTH_TOLERANCE, evaluate_movingai, find_movingai
from tkheur.evaluation.protocol import METHODS, summarize

MOVINGAI_METHODS = ("learned-greedy", "euclid-greedy", "octile-astar", "optimal-greedy")


def learned_model(args):
    """The checkpoint learned methods use: the one ``--model`` names, else the shipped general model,
    else None."""
    if args.model:
        if len(args.model) > 1 or "=" in args.model[0].split("/")[0]:
            raise UsageError("--model: with --movingai, give one PATH (the maps belong to no environment)")
        return Path(absolute(args.model[0]))
    from tkheur.zoo.registry import general_path

    p = general_path(args.models_dir, args.model_size)
    return p if p.is_file() else None


def family_table(summary) -> str:
    """Per family and method: scenarios, mean and worst expansions, path / optimal, median time split."""
    from tkheur.evaluation.tables import fmt_grouped, markdown_table

    cols = ("family", "method", "scenarios", "mean expansions", "worst", "path / optimal", "features ms", "CNN ms")
    keys = (("search_cost_mean", 1), ("search_cost_max", 0), ("path_ratio_mean", 3), ("features_ms_median", 2),
            ("cnn_ms_median", 2), ("search_ms_median", 2), ("total_ms_median", 2))  # fmt: skip
    rows = [
        [s["env"], s["method"], f"{s['n_solved']}/{s['n_maps']}"] + [fmt_grouped(s[k], d) for k, d in keys]
        for s in summary
    ]
    return markdown_table(cols + ("search ms", "total ms"), rows)


def run(args) -> int:
    """The ``--movingai`` run of ``python -m eval``: read, check, evaluate, write, print."""
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    if args.limit is not None and args.limit < 1:
        raise UsageError(f"--limit: must be >= 1, got {args.limit}")
    if args.min_length < 0:
        raise UsageError(f"--min-length: must be >= 0, got {args.min_length}")
    names = parse_list(args.methods, list(METHODS), "--methods") if args.methods else list(MOVINGAI_METHODS)
    out = check_writable(args.out, "--out")
    maps = find_movingai(absolute(args.movingai))
    model = learned_model(args)
    learned = [n for n in names if METHODS[n].heuristic.startswith("learned")]
    per_target = [n for n in learned if METHODS[n].heuristic != "learned"]
    if per_target:
        raise UsageError(
            f"--methods: {', '.join(per_target)} pick a model per target of a known env; with --movingai "
            "the learned methods use the one model (learned-greedy, learned-wastar, learned-focal)"
        )
    if learned and model is None:
        say(f"eval: no --model and no shipped general model: {', '.join(learned)} left out")
        names, learned = [n for n in names if n not in learned], []
    runtime.init("cpu")
    providers = {}
    if learned:
        from tkheur.learning.heuristic import LearnedHeuristic

        h = LearnedHeuristic(model, device="cpu", backend=args.cnn_backend or "eager")
        providers = {"learned": h}
        say(f"eval: learned heuristic {model} (step {h.step}, trained on {h.env}, {h.target}), backend {h.backend}")
    methods = [METHODS[n] for n in names]
    rows, mismatches = evaluate_movingai(
        maps, methods, providers, args.limit or 20, args.min_length, args.max_expansions, say, args.weight, args.focal_w
    )
    summary = summarize(rows)
    protocol = dict(
        benchmark=str(absolute(args.movingai)),
        rules="Moving AI: 8-connected, diagonal sqrt(2), no corner cutting; scenario lengths as the check",
        scenarios_per_map=args.limit or 20,
        min_length=args.min_length,
        weight=args.weight,
        focal_w=args.focal_w,
        model=str(model) if providers else None,
        cnn_backend=providers["learned"].backend if providers else None,
        length_tolerance=LENGTH_TOLERANCE,
        length_mismatches=mismatches,
    )
    atomic_write_json(
        out, {"protocol": protocol, "results": summary, "maps": [{**r._asdict(), "total_ms": r.total_ms} for r in rows]}
    )
    print(family_table(summary))
    n = len({(r.env, r.map) for r in rows})
    print(
        f"{n} scenarios; BD lengths equal the scenario files' on {n - len(mismatches)} of {n}; results written to {out}"
    )
    for line in mismatches[:10]:
        print(f"length mismatch: {line}", file=sys.stderr)
    return 1 if mismatches else 0


def main(argv=None) -> int:
    """``python -m eval.movingai --write DIR``: write generated family maps as a Moving AI benchmark,
    for ``python -m eval --movingai DIR``."""
    import argparse

    from tkheur.evaluation.movingai import write_generated_benchmark
    from tkheur.grid.maps import ENVS, FAMILIES

    p = argparse.ArgumentParser(prog="python -m eval.movingai", description=main.__doc__)
    p.add_argument("--write", required=True, metavar="DIR", help="the benchmark folder (<family>/<name>.map)")
    p.add_argument(
        "--families",
        default=",".join(FAMILIES),
        help="comma-separated families, or envs of the dataset (square maps; default: the five families)",
    )
    p.add_argument("--size", default="512", metavar="N|HxW", help="map size (default 512)")
    p.add_argument("--maps", type=int, default=2, help="maps per family (default 2)")
    p.add_argument("--scenarios", type=int, default=20, help="scenarios per map (default 20)")
    p.add_argument("--seed", type=int, default=1000, help="seed (default 1000; training draws from 0 up)")
    args = p.parse_args(argv)
    fams = parse_list(args.families, FAMILIES + ENVS, "--families")
    try:
        shape = tuple(int(v) for v in args.size.lower().split("x"))
        shape = shape * 2 if len(shape) == 1 else shape
    except ValueError:
        raise UsageError(f"--size: expected N or HxW, got {args.size!r}") from None
    if len(shape) != 2 or min(shape) < 16:
        raise UsageError(f"--size: each side must be at least 16, got {args.size!r}")
    for name in ("maps", "scenarios"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name}: must be >= 1, got {getattr(args, name)}")
    runtime.init("cpu")
    files = write_generated_benchmark(absolute(args.write), fams, shape, args.maps, args.scenarios, args.seed)
    print(f"wrote {len(files)} maps ({shape[0]}x{shape[1]}, seed {args.seed}) under {absolute(args.write)}")
    return 0


if __name__ == "__main__":
    from eval.cli import run_cli

    sys.exit(run_cli(main, "eval.movingai"))
