"""The ``python -m eval`` command (the module ``eval/__main__.py`` is a thin wrapper over this)."""

import argparse
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

import tkheur
from eval import cli
from eval.cli import UsageError, parse_cell, parse_list
from tkheur.core import recording, runtime
from tkheur.core.files import absolute, atomic_write_json, check_writable
from tkheur.evaluation.protocol import DEFAULT_METHODS, METHODS, evaluate_maps, summarize
from tkheur.evaluation.tables import format_table, format_timing
from tkheur.grid.generators import generate_maps
from tkheur.grid.maps import ENVS, SPLITS, data_dir, dataset_files, load_map
from tkheur.zoo.registry import MODEL_SIZES, resolve_models


def add_model_args(p: argparse.ArgumentParser) -> None:
    """The search cap and the learned heuristics' flags: which models, where, and how the CNN runs."""
    p.add_argument("--max-expansions", type=int, help="cap on expansions per search; a capped search counts as failed")
    p.add_argument(
        "--model",
        action="append",
        default=[],
        metavar="[ENV=]PATH",
        help="checkpoint for learned-greedy; repeat for several envs. A bare PATH serves the env in its "
        "config (or every env when it is the only one given)",
    )
    p.add_argument(
        "--models-dir", help="shipped models used when no --model is given (default: $TKHEUR_MODELS or models/)"
    )
    p.add_argument(
        "--sail-model",
        action="append",
        default=[],
        metavar="PATH",
        help="a SaIL checkpoint for sail-greedy (python -m train --method sail), serving the env it was "
        "trained on; repeat for several (default: the shipped models/<env>-sail.pt)",
    )
    p.add_argument(
        "--model-size",
        choices=MODEL_SIZES,
        default="paper",
        help="with shipped models: the paper's network (default) or a student, <env>-<target>-small.pt (a "
        "quarter of the FLOPs) or <env>-<target>-fast.pt (4x4 blocks folded into channels); the paper's "
        "network serves where no student ships",
    )
    p.add_argument(
        "--cnn-backend",
        default=None,
        metavar="NAME",
        help="how the CNN runs: auto (default: each shipped model's recorded choice, the fastest at most 1%% above "
        "eager's search cost on validation, else compile), eager (float32 torch, the baseline), bf16, compile, "
        "compile-bf16, aot, aot-bf16, onnx or onnx-int8 (docs/planning.md)",
    )
    p.add_argument(
        "--device", default="cpu", help="the CNN's device: auto, cpu or cuda (default cpu); Taichi runs on the CPU"
    )


def add_output_args(p: argparse.ArgumentParser) -> None:
    """Where the results go: the JSON file, progress, the animation and the report."""
    p.add_argument("--out", default="results.json", help="where to write results (default results.json)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--animate", type=int, default=0, metavar="N", help="record the first N maps' searches step by step")
    p.add_argument(
        "--report",
        metavar="DIR|FILE.md",
        help="write DIR/report.md (or FILE.md, figures in <file>_figures/) with PNG figures; needs matplotlib (pip "
        "install -e .[report])",
    )
    p.add_argument("--notes", metavar="FILE", help="Markdown appended to the report as its discussion")
    p.add_argument(
        "--train-csv",
        action="append",
        default=[],
        metavar="[LABEL=]PATH",
        help="extra training metrics.csv files for the report's learning curves (the models' own are found)",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m eval", description=__doc__)
    p.add_argument(
        "--data-dir", help="dataset folder <env>/<split>/<n>.png (default: $TKHEUR_DATA; none: generated maps)"
    )
    p.add_argument(
        "--split",
        default="validation",
        help="dataset split: validation (default), train, selection (the last tenth of train/, never trained on) or "
        "train-fit (the rest of train/)",
    )
    p.add_argument(
        "--no-train-copies",
        action="store_true",
        help="leave out the maps of the split whose grid equals a train map's (python -m eval.copies lists them)",
    )
    p.add_argument("--envs", default=",".join(ENVS), help="comma-separated environments (default: all 8)")
    p.add_argument(
        "--methods",
        help=f"comma-separated, from {', '.join(METHODS)} (default {','.join(DEFAULT_METHODS)}; with --movingai "
        "learned-greedy,euclid-greedy,octile-astar,optimal-greedy)",
    )
    p.add_argument(
        "--movingai",
        metavar="DIR",
        help="run the Moving AI benchmark instead: DIR/<family>/<name>.map with .map.scen beside, under Moving AI's "
        "rules (no corner cutting; --limit scenarios per map, default 20; learned methods use --model or "
        "models/general.pt)",
    )
    p.add_argument(
        "--min-length",
        type=float,
        default=50.0,
        help="with --movingai: only scenarios of at least this optimal length (default 50)",
    )
    p.add_argument("--limit", type=int, help="only the first N maps of each env")
    p.add_argument("--generated", type=int, default=100, help="maps per env when no dataset is given (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of the generated maps (default 0)")
    p.add_argument("--start", help="ROW,COL start for every env (default: per env, see docs/protocol.md)")
    p.add_argument("--goal", help="ROW,COL goal for every env (default: per env, see docs/protocol.md)")
    p.add_argument("--no-corner-cutting", action="store_true", help="diagonal moves need both cardinal cells free")
    p.add_argument(
        "--td-sweeps",
        type=int,
        default=100,
        metavar="K",
        help="TD sweeps on the heuristic of learned-td-greedy and euclid-td-greedy (default 100)",
    )
    p.add_argument(
        "--td-kind",
        default="gauss-seidel",
        choices=("jacobi", "gauss-seidel"),
        help="how the TD sweeps update: jacobi (all cells from the previous sweep) or gauss-seidel "
        "(in place, alternating raster orders; the default, measured in docs/planning.md)",
    )
    p.add_argument(
        "--weight", type=float, default=2.0, metavar="W", help="w of learned-wastar, f = g + w h (default 2; >= 1)"
    )
    p.add_argument(
        "--focal-w",
        type=float,
        default=1.1,
        metavar="W",
        help="bound of learned-focal: its paths cost at most W x optimal (default 1.1; >= 1)",
    )
    add_model_args(p)
    add_output_args(p)
    cli.add_args(p)
    return p


def _absolute_model(spec: str) -> str:
    """``[ENV=]PATH`` (or ``[LABEL=]PATH``) with PATH made absolute (see :func:`eval.cli.absolute`)."""
    env, sep, path = spec.partition("=")
    if sep and "/" not in env:
        return f"{env}={absolute(path)}"
    return absolute(spec)


def check_args(args):
    """Resolve paths and check every flag before any work: (envs, methods, start, goal, out);
    raises UsageError (one line, exit 2) on the first bad one."""
    # user paths are relative to the folder they were typed in: resolve them once, here
    args.data_dir, args.models_dir = absolute(args.data_dir), absolute(args.models_dir)
    args.model = [_absolute_model(m) for m in args.model]
    args.train_csv = [_absolute_model(m) for m in args.train_csv]
    envs = parse_list(args.envs, ENVS, "--envs")
    methods = [METHODS[m] for m in parse_list(args.methods or ",".join(DEFAULT_METHODS), list(METHODS), "--methods")]
    if args.limit is not None and args.limit < 1:
        raise UsageError(f"--limit: must be >= 1, got {args.limit}")
    if args.generated < 1:
        raise UsageError(f"--generated: must be >= 1, got {args.generated}")
    if args.td_sweeps < 0:
        raise UsageError(f"--td-sweeps: must be >= 0, got {args.td_sweeps}")
    if not (args.weight >= 1.0 and math.isfinite(args.weight)):
        raise UsageError(f"--weight: must be a number >= 1, got {args.weight}")
    if not (args.focal_w >= 1.0 and math.isfinite(args.focal_w)):
        raise UsageError(f"--focal-w: must be a number >= 1, got {args.focal_w}")
    if args.max_expansions is not None and args.max_expansions < 1:
        raise UsageError(f"--max-expansions: must be >= 1, got {args.max_expansions}")
    if args.device not in runtime.DEVICES:
        raise UsageError(f"--device: unknown device {args.device!r}; choose from {', '.join(runtime.DEVICES)}")
    if args.models_dir and not Path(args.models_dir).is_dir():
        raise UsageError(f"--models-dir: {args.models_dir} is not a folder")
    start = parse_cell(args.start, "--start") if args.start else None
    goal = parse_cell(args.goal, "--goal") if args.goal else None
    out = check_writable(args.out, "--out")
    if args.animate < 0:
        raise UsageError(f"--animate: must be >= 0, got {args.animate}")
    if args.split not in SPLITS:
        raise UsageError(f"--split: unknown split {args.split!r}; choose from {', '.join(SPLITS)}")
    if args.no_train_copies and args.split in ("train", "selection", "train-fit"):
        raise UsageError(f"--no-train-copies: the {args.split} split is part of train/; it applies to validation")
    if args.report:
        from tkheur.evaluation.report import report_paths

        check_writable(report_paths(args.report)[0], "--report")
        if args.notes and not Path(args.notes).is_file():
            raise UsageError(f"--notes: {args.notes} is not a file")
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise UsageError("--report: needs matplotlib (pip install -e .[report])") from None
    return envs, methods, start, goal, out


def env_maps(env: str, files, n_gen: int, seed: int):
    """(maps, names) of one env: its dataset ``files``, or ``n_gen`` generated maps when None."""
    if files is not None:
        return [load_map(f) for f in files], [f.name for f in files]
    return generate_maps(env, n_gen, seed=seed), [f"generated-{seed}-{i}" for i in range(n_gen)]


def start_recording(args, envs, files, n_gen: int):
    """The recording of the rerun flags in ``args`` (None without), its views framed on the map size."""
    shape = None  # read only when something is recorded
    n_maps = sum(len(files[e]) for e in envs) if files is not None else n_gen * len(envs)
    if cli.wants_recording(args):
        first = files[envs[0]][0] if files is not None and files.get(envs[0]) else None
        shape = load_map(first).shape if first is not None else generate_maps(envs[0], 1, seed=args.seed)[0].shape
    return cli.setup(args, "tkheur_eval", blueprint=recording.eval_blueprint(shape, n_maps))


class MapRecorder:
    """The ``on_map`` of an eval: each evaluated map into the recording (its heuristics, paths and
    expanded cells; the first ``animate`` searches of each env step by step) and into ``extremes``."""

    def __init__(self, rr, animate: int, extremes=None):
        self.rr, self.animate, self.extremes = rr, animate, extremes
        self.map = self.search_step = 0

    def __call__(self, o) -> None:
        if self.extremes is not None:
            self.extremes.update(o)
        if self.rr is None:
            return
        expanded = {k: np.unique(v, axis=0) for k, v in o.orders.items()}
        recording.log_eval_map(self.rr, self.map, o.env, o.name, o.free, o.start, o.goal, o.heuristics, o.results,
                               expanded, style_series=o.index == 0)  # fmt: skip
        if o.index < self.animate and o.orders:
            self.rr.set_time("map", sequence=self.map)
            for method, order in o.orders.items():
                self.search_step = recording.log_search_animation(self.rr, self.search_step, method, order)
        self.map += 1


def evaluate_envs(args, envs, methods, files, n_gen, env_providers, start, goal, recorder) -> list:
    """The rows of every env: its maps (dataset ``files``, else ``n_gen`` generated ones) under every
    method that has what it needs there."""
    rows = []
    for env in envs:
        maps, names = env_maps(env, files.get(env) if files is not None else None, n_gen, args.seed)
        providers = env_providers.get(env, {})
        learned_ok = lambda m: (
            (not m.heuristic.startswith("learned") or m.heuristic in providers or args.model)
            and (m.heuristic != "sail" or "sail" in providers)
        )
        rows += evaluate_maps(
            env, maps, names, [m for m in methods if learned_ok(m)], start, goal, not args.no_corner_cutting,
            args.max_expansions, providers, progress=not args.quiet,
            trace_limit=1_000_000 if recorder.rr is not None else 0, td_sweeps=args.td_sweeps, td_kind=args.td_kind,
            weight=args.weight, focal_w=args.focal_w,
            on_map=recorder if recorder.rr is not None or recorder.extremes is not None else None,
        )  # fmt: skip
    return rows


def report_of(args, results: dict, models: dict, learned: dict, extremes) -> Path:
    """``--report``: the report of this run, with each model's learning curve, and the shipped
    multi-environment models and the seeds records beside (when no ``--model`` was given)."""
    from tkheur.evaluation.report import write_report
    from tkheur.zoo.registry import models_dir
    from tkheur.zoo.tables import multi_env_table, seed_counts, seeds_table

    curves = [f"{h.env} {h.target}={c}" for hs in models.values() for h in hs for c in [metrics_csv_of(h.path)] if c]
    shipped = None if args.model else models_dir(args.models_dir)  # the shipped models' own tables
    multi = multi_env_table(shipped) if shipped else None
    seeds = seeds_table(shipped) if shipped else None
    counts = seed_counts(shipped) if shipped else None
    notes = Path(args.notes).read_text() if args.notes else None
    extra = list(dict.fromkeys(curves)) + args.train_csv
    return write_report(
        args.report, results, learned, extra, sys.argv, extremes=extremes, notes=notes, multi_env=multi, seeds=seeds,
        seed_counts=counts,
    )  # fmt: skip


def without_train_copies(root, files: dict, say) -> dict:
    """``files`` {env: [map files]} without the maps whose grid equals a train map's."""
    from tkheur.grid.maps import train_copies

    out = {}
    for env, fs in files.items():
        copies = train_copies(root, env)
        out[env] = [f for f in fs if f.name not in copies]
        say(f"eval: {env}: {len(fs) - len(out[env])} of {len(fs)} maps are copies of train maps, left out"
            + ("; nothing left to evaluate" if not out[env] else ""))  # fmt: skip
    return out


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.movingai:
        from eval import movingai

        return movingai.run(args)
    envs, methods, start, goal, out = check_args(args)
    root = data_dir(args.data_dir)
    from tkheur.learning.config import torch_device
    from tkheur.learning.heuristic import AUTO, BACKENDS, DEFAULT_BACKEND

    torch_dev = str(torch_device(args.device))  # raises the one-line --device error
    arch = runtime.init("cpu")  # the search and the BD sweeps are serial per map: the CPU is their device
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    cli.show_progress(args.quiet)  # the library's own lines: an AOT build of the CNN, for one
    backend = args.cnn_backend or DEFAULT_BACKEND
    if backend not in BACKENDS + (AUTO,):
        raise UsageError(f"--cnn-backend: unknown backend {backend!r}; choose from {AUTO}, {', '.join(BACKENDS)}")
    wanted = {m.name: m.heuristic for m in methods if m.heuristic.startswith("learned")}
    models, env_providers, learned = resolve_models(
        envs, wanted, args.model, args.models_dir, torch_dev, backend, lambda msg: say(f"eval: {msg}"), args.model_size
    )
    if any(m.planner == "sail" for m in methods):  # sail-greedy: its own models (tkheur.learning.sail)
        from tkheur.zoo.registry import load_sail_models

        sail = load_sail_models(envs, args.models_dir, args.sail_model, lambda msg: say(f"eval: {msg}"))
        for env, model in sail.items():
            env_providers.setdefault(env, {})["sail"] = model
    n_gen = args.generated if args.limit is None else min(args.limit, args.generated)
    if root is None:
        say(f"eval: no --data-dir or $TKHEUR_DATA: evaluating {n_gen} generated maps per env (seed {args.seed})")
    else:
        say(f"eval: dataset {root}, split {args.split}")
    # every env's files are checked before the long work starts
    files = {env: dataset_files(root, env, args.split)[: args.limit] for env in envs} if root is not None else None
    if args.no_train_copies and files is not None:
        files = without_train_copies(root, files, say)
        envs = [env for env in envs if files[env]]
    rec = start_recording(args, envs, files, n_gen)
    extremes = None
    if args.report:
        from tkheur.evaluation.report import ExtremeMaps

        extremes = ExtremeMaps()  # Fig. 4's maps, kept as evaluation produces them
    recorder = MapRecorder(rec.rr if rec is not None else None, args.animate, extremes)
    t0 = time.perf_counter()
    rows = evaluate_envs(args, envs, methods, files, n_gen, env_providers, start, goal, recorder)
    summary = summarize(rows)
    protocol = protocol_of(args, start, goal, root, arch, torch_dev, backend, time.perf_counter() - t0, models)
    maps = [{**r._asdict(), "total_ms": r.total_ms} for r in rows]
    results = {"protocol": protocol, "results": summary, "maps": maps}
    atomic_write_json(out, results)
    cli.teardown(rec)
    print_summary(summary, methods, learned, out)
    if args.report:
        print(f"report written to {report_of(args, results, models, learned, extremes)}")
    return 0


def protocol_of(args, start, goal, root, arch, torch_dev, backend, wall_s, models) -> dict:
    """results.json's ``protocol``: the rules and settings every figure of the run follows."""
    return dict(
        graph="8-connected grid, cells (row, col); an edge is valid iff both ends are free",
        corner_cutting=not args.no_corner_cutting,
        edge_cost={"cardinal": 1.0, "diagonal": float(np.sqrt(2.0))},
        query="start/goal from --start/--goal"
        if (start or goal)
        else "start (0,0), goal (H-1,W-1); mazes: start (H-1,0), goal (0,W-1)",
        start=start,
        goal=goal,
        search="Algorithm 1: lazy binary heap, ties by push order; search cost = closings incl. re-expansions",
        unsolvable="start or goal blocked, or no path: counted, left out of the means",
        max_expansions=args.max_expansions,
        td_sweeps=args.td_sweeps,
        td_kind=args.td_kind,
        weight=args.weight,
        focal_w=args.focal_w,
        data=str(root) if root else f"generated (seed {args.seed})",
        split=args.split if root else None,
        limit=args.limit,
        device=f"taichi {arch}, torch {torch_dev}",
        cnn_backend=backend,
        tkheur_version=tkheur.__version__,
        python=platform.python_version(),
        machine=platform.machine(),
        wall_s=round(wall_s, 2),
        models={
            env: [
                {"path": h.path, "target": h.target, "step": h.step, "trained_env": h.env, "cnn_backend": h.backend}
                for h in hs
            ]
            for env, hs in models.items()
        },
    )


def print_summary(summary, methods, learned, out) -> None:
    """The paper's table of the run (and the timing table when a learned method ran) on stdout."""
    paper_cols = {(env, "learned-greedy"): f"learned_{h.target.replace('-', '_')}_greedy" for env, h in learned.items()}
    print(format_table(summary, methods, paper_cols))
    if learned:
        print()
        print(
            format_timing(
                [
                    s
                    for s in summary
                    if s["method"].startswith("learned") or s["method"] in ("euclid-greedy", "euclid-astar")
                ]
            )
        )
    unsolv = {s["env"]: s["n_maps"] - s["n_solvable"] for s in summary}
    if any(unsolv.values()):
        print("unsolvable maps (left out of the means): " + ", ".join(f"{e} {n}" for e, n in unsolv.items() if n))
    print(f"paper's test-split figures in parentheses; results written to {out}")


def metrics_csv_of(path):
    """The training metrics of a checkpoint: ``<run>/metrics.csv`` beside model.pt, or ``<name>.csv``
    beside a shipped model."""
    p = Path(path)
    for c in (p.with_suffix(".csv"), p.parent / "metrics.csv"):
        if c.exists():
            return c
    return None
