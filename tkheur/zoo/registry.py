"""Shipped models: the weights under ``models/``, their cards, and the CI gate's thresholds.

A run folder of ``python -m train`` (model.pt + metrics.csv) -> :func:`export` (float16 weights,
no optimizer) -> ``models/<env>-<target>.pt`` -> :func:`ship` evaluates it on the whole validation
split beside optimal-greedy and euclid-greedy, checks that float16 costs nothing in search cost, and
writes ``<env>-<target>.json`` (the figures) and ``<env>-<target>.md`` (the model card). Sparse
models also get their entry in ``gate.json``: the search-cost ceiling that ``tests/test_gate.py``
holds the shipped model to on the first validation maps.
"""
import json
import math
import os
import shlex
from dataclasses import fields
from pathlib import Path
from typing import Dict, NamedTuple, Optional, Tuple

import numpy as np

from tkheur.learning.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from tkheur.core.files import absolute
from tkheur.evaluation.protocol import METHODS, Method, evaluate_maps, summarize
from tkheur.core.files import atomic_write_json, atomic_write_text
from tkheur.grid.maps import ENVS, data_dir, dataset_files, load_map, parse_envs
from tkheur.evaluation.tables import fmt_grouped as _f  # the report's number format
from tkheur.core.runtime import machine_info
from tkheur.learning.runstate import read_metrics

MODELS_ENV = "TKHEUR_MODELS"
TARGET_OF_PROVIDER = {"learned": "sparse", "learned-sparse": "sparse", "learned-bd": "bd", "learned-sparse-td": "sparse-td"}
"""Which shipped model serves each learned heuristic. learned-greedy ("learned") takes the env's best
shipped model on the validation split (:func:`best_shipped`), the sparse one when none has figures."""
GATE_MAPS = 10
"""The CI gate evaluates this many validation maps per env (the first ones)."""
GATE_MARGIN = 1.5
"""Gate threshold = this times the shipped model's own mean on those maps, capped at euclid / 3."""
FP16_TOLERANCE = 0.01
"""float16 weights ship only when their mean search cost is at most this much worse (relative) than
float32's: 1%, well inside the spread between two training seeds (see docs/models.md)."""


def models_dir(given=None) -> Path:
    """The shipped models' folder: ``given``, else ``$TKHEUR_MODELS``, else ``models/`` of this checkout."""
    if given:
        return Path(absolute(given))
    if os.environ.get(MODELS_ENV):
        return Path(absolute(os.environ[MODELS_ENV]))
    return Path(__file__).resolve().parents[2] / "models"


def shipped_path(root, env: str, target: str) -> Path:
    """Where the shipped model of (env, target) lives under ``root``."""
    return Path(root) / f"{env}-{target}.pt"


def export(ckpt: dict, fp16: bool = True) -> dict:
    """A shippable copy of a training checkpoint: eval weights only (float16 if ``fp16``), no optimizer."""
    weights = {k: (v.half() if fp16 and v.is_floating_point() else v.clone()) for k, v in ckpt["model"].items()}
    keep = {k: ckpt[k] for k in ("model_config", "step", "config", "metrics", "machine") if k in ckpt}
    return {**keep, "model": weights, "shipped": {"dtype": "float16" if fp16 else "float32"}}


def train_command(config: dict, sessions=None) -> str:
    """The ``python -m train`` command line that reproduces ``config`` (non-default flags only).

    With ``sessions`` (a checkpoint's list of ``{"from", "to"}`` steps, one per invocation), a run
    that was resumed reads as its first command followed by its ``--resume`` commands. A resume that
    changed the monitor or a cadence records the field (``val_maps``, ``monitor_cap``, ``eval_every``,
    ...) and its earlier value (``val_maps_before``, ...): the first command gets the value it ran
    with, and that resume its flag.
    """
    from tkheur.learning.training import RESUMABLE_FIELDS, TrainConfig

    defaults = TrainConfig()
    first = dict(config)
    if sessions and len(sessions) > 1:
        first["steps"] = sessions[0]["to"]
        for k in RESUMABLE_FIELDS:
            changed = [x for x in sessions[1:] if k + "_before" in x]
            if changed:
                first[k] = changed[0][k + "_before"]
    first_stop = f" --stop-at {sessions[0]['stopped']}" if sessions and sessions[0].get("stopped") is not None else ""
    args = ["python", "-m", "train"]
    for f in fields(TrainConfig):
        if f.name in ("data_dir", "preset") or f.name not in first:
            continue
        v = first[f.name]
        if v == getattr(defaults, f.name) and f.name not in ("env", "target", "steps", "out"):
            continue
        flag = "--" + f.name.replace("_", "-")
        args += [flag, str(v).lower() if isinstance(v, bool) else str(v)]
    cmds = [" ".join(shlex.quote(a) for a in args) + first_stop]
    for prev, s in zip(sessions or [], (sessions or [])[1:]):
        more = f" --steps {s['to']}" if s["to"] != prev["to"] else ""
        more += f" --extend-schedule {s['extend']}" if s.get("extend") else ""
        for k in RESUMABLE_FIELDS:
            more += f" --{k.replace('_', '-')} {s[k]}" if k + "_before" in s else ""
        more += f" --stop-at {s['stopped']}" if s.get("stopped") is not None else ""
        cmds.append(f"python -m train --resume{more} --out {shlex.quote(str(config.get('out')))}")
    return " && ".join(cmds)


def describe_schedule(schedule) -> str:
    """One line per run: each learning-rate segment as ``kind lr over steps a-b``."""
    if not schedule:
        return "not recorded (a checkpoint from before schedules were saved)"
    parts = []
    for g in schedule:
        kind = "constant" if g["kind"] == "constant" else "cosine to 1% from"
        ramp = f" after a linear warmup over its first {g['warmup']} steps" if g.get("warmup") else ""
        parts.append(f"{kind} {g['lr']:.3g} over steps {g['from']}-{g['to']}{ramp}")
    return "; then ".join(parts)


class Shipped(NamedTuple):
    """What :func:`ship` wrote and measured."""

    name: str
    weights: Path
    card: Path
    figures: dict


def _mean(summary, method, key):
    r = next((s for s in summary if s["method"] == method), None)
    return None if r is None else r[key]


def with_raw_batchnorm(ckpt: dict) -> dict:
    """``ckpt`` with its EMA weights' BatchNorm statistics replaced by the raw model's (what
    ``--ema-bn copy`` trains with): the comparison of the two choices on one run."""
    if "model_train" not in ckpt:
        raise CheckpointError("--raw-bn: the checkpoint has no raw model (it trained without --ema)")
    model = dict(ckpt["model"])
    for k, v in ckpt["model_train"].items():
        if k.endswith(("running_mean", "running_var", "num_batches_tracked")):
            model[k] = v.clone()
    return {**ckpt, "model": model}


class BackendChoice(NamedTuple):
    """The CNN backend a shipped model runs under ``--cnn-backend auto``, and the evidence."""

    backend: str
    eager_search_cost: float
    bf16_search_cost: float
    candidate: str = "compile-bf16"
    """The bfloat16 backend measured (``compile-bf16`` in records made before ``aot-bf16``)."""


def pick_backend(model: Path, files: Dict[str, list], eager_cost: Optional[float] = None, say=print) -> BackendChoice:
    """Measure the shipped ``model`` under ``BF16_CANDIDATE`` (``aot-bf16``) on the validation maps
    ``files`` ({env: [map files]}) against eager (``eager_cost``: its mean search cost there, if
    already known), and record the fastest backend within ``BACKEND_TOLERANCE`` of eager in the
    model file (``shipped.cnn_backend``): ``aot-bf16``, else ``compile``."""
    from tkheur.learning.heuristic import AUTO_FALLBACK, BACKEND_TOLERANCE, BF16_CANDIDATE, LearnedHeuristic

    model = Path(model)
    providers = {"bf16": LearnedHeuristic(model, backend=BF16_CANDIDATE)}
    methods = [Method("bf16", "greedy", "bf16")]
    if eager_cost is None:
        providers["eager"] = LearnedHeuristic(model, backend="eager")
        methods.append(Method("eager", "greedy", "eager"))
    say(f"backend {model.name}: {BF16_CANDIDATE} against eager on {sum(len(f) for f in files.values())} validation maps")
    rows = []
    for e, fs in files.items():
        rows += evaluate_maps(e, [load_map(f) for f in fs], [f.name for f in fs], methods, providers=providers, progress=False)
    sm = summarize([r._replace(env="all") for r in rows])
    bf16 = _mean(sm, "bf16", "search_cost_mean")
    eager = eager_cost if eager_cost is not None else _mean(sm, "eager", "search_cost_mean")
    choice = BF16_CANDIDATE if bf16 <= eager * (1 + BACKEND_TOLERANCE) else AUTO_FALLBACK
    ckpt = load_checkpoint(model)
    ckpt["shipped"] = {**(ckpt.get("shipped") or {}), "cnn_backend": choice,
                       "backend_evidence": {"eager_search_cost": eager, "bf16_search_cost": bf16, "tolerance": BACKEND_TOLERANCE,
                                            "candidate": BF16_CANDIDATE}}
    save_checkpoint(model, ckpt)
    return BackendChoice(choice, eager, bf16, BF16_CANDIDATE)


def ship(run: Path, root: Path, data: Optional[str] = None, limit: Optional[int] = None, say=print, raw_bn: bool = False,
         force: bool = False) -> Shipped:
    """Export ``run``/model.pt into ``root``, evaluate it on the validation split, write its card.

    Nothing under ``root`` changes until the new model is known to be no worse than the one it
    would replace: when ``root`` already ships ``<name>`` with figures on the same maps and its
    search cost is lower, :class:`WorseThanShipped` is raised and every file is left as it was
    (``force`` replaces it anyway). ``raw_bn`` ships the EMA weights with the raw model's BatchNorm
    statistics (a measurement of ``--ema-bn copy`` against ``recompute``; ship it into another
    ``root``)."""
    from tkheur.learning.heuristic import LearnedHeuristic

    run = Path(run)
    src = run / "model.pt" if run.is_dir() else run
    ckpt = load_checkpoint(src)
    if ckpt.get("shipped"):
        raise CheckpointError(f"{src}: is already a shipped model; ship a training checkpoint (runs/<name>/model.pt)")
    if raw_bn:
        ckpt = with_raw_batchnorm(ckpt)
        src = root / f".{src.parent.name}.rawbn.pt"
        Path(root).mkdir(parents=True, exist_ok=True)
        save_checkpoint(src, ckpt)
    cfg = ckpt["config"]
    env, target = cfg["env"], cfg["target"]
    envs = parse_envs(env)
    name = multi_env_name(envs, target) if len(envs) > 1 else f"{env}-{target}"
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    dataset = data_dir(data)
    if dataset is None:
        raise ValueError("--data-dir: shipping evaluates on the real validation split; pass --data-dir or set $TKHEUR_DATA")
    files = {e: dataset_files(dataset, e, "validation")[:limit] for e in envs}
    n_maps = sum(len(f) for f in files.values())

    dst = root / f"{name}.pt"
    tmp16 = root / f".{name}.fp16.pt"
    save_checkpoint(tmp16, export(ckpt, fp16=True))
    try:
        h32 = LearnedHeuristic(src, backend="eager")  # the weights' own figures: float32 torch for both
        h16 = LearnedHeuristic(tmp16, backend="eager")
        methods = [METHODS["optimal-greedy"], METHODS["euclid-greedy"], Method("fp32", "greedy", "fp32"), Method("fp16", "greedy", "fp16")]
        say(f"ship {name}: evaluating float32 and float16 weights on {n_maps} validation maps")
        rows = []
        for e in envs:  # a multi-environment model: each env's validation split, under its own query
            rows += evaluate_maps(e, [load_map(f) for f in files[e]], [f.name for f in files[e]], methods,
                                  providers={"fp32": h32, "fp16": h16}, progress=False)
    except BaseException:
        tmp16.unlink(missing_ok=True)
        raise
    finally:
        if raw_bn:
            src.unlink(missing_ok=True)
    summary = summarize([r._replace(env=name) for r in rows])  # over every map (of every env)
    c32, c16 = _mean(summary, "fp32", "search_cost_mean"), _mean(summary, "fp16", "search_cost_mean")
    fp16 = c16 <= c32 * (1 + FP16_TOLERANCE)
    shipped = "fp16" if fp16 else "fp32"
    staged = tmp16  # the weights to ship, under a temporary name until every check has passed
    if not fp16:
        tmp16.unlink(missing_ok=True)
        staged = root / f".{name}.fp32.pt"
        save_checkpoint(staged, export(ckpt, fp16=False))
    try:
        refuse_if_worse(root, name, n_maps, _mean(summary, shipped, "search_cost_mean"), src, int(ckpt["step"]), force)
        choice = pick_backend(staged, files, eager_cost=c16 if fp16 else c32, say=say)
    except BaseException:
        staged.unlink(missing_ok=True)
        raise

    def eval_figures(rs, sm=None) -> dict:
        """The ``eval`` figures of rows ``rs`` (one env's, or every env's; ``sm`` their summary if known)."""
        sm = sm if sm is not None else summarize([r._replace(env=name) for r in rs])

        def first(method, n=GATE_MAPS):
            vals = [r.expanded for r in rs if r.method == method and r.solvable and r.found][:n]
            return float(np.mean(vals)) if vals else math.nan

        return {
            "split": "validation", "n_maps": sum(1 for r in rs if r.method == "optimal-greedy"),
            "n_solvable": int(next(x["n_solvable"] for x in sm if x["method"] == "optimal-greedy")),
            "learned_search_cost": _mean(sm, shipped, "search_cost_mean"),
            "learned_path_quality": _mean(sm, shipped, "path_quality_mean"),
            "learned_solved": _mean(sm, shipped, "n_solved"),
            "fp32_search_cost": _mean(sm, "fp32", "search_cost_mean"), "fp16_search_cost": _mean(sm, "fp16", "search_cost_mean"),
            "fp32_path_quality": _mean(sm, "fp32", "path_quality_mean"), "fp16_path_quality": _mean(sm, "fp16", "path_quality_mean"),
            "optimal_search_cost": _mean(sm, "optimal-greedy", "search_cost_mean"),
            "optimal_path_quality": _mean(sm, "optimal-greedy", "path_quality_mean"),
            "euclid_search_cost": _mean(sm, "euclid-greedy", "search_cost_mean"),
            "euclid_path_quality": _mean(sm, "euclid-greedy", "path_quality_mean"),
            "cnn_ms_median": _mean(sm, shipped, "cnn_ms_median"),
            "first_maps": GATE_MAPS, "first_learned": first(shipped), "first_euclid": first("euclid-greedy"),
            "first_optimal": first("optimal-greedy"),
        }

    mcsv = (run if run.is_dir() else run.parent) / "metrics.csv"  # beside model.pt
    metrics = read_metrics(mcsv, upto=math.inf)
    at_step = [r for r in metrics if int(r["step"]) == int(ckpt["step"])]  # best.pt: its own row, not the run's last
    last = at_step[-1] if at_step else metrics[-1] if metrics else dict(ckpt.get("metrics") or {})
    figures = {
        "name": name, "run": str(run), "env": env, "target": target, "step": int(ckpt["step"]), "dtype": "float16" if fp16 else "float32",
        "selected": "best.pt: the lowest monitoring search cost so far" if ckpt.get("eval_only") else "model.pt: the run's latest step",
        "weights_bytes": staged.stat().st_size, "shipped_on": machine_info(), "cnn_backend": choice._asdict(),
        "train": {
            "command": train_command(cfg, ckpt.get("sessions")), "sessions": ckpt.get("sessions"),
            "schedule": ckpt.get("schedule"), "data": "the real train split ($TKHEUR_DATA)" if cfg.get("data_dir") is None else cfg["data_dir"],
            "wall_s": float(last.get("elapsed_s", math.nan)), "val_mae": float(last.get("val_mae", math.nan)),
            "val_search_cost_monitor": float(last.get("val_search_cost", math.nan)), "val_maps_monitor": int(cfg.get("val_maps", 0)),
            "machine": ckpt.get("machine"), "init": ckpt.get("init"),
        },
        "eval": eval_figures(rows, summary),  # the summary over every map, already made for the fp16 choice
        **({"envs": envs, "eval_by_env": {e: eval_figures([r for r in rows if r.env == e]) for e in envs}} if len(envs) > 1 else {}),
    }
    os.replace(staged, dst)
    atomic_write_json(root / f"{name}.json", figures)
    if mcsv.exists():  # the learning curve travels with the weights (the report draws it)
        atomic_write_text(root / f"{name}.csv", mcsv.read_text())
    card = root / f"{name}.md"
    atomic_write_text(card, model_card(figures))
    if target == "sparse" and len(envs) == 1:  # the gate holds per-env models
        update_gate(root, figures)
    write_index(root)
    say(f"ship {name}: {figures['dtype']} weights {dst} ({figures['weights_bytes'] / 1024:.0f} KiB), card {card}")
    return Shipped(name, dst, card, figures)


class WorseThanShipped(ValueError):
    """A run would replace a shipped model that has the lower search cost on the same maps."""


def refuse_if_worse(root: Path, name: str, n_maps: int, cost: float, src: Path, step: int, force: bool = False) -> None:
    """Raise :class:`WorseThanShipped` when ``root`` ships ``name`` with figures on ``n_maps``
    validation maps and a lower mean search cost than ``cost`` (the new model's on the same maps).
    Figures on other maps (another ``--limit``) are not comparable and never block; nor does ``force``."""
    path = Path(root) / f"{name}.json"
    if force or not path.exists():
        return
    try:
        old = json.loads(path.read_text())["eval"]
        old_cost, old_maps = float(old["learned_search_cost"]), int(old["n_maps"])
    except (ValueError, KeyError, TypeError):
        return  # no readable figures: nothing to compare against
    if old_maps == n_maps and cost > old_cost:
        raise WorseThanShipped(
            f"{src}: step {step} has search cost {cost:.1f} on the {n_maps} validation maps, worse than the shipped "
            f"{name} ({old_cost:.1f}, {path}); nothing was replaced (--force ships it anyway)")


def backend_line(c: dict) -> str:
    """The card's line on the CNN backend that ``--cnn-backend auto`` uses for this model."""
    from tkheur.learning.heuristic import BACKEND_TOLERANCE

    pct = 100 * (c["bf16_search_cost"] / c["eager_search_cost"] - 1) if c["eager_search_cost"] else math.nan
    return (f"- CNN backend under `--cnn-backend auto`: **{c['backend']}**. {c.get('candidate', BackendChoice._field_defaults['candidate'])}'s search cost is "
            f"{_f(c['bf16_search_cost'], 1)} against eager's {_f(c['eager_search_cost'], 1)} ({pct:+.2f}%); it is chosen "
            f"when at most {100 * BACKEND_TOLERANCE:.0f}% above eager's, else compile (exact).")


def gate_threshold(first_learned: float, first_euclid: float) -> float:
    """The CI ceiling on the mean search cost of the first maps: a margin over the shipped model's own
    figure, never looser than a third of euclid-greedy's."""
    return float(math.floor(min(GATE_MARGIN * first_learned, first_euclid / 3.0)))


def update_gate(root: Path, fig: dict) -> Path:
    """Write (env -> threshold) for a shipped sparse model into ``root``/gate.json."""
    path = Path(root) / "gate.json"
    gate = json.loads(path.read_text()) if path.exists() else {"maps": GATE_MAPS, "margin": GATE_MARGIN, "envs": {}}
    e = fig["eval"]
    threshold = gate_threshold(e["first_learned"], e["first_euclid"])
    gate["envs"][fig["env"]] = {
        "model": f"{fig['name']}.pt", "threshold": threshold,
        "measured": e["first_learned"], "euclid": e["first_euclid"], "optimal": e["first_optimal"],
        "meets_floor": bool(e["first_learned"] <= threshold),  # False: the model itself is above euclid / 3
    }
    gate["envs"] = dict(sorted(gate["envs"].items()))
    atomic_write_json(path, gate)
    return path


def write_index(root: Path) -> Path:
    """``root``/README.md: one row per shipped model, from the figures files."""
    from tkheur.core.progress import format_seconds

    rows = []
    for f in sorted(Path(root).glob("*.json")):
        if f.name == "gate.json":
            continue
        fig = json.loads(f.read_text())
        e, t = fig["eval"], fig["train"]
        r = e["learned_search_cost"] / e["optimal_search_cost"] if e["optimal_search_cost"] else math.nan
        pq = e["learned_path_quality"] / e["optimal_path_quality"] if e["optimal_path_quality"] else math.nan
        rows.append(f"| [{fig['name']}]({fig['name']}.md) | {fig['step']} | {format_seconds(t['wall_s'])} | {_f(t['val_mae'], 2)} "
                    f"| {_f(e['learned_search_cost'], 1)} | {r:.2f}x | {pq:.3f}x | {_f(e['euclid_search_cost'], 0)} | {fig['dtype']} |")
    text = "\n".join([
        "# Shipped models",
        "",
        "One heuristic CNN per environment and training target, trained with `python -m train` on the real train split",
        "and evaluated on the whole validation split by `python -m train.ship` (which wrote this file, the cards, the",
        "`.json` figures, the `.csv` learning curves and `gate.json`, the CI thresholds). `python -m eval` uses these",
        "when no `--model` is given. Search cost: mean expanded vertices of learned-greedy; ratios to optimal-greedy.",
        "",
        "| model | steps | wall time | val MAE (cells) | search cost | / optimal | path / optimal | euclid-greedy | weights |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ])
    path = Path(root) / "README.md"
    atomic_write_text(path, text)
    return path


def init_line(init: dict) -> str:
    """The card's line for a run started from another checkpoint's weights (``--init``)."""
    return (f"- Started from the weights of `{init['path']}` (sha256 {init['sha256'][:12]}, step {init['step']} of a "
            f"{init['env']} {init['target']} run), trained by: `{init['command']}`")


def model_card(fig: dict) -> str:
    """The Markdown model card of one shipped model, from its figures."""
    from tkheur.evaluation.tables import paper_tables
    from tkheur.core.progress import format_seconds
    from tkheur.core.runtime import describe_machine

    t, e = fig["train"], fig["eval"]
    paper = paper_tables()
    col = f"learned_{fig['target'].replace('-', '_')}_greedy"
    p_cost, p_path = paper.get((fig["env"], col), (math.nan, math.nan))
    p_opt = paper.get((fig["env"], "optimal_greedy"), (math.nan, math.nan))[0]
    ratio = lambda a, b: "-" if not a or not b or math.isnan(a) or math.isnan(b) else f"{a / b:.2f}x"  # noqa: E731
    machine = (describe_machine(t["machine"]) if t.get("machine") else
               f"not recorded in the checkpoint; shipped on {describe_machine(fig.get('shipped_on') or {})}")
    lines = [
        f"# Model card: {fig['name']}",
        "",
        f"The `{fig['target']}` heuristic CNN of the `{fig['env']}` environment, {fig['step']} steps, "
        f"{fig['dtype']} weights ({fig['weights_bytes'] / 1024:.0f} KiB). `python -m eval` uses it by default"
        + (" for `learned-greedy` and `learned-sparse-greedy`." if fig["target"] == "sparse" else f" for `learned-{fig['target']}-greedy`."),
        "",
        "## Training",
        "",
        f"- Command (with `TKHEUR_DATA` set to the dataset): `{t['command']}`",
        *([init_line(t["init"])] if t.get("init") else []),
        f"- Data: {t['data']}",
        f"- Steps: {fig['step']}; wall time {format_seconds(t['wall_s']) if t['wall_s'] == t['wall_s'] else '-'}",
        f"- Learning-rate schedule: {describe_schedule(t.get('schedule'))}",
        f"- Machine: {machine}",
        f"- Final validation MAE against the BD cost-to-go (first {t['val_maps_monitor']} validation maps): {_f(t['val_mae'], 2)} cells",
        "",
        f"## Evaluation: validation split, {e['n_maps']} maps ({e['n_solvable']} solvable)",
        "",
        "| method | search cost | path quality | search cost / optimal-greedy |",
        "|---|---|---|---|",
        f"| learned-greedy (this model, {fig['dtype']}) | {_f(e['learned_search_cost'], 1)} | {_f(e['learned_path_quality'], 1)} "
        f"| {ratio(e['learned_search_cost'], e['optimal_search_cost'])} |",
        f"| optimal-greedy | {_f(e['optimal_search_cost'], 1)} | {_f(e['optimal_path_quality'], 1)} | 1.00x |",
        f"| euclid-greedy | {_f(e['euclid_search_cost'], 1)} | {_f(e['euclid_path_quality'], 1)} "
        f"| {ratio(e['euclid_search_cost'], e['optimal_search_cost'])} |",
        f"| the paper's Learned ({fig['target']}), test split | {_f(p_cost)} | {_f(p_path)} | {ratio(p_cost, p_opt)} |",
        "",
        f"- float32 weights: search cost {_f(e['fp32_search_cost'], 1)}, path {_f(e['fp32_path_quality'], 1)}; "
        f"float16: {_f(e['fp16_search_cost'], 1)}, path {_f(e['fp16_path_quality'], 1)}. "
        + (f"float16 ships (it ships when at most {100 * FP16_TOLERANCE:.0f}% above float32's search cost)." if fig["dtype"] == "float16"
           else f"float32 ships: float16 raised the search cost by more than {100 * FP16_TOLERANCE:.0f}%."),
        *([backend_line(fig["cnn_backend"])] if fig.get("cnn_backend") else []),
        f"- Path quality is the path length in cells; this model's paths are "
        f"{_f(e['learned_path_quality'] / e['optimal_path_quality'] if e['learned_path_quality'] and e['optimal_path_quality'] else None, 3)}x "
        f"the optimal length. It solved {e['learned_solved']} of {e['n_solvable']} solvable maps.",
        "- Timings are in RESULTS.md, measured on an otherwise idle machine.",
        f"- First {e['first_maps']} maps (the CI gate's sample): learned {_f(e['first_learned'], 1)}, euclid {_f(e['first_euclid'], 1)}, "
        f"optimal {_f(e['first_optimal'], 1)}.",
        "",
        f"Regenerate this card: `python -m train.ship {fig.get('run', 'runs/' + fig['name'])}` (evaluates the run's checkpoint again).",
        "",
    ]
    if fig.get("eval_by_env"):  # a multi-environment model: every env it serves, beside the paper's ratio
        lines[lines.index(f"## Evaluation: validation split, {e['n_maps']} maps ({e['n_solvable']} solvable)")] = (
            f"## Evaluation: validation split of {len(fig['envs'])} environments, {e['n_maps']} maps ({e['n_solvable']} solvable)")
        lines += ["## Per environment", "",
                  f"`python -m eval --model models/{fig['name']}.pt` serves each of these envs with this one model.", "",
                  "| env | maps | learned-greedy | optimal-greedy | / optimal | path / optimal | the paper's Learned "
                  f"({fig['target']}) / optimal |", "|---|---|---|---|---|---|---|"]
        for env, x in fig["eval_by_env"].items():
            pc = paper.get((env, col), (math.nan,))[0]
            po = paper.get((env, "optimal_greedy"), (math.nan,))[0]
            pq = x["learned_path_quality"] / x["optimal_path_quality"] if x["learned_path_quality"] and x["optimal_path_quality"] else None
            lines.append(f"| {env} | {x['n_maps']} | {_f(x['learned_search_cost'], 1)} | {_f(x['optimal_search_cost'], 1)} "
                         f"| {ratio(x['learned_search_cost'], x['optimal_search_cost'])} | {_f(pq, 3)}x | {ratio(pc, po)} |")
        lines.append("")
    return "\n".join(lines)


def multi_env_name(envs, target: str) -> str:
    """The shipped name of a model of several envs: ``all-<target>`` for all 8, else ``a+b-<target>``."""
    return f"{'all' if sorted(envs) == sorted(ENVS) else '+'.join(envs)}-{target}"


def multi_env_models(root, target: str):
    """[(path, envs)] of the shipped multi-environment models of ``target`` in ``root``, by name
    (``all-<target>.pt`` or ``<env>+<env>...-<target>.pt``), sorted."""
    out = []
    for p in sorted(Path(root).glob(f"*-{target}.pt")):
        prefix = p.name[: -len(f"-{target}.pt")]
        if prefix in ENVS:
            continue
        try:
            out.append((p, parse_envs(prefix.replace("+", ","))))
        except ValueError:
            continue
    return out


def best_shipped(root, env: str) -> Optional[Path]:
    """The shipped model of ``env`` with the lowest learned-greedy search cost on the validation split
    (from each model's ``.json`` figures), whatever its target: the model behind ``learned-greedy``.
    None when no model of ``env`` has figures (then learned-greedy takes the sparse one)."""
    best = None
    for target in ("sparse", "bd", "sparse-td"):  # ties go to the paper's Table 2 target, sparse
        path = shipped_path(root, env, target)
        fig = Path(root) / f"{env}-{target}.json"
        if not (path.exists() and fig.exists()):
            continue
        try:
            cost = float(json.loads(fig.read_text())["eval"]["learned_search_cost"])
        except (ValueError, KeyError, TypeError):
            continue
        if math.isfinite(cost) and (best is None or cost < best[0]):
            best = (cost, path)
    return None if best is None else best[1]


def glance_table(root) -> str:
    """The README's "Results at a glance": per env, its best shipped model's figures on the whole
    validation split (from the ``.json`` files ``python -m train.ship`` wrote) beside the paper's
    Learned (Sparse) ratio."""
    from tkheur.evaluation.tables import paper_tables

    paper = paper_tables()
    lines = ["| env | optimal-greedy | euclid-greedy | **learned-greedy (ours)** | ours / optimal | paper's Learned(Sparse) / optimal "
             "| model (steps) |", "|---|---|---|---|---|---|---|"]
    for env in ENVS:
        path = best_shipped(root, env)
        if path is None:
            continue
        fig = json.loads(path.with_suffix(".json").read_text())
        e = fig["eval"]
        ps, po = paper.get((env, "learned_sparse_greedy"), (math.nan,))[0], paper.get((env, "optimal_greedy"), (math.nan,))[0]
        pr = "-" if math.isnan(ps) or math.isnan(po) else f"{ps / po:.2f}x"
        lines.append(f"| {env} | {e['optimal_search_cost']:,.0f} | {e['euclid_search_cost']:,.0f} | **{e['learned_search_cost']:,.0f}** "
                     f"| {e['learned_search_cost'] / e['optimal_search_cost']:.2f}x | {pr} "
                     f"| [{fig['name']}](models/{fig['name']}.md) ({fig['step']}) |")
    return "\n".join(lines)


ALTERNATING_GAPS_BAR = 1.5
"""The bar of alternating_gaps, which the paper's tables lack (issue 10)."""
CELL_COLUMNS = (("learned-greedy", None, "learned_sparse_greedy"), ("learned-bd-greedy", "bd", "learned_bd_greedy"),
                ("learned-sparse-greedy", "sparse", "learned_sparse_greedy"),
                ("learned-sparse-td-greedy", "sparse-td", "learned_sparse_td_greedy"))
"""The learned cells of Tables 1 and 2: (method, target (None: the env's best model), paper column)."""


def _cell_bar(paper: dict, env: str, column: str) -> float:
    """The bar of one learned cell: the paper's ratio of ``column`` to its optimal-greedy for ``env``
    (alternating_gaps, which the paper lacks: ``ALTERNATING_GAPS_BAR``)."""
    if env == "alternating_gaps":
        return ALTERNATING_GAPS_BAR
    return paper.get((env, column), (math.nan,))[0] / paper.get((env, "optimal_greedy"), (math.nan,))[0]


def cells_table(root) -> Tuple[str, int, int]:
    """The 32 learned cells (8 envs x learned-greedy and the three targets) from the shipped models'
    figures on the whole validation split: each cell's search cost / optimal-greedy's against the
    paper's ratio for that cell. Returns (Markdown table, cells at or under their bar, cells)."""
    from tkheur.evaluation.tables import paper_tables

    paper = paper_tables()
    head = "| env | " + " | ".join(f"{m} (paper)" for m, _, _ in CELL_COLUMNS) + " |"
    lines = [head, "|---|" + "---|" * len(CELL_COLUMNS)]
    met = total = 0
    for env in ENVS:
        row = [env]
        for _, target, column in CELL_COLUMNS:
            total += 1
            bar = _cell_bar(paper, env, column)
            path = best_shipped(root, env) if target is None else shipped_path(root, env, target)
            fig = path.with_suffix(".json") if path is not None else None
            if fig is None or not fig.exists():
                row.append(f"missing ({bar:.2f}x)")
                continue
            e = json.loads(fig.read_text())["eval"]
            ratio = e["learned_search_cost"] / e["optimal_search_cost"]
            ok = ratio <= bar
            met += ok
            row.append(f"{'**' if ok else ''}{ratio:.2f}x{'**' if ok else ''} ({bar:.2f}x)")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines), met, total


def multi_env_table(root) -> Optional[str]:
    """The shipped multi-environment models beside the per-environment ones, env by env: each one's
    learned-greedy search cost / optimal-greedy's on that env's whole validation split (the model's
    ``eval_by_env`` figures), against the env's own model of the same target, the env's
    learned-greedy model and the paper's ratio for the target. None when none is shipped."""
    from tkheur.evaluation.tables import paper_tables

    paper = paper_tables()
    column = {t: c for _, t, c in CELL_COLUMNS if t}
    lines = []
    for target in ("bd", "sparse", "sparse-td"):
        for path, envs in multi_env_models(root, target):
            fig = path.with_suffix(".json")
            if not fig.exists():
                continue
            f = json.loads(fig.read_text())
            by_env = f.get("eval_by_env") or {}
            if not lines:
                lines = ["| model | steps | env | this model | the env's own model (same target) | the env's learned-greedy | paper (alternating_gaps: the 1.5x bar) |",
                         "|---|---|---|---|---|---|---|"]
            for env in envs:
                if env not in by_env:
                    continue
                mine = _ratio_of(by_env[env])
                own = shipped_path(root, env, target).with_suffix(".json")
                best = best_shipped(root, env)
                own_r = _ratio_of(json.loads(own.read_text())["eval"]) if own.exists() else None
                best_r = _ratio_of(json.loads(best.with_suffix(".json").read_text())["eval"]) if best is not None else None
                bar = _cell_bar(paper, env, column[target])
                cell = lambda r: "-" if r is None else f"{r:.2f}x"  # noqa: E731
                lines.append(f"| {path.stem} | {f.get('step', '-')} | {env} | {cell(mine)} | {cell(own_r)} | {cell(best_r)} | {bar:.2f}x |")
    return "\n".join(lines) if lines else None


def _ratio_of(e: dict) -> Optional[float]:
    """learned-greedy search cost / optimal-greedy's of one ``eval`` figures block."""
    try:
        return float(e["learned_search_cost"]) / float(e["optimal_search_cost"])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return None


def load_shipped(root, envs, providers_needed, device="cpu", backend=None) -> Dict[str, Dict[str, object]]:
    """{env: {provider name: LearnedHeuristic}} of the shipped models that exist, for the asked providers."""
    from tkheur.learning.heuristic import LearnedHeuristic

    out = {}
    cache = {}
    for env in envs:
        for prov in providers_needed:
            path = best_shipped(root, env) if prov == "learned" else None
            path = path or shipped_path(root, env, TARGET_OF_PROVIDER[prov])
            if not path.exists():  # a multi-environment model of that target that covers env
                path = next((p for p in multi_env_models(root, TARGET_OF_PROVIDER[prov]) if env in p[1]), (path, None))[0]
            if path.exists():
                if path not in cache:
                    cache[path] = LearnedHeuristic(path, device, **({"backend": backend} if backend else {}))
                out.setdefault(env, {})[prov] = cache[path]
    return out


__all__ = ["models_dir", "shipped_path", "multi_env_table", "cells_table", "export", "ship", "model_card", "load_shipped", "train_command", "gate_threshold",
           "update_gate", "GATE_MAPS", "GATE_MARGIN", "TARGET_OF_PROVIDER", "Shipped"]

