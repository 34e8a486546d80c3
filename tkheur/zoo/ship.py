"""Shipping a trained run: float16 export, the evaluation on the whole validation split, the
refusal to replace a better shipped model, and the files written under ``models/``.

A run folder of ``python -m train`` (model.pt + metrics.csv) -> :func:`export` (float16 weights,
no optimizer) -> ``models/<env>-<target>.pt`` -> :func:`ship` evaluates it on the whole validation
split beside optimal-greedy and euclid-greedy, checks that float16 costs nothing in search cost, and
writes ``<env>-<target>.json`` (the figures) and ``<env>-<target>.md`` (the model card). Sparse
models also get their entry in ``gate.json``.
"""

import json
import math
import os
from pathlib import Path
from typing import NamedTuple, Optional, Tuple

import numpy as np

from tkheur.core.errors import FieldError
from tkheur.core.files import atomic_write_json, atomic_write_text
from tkheur.core.progress import LOG
from tkheur.core.runtime import machine_info
from tkheur.evaluation.protocol import METHODS, Method, evaluate_files, summarize, summary_value
from tkheur.grid.maps import ENVS, FAMILIES, GENERAL, data_dir, dataset_files, parse_envs
from tkheur.learning.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from tkheur.learning.config import train_command
from tkheur.learning.runstate import read_metrics
from tkheur.zoo.backend import FP16_TOLERANCE, pick_backend
from tkheur.zoo.cards import model_card, write_index
from tkheur.zoo.gate import GATE_MAPS, update_gate
from tkheur.zoo.registry import GENERAL_NAME, multi_env_name, size_suffix


def export(ckpt: dict, fp16: bool = True) -> dict:
    """A shippable copy of a training checkpoint: eval weights only (float16 if ``fp16``), no optimizer."""
    weights = {k: (v.half() if fp16 and v.is_floating_point() else v.clone()) for k, v in ckpt["model"].items()}
    keep = {k: ckpt[k] for k in ("model_config", "step", "config", "metrics", "machine") if k in ckpt}
    return {**keep, "model": weights, "shipped": {"dtype": "float16" if fp16 else "float32"}}


class Shipped(NamedTuple):
    """What :func:`ship` wrote and measured."""

    name: str
    weights: Path
    card: Path
    figures: dict


def with_raw_batchnorm(ckpt: dict) -> dict:
    """``ckpt`` with its EMA weights' BatchNorm statistics replaced by the raw model's (what
    ``--ema-bn copy`` trains with): the comparison of the two choices on one run."""
    if "model_train" not in ckpt:
        raise CheckpointError("the checkpoint has no raw model (it trained without ema)", "raw_bn", "ema")
    model = dict(ckpt["model"])
    for k, v in ckpt["model_train"].items():
        if k.endswith(("running_mean", "running_var", "num_batches_tracked")):
            model[k] = v.clone()
    return {**ckpt, "model": model}


def _first(rows, method: str, n: int = GATE_MAPS) -> float:
    """Mean expanded vertices of ``method`` over its first ``n`` solved maps of ``rows`` (the gate's sample)."""
    vals = [r.expanded for r in rows if r.method == method and r.solvable and r.found][:n]
    return float(np.mean(vals)) if vals else math.nan


LEARNED_FIGURES = {
    "learned_search_cost": "search_cost_mean",
    "learned_path_quality": "path_quality_mean",
    "learned_solved": "n_solved",
    "cnn_ms_median": "cnn_ms_median",
}
"""The learned figures of an ``eval`` block that depend on the CNN backend (with ``first_learned``), and
the summary key each is read from. :func:`with_default_backend` keeps eager torch's beside the default
backend's as ``eager_<name without learned_>``."""


def learned_figures(rows, method: str, summary) -> dict:
    """The backend-dependent learned figures (:data:`LEARNED_FIGURES` and ``first_learned``) of ``method``
    from its ``rows`` and their ``summary``."""
    out = {k: summary_value(summary, method, key) for k, key in LEARNED_FIGURES.items()}
    return {**out, "first_learned": _first(rows, method)}


def eval_figures(rows, name: str, shipped: str, summary=None, split: str = "validation") -> dict:
    """The ``eval`` (or ``selection``) figures of one shipped model from its evaluation ``rows`` on
    ``split`` (one env's, or every env's; ``summary`` their summary if already made); ``shipped`` is the
    method of the weights that ship ("fp16" or "fp32")."""
    sm = summary if summary is not None else summarize([r._replace(env=name) for r in rows])

    def mean(method, key="search_cost_mean"):
        return summary_value(sm, method, key)

    return {
        "split": split,
        "n_maps": sum(1 for r in rows if r.method == "optimal-greedy"),
        "n_solvable": int(mean("optimal-greedy", "n_solvable")),
        **learned_figures(rows, shipped, sm),
        "fp32_search_cost": mean("fp32"),
        "fp16_search_cost": mean("fp16"),
        "fp32_path_quality": mean("fp32", "path_quality_mean"),
        "fp16_path_quality": mean("fp16", "path_quality_mean"),
        "optimal_search_cost": mean("optimal-greedy"),
        "optimal_path_quality": mean("optimal-greedy", "path_quality_mean"),
        "euclid_search_cost": mean("euclid-greedy"),
        "euclid_path_quality": mean("euclid-greedy", "path_quality_mean"),
        "first_maps": GATE_MAPS,
        "first_euclid": _first(rows, "euclid-greedy"),
        "first_optimal": _first(rows, "optimal-greedy"),
    }


DEFAULT_METHOD = "default"
"""The method name of the shipped weights under ``--cnn-backend auto`` in the ship's evaluation rows."""


def with_default_backend(block: dict, rows, backend: str) -> dict:
    """One ``eval`` figures block with its learned figures read under the default backend: ``rows`` are
    the shipped weights' rows under ``--cnn-backend auto`` (method :data:`DEFAULT_METHOD`, the maps of
    ``block``), ``backend`` what auto ran. The eager figures move to ``eager_*`` (on a block that has
    them already, they stay: a second reading replaces only the default backend's)."""
    out = dict(block)
    if "backend" not in block:  # the block's learned figures are eager torch's
        keys = [*LEARNED_FIGURES, "first_learned"]
        out.update({"eager_" + k.removeprefix("learned_"): block.get(k, math.nan) for k in keys})
    rows = [r for r in rows if r.method == DEFAULT_METHOD]
    sm = summarize([r._replace(env="all") for r in rows])
    return {**out, "backend": backend, **learned_figures(rows, DEFAULT_METHOD, sm)}


def default_backend_rows(weights: Path, files: dict, say=LOG.info) -> Tuple[list, str]:
    """(rows, backend): learned-greedy with the shipped ``weights`` under ``--cnn-backend auto`` (the
    backend recorded in the file) on ``files`` ({env: [map files]}), each env under its own query."""
    from tkheur.learning.heuristic import LearnedHeuristic

    h = LearnedHeuristic(weights, backend="auto")
    say(f"ship {Path(weights).name}: learned-greedy under {h.backend} on {sum(len(f) for f in files.values())} maps")
    rows = evaluate_files(files, [Method(DEFAULT_METHOD, "greedy", DEFAULT_METHOD)], {DEFAULT_METHOD: h})
    return rows, h.backend


def read_default_backend(figures: dict, rows, backend: str) -> dict:
    """``figures`` with every ``eval`` block (the whole split's, and each env's for a model of several)
    read under the default backend (:func:`with_default_backend`)."""
    out = dict(figures)
    out["eval"] = with_default_backend(figures["eval"], rows, backend)
    if figures.get("eval_by_env"):
        by_env = figures["eval_by_env"]
        out["eval_by_env"] = {
            e: with_default_backend(b, [r for r in rows if r.env == e], backend) for e, b in by_env.items()
        }
    return out


def train_figures(run: Path, ckpt: dict) -> dict:
    """The ``train`` figures of a shipped model: its command chain, schedule, data, wall time and
    the monitor's last figures at the shipped step (from the run's ``metrics.csv`` when there)."""
    cfg = ckpt["config"]
    mcsv = (run if run.is_dir() else run.parent) / "metrics.csv"  # beside model.pt
    metrics = read_metrics(mcsv, upto=math.inf)
    at_step = [r for r in metrics if int(r["step"]) == int(ckpt["step"])]  # best.pt: its own row, not the run's last
    last = at_step[-1] if at_step else metrics[-1] if metrics else dict(ckpt.get("metrics") or {})
    return {
        "command": train_command(cfg, ckpt.get("sessions")),
        "sessions": ckpt.get("sessions"),
        "schedule": ckpt.get("schedule"),
        "data": "the real train split ($TKHEUR_DATA)" if cfg.get("data_dir") is None else cfg["data_dir"],
        "wall_s": float(last.get("elapsed_s", math.nan)),
        "val_mae": float(last.get("val_mae", math.nan)),
        "val_search_cost_monitor": float(last.get("val_search_cost", math.nan)),
        "val_maps_monitor": int(cfg.get("val_maps", 0)),
        "selection": bool(cfg.get("selection", False)),  # monitored on the selection split (else validation)
        "machine": ckpt.get("machine"),
        "init": ckpt.get("init"),
    }


def _source(run: Path, root: Path, raw_bn: bool):
    """(checkpoint path, checkpoint) of the run to ship; with ``raw_bn`` a temporary copy under ``root``
    with the raw model's BatchNorm statistics (the caller deletes it)."""
    src = run / "model.pt" if run.is_dir() else run
    ckpt = load_checkpoint(src)
    if ckpt.get("shipped"):
        raise CheckpointError(f"{src}: is already a shipped model; ship a training checkpoint (runs/<name>/model.pt)")
    if raw_bn:
        ckpt = with_raw_batchnorm(ckpt)
        src = root / f".{src.parent.name}.rawbn.pt"
        save_checkpoint(src, ckpt)
    return src, ckpt


def _evaluate_precisions(name: str, src: Path, fp16_file: Path, files: dict, say, split: str = "validation") -> list:
    """Evaluation rows of optimal-greedy, euclid-greedy and the float32 and float16 weights (eager
    torch for both) on the validation ``files`` ({env: [map files]}), each env under its own query."""
    from tkheur.learning.heuristic import LearnedHeuristic

    providers = {"fp32": LearnedHeuristic(src, backend="eager"), "fp16": LearnedHeuristic(fp16_file, backend="eager")}
    methods = [
        METHODS["optimal-greedy"],
        METHODS["euclid-greedy"],
        Method("fp32", "greedy", "fp32"),
        Method("fp16", "greedy", "fp16"),
    ]
    say(f"ship {name}: evaluating float32 and float16 weights on {sum(len(f) for f in files.values())} {split} maps")
    return evaluate_files(files, methods, providers)


def shipped_figures(name: str, run: Path, ckpt: dict, envs, rows, summary, shipped: str, staged: Path, choice) -> dict:
    """The ``.json`` figures of a shipped model: what it is, how it trained, how it evaluated (over every
    map, and per env for a multi-environment model) and the backend choice."""
    cfg = ckpt["config"]
    selected = (
        "best.pt: the lowest monitoring search cost so far"
        if ckpt.get("eval_only")
        else "model.pt: the run's latest step"
    )
    by_env = {}
    if len(envs) > 1:
        by_env = {
            "envs": envs,
            "eval_by_env": {e: eval_figures([r for r in rows if r.env == e], name, shipped) for e in envs},
        }
    return {
        "name": name, "run": str(run), "env": cfg["env"], "target": cfg["target"], "step": int(ckpt["step"]),
        "model_size": cfg.get("model_size", "paper"),
        "dtype": "float16" if shipped == "fp16" else "float32", "selected": selected,
        "weights_bytes": staged.stat().st_size, "shipped_on": machine_info(), "cnn_backend": choice._asdict(),
        "train": train_figures(run, ckpt),
        "eval": eval_figures(rows, name, shipped, summary),  # the summary over every map, made for the fp16 choice
        **by_env,
    }  # fmt: skip


def shipped_name(env: str, target: str):
    """(the dataset envs a run of ``env`` is evaluated on at shipping, its shipped name without the size
    suffix): ``<env>-<target>`` for one env, ``all-<target>`` or ``a+b-<target>`` for several, and
    ``general`` for a run on every env and family (its figures come from the dataset's 8 envs; the
    families are measured by ``python -m eval --movingai``). A run with some families and not all has
    no shipped name."""
    envs = parse_envs(env, families=True)
    if set(envs) == set(GENERAL):
        return list(ENVS), GENERAL_NAME
    if any(e in FAMILIES for e in envs):
        raise FieldError("env", f"{env}: ship a run of one or more of the dataset's envs, or of general")
    return envs, (multi_env_name(envs, target) if len(envs) > 1 else f"{env}-{target}")


def ship(
    run: Path,
    root: Path,
    data: Optional[str] = None,
    limit: Optional[int] = None,
    say=LOG.info,
    raw_bn: bool = False,
    force: bool = False,
) -> Shipped:
    """Export ``run``/model.pt into ``root``, evaluate it on the selection and validation splits, write
    its card.

    Every choice is made on the selection split (the last tenth of the train maps, which no run trains
    on): float16 or float32, the CNN backend, and whether it replaces the shipped model. The validation
    split is read once, for the figures it reports. Nothing under ``root`` changes until the new model
    is known to be no worse than the one it would replace: when ``root`` already ships ``<name>`` with
    selection figures on the same maps and its search cost is lower, :class:`WorseThanShipped` is
    raised and every file is left as it was (``force`` replaces it anyway). ``raw_bn`` ships the EMA
    weights with the raw model's BatchNorm statistics (a measurement of ``--ema-bn copy`` against
    ``recompute``; ship it into another ``root``)."""
    run, root = Path(run), Path(root)
    root.mkdir(parents=True, exist_ok=True)
    dataset = data_dir(data)
    if dataset is None:
        raise FieldError(
            "data_dir", "shipping evaluates on the real validation split; pass data_dir or set $TKHEUR_DATA", "data_dir"
        )
    src, ckpt = _source(run, root, raw_bn)
    env, target = ckpt["config"]["env"], ckpt["config"]["target"]
    envs, name = shipped_name(env, target)
    name += size_suffix(ckpt["config"].get("model_size", "paper"))  # a student ships beside its teacher
    files = {e: dataset_files(dataset, e, "validation")[:limit] for e in envs}
    picks = {e: dataset_files(dataset, e, "selection")[:limit] for e in envs}
    n_picks = sum(len(f) for f in picks.values())
    dst, tmp16 = root / f"{name}.pt", root / f".{name}.fp16.pt"
    save_checkpoint(tmp16, export(ckpt, fp16=True))
    try:
        rows_sel = _evaluate_precisions(name, src, tmp16, picks, say, "selection")
        rows = _evaluate_precisions(name, src, tmp16, files, say)
    except BaseException:
        tmp16.unlink(missing_ok=True)
        raise
    finally:
        if raw_bn:
            src.unlink(missing_ok=True)
    summary = summarize([r._replace(env=name) for r in rows])  # over every map (of every env)
    picked = summarize([r._replace(env=name) for r in rows_sel])
    c32, c16 = summary_value(picked, "fp32", "search_cost_mean"), summary_value(picked, "fp16", "search_cost_mean")
    fp16 = c16 <= c32 * (1 + FP16_TOLERANCE)
    shipped = "fp16" if fp16 else "fp32"
    staged = tmp16  # the weights to ship, under a temporary name until every check has passed
    if not fp16:
        tmp16.unlink(missing_ok=True)
        staged = root / f".{name}.fp32.pt"
        save_checkpoint(staged, export(ckpt, fp16=False))
    try:
        cost = summary_value(picked, shipped, "search_cost_mean")
        refuse_if_worse(root, name, n_picks, cost, src, int(ckpt["step"]), force)
        eager_rows = [r for r in rows_sel if r.method == shipped]  # the staged weights under eager torch
        choice = pick_backend(staged, picks, eager_rows=eager_rows, say=say)
        rows_default, backend = default_backend_rows(staged, files, say)  # validation, as a user runs it
    except BaseException:
        staged.unlink(missing_ok=True)
        raise
    figures = shipped_figures(name, run, ckpt, envs, rows, summary, shipped, staged, choice)
    figures = read_default_backend(figures, rows_default, backend)
    figures["selection"] = eval_figures(rows_sel, name, shipped, picked, split="selection")
    os.replace(staged, dst)
    write_shipped_files(root, figures, run)
    say(
        f"ship {name}: {figures['dtype']} weights {dst} ({figures['weights_bytes'] / 1024:.0f} KiB), card "
        f"{root / (name + '.md')}"
    )
    return Shipped(name, dst, root / f"{name}.md", figures)


def write_shipped_files(root: Path, figures: dict, run: Path) -> None:
    """Beside the weights: the figures (``.json``), the learning curve (``.csv``, from the run), the
    card (``.md``), the gate entry of a per-env sparse model, and the index."""
    name = figures["name"]
    atomic_write_json(root / f"{name}.json", figures)
    mcsv = (run if run.is_dir() else run.parent) / "metrics.csv"
    if mcsv.exists():  # the learning curve travels with the weights (the report draws it)
        atomic_write_text(root / f"{name}.csv", mcsv.read_text())
    atomic_write_text(root / f"{name}.md", model_card(figures))
    paper_size = figures.get("model_size", "paper") == "paper"  # the gate holds the per-env paper-size models
    if figures["target"] == "sparse" and not figures.get("envs") and paper_size:
        update_gate(root, figures)
    write_index(root)


class WorseThanShipped(FieldError):
    """A run would replace a shipped model that has the lower search cost on the same maps."""


def refuse_if_worse(root: Path, name: str, n_maps: int, cost: float, src: Path, step: int, force: bool = False) -> None:
    """Raise :class:`WorseThanShipped` when ``root`` ships ``name`` with figures on ``n_maps``
    selection maps and a lower mean search cost than ``cost`` (the new model's on the same maps).
    Figures on other maps (another ``--limit``, or a model shipped before the selection split, which
    has none, or whose figures were read later on maps its run trained on: ``seen_in_training``) are
    not comparable and never block; nor does ``force``."""
    path = Path(root) / f"{name}.json"
    if force or not path.exists():
        return
    try:
        old = json.loads(path.read_text())["selection"]
        old_cost, old_maps = float(old["learned_search_cost"]), int(old["n_maps"])
    except (ValueError, KeyError, TypeError):
        return  # no readable figures: nothing to compare against
    if old.get("seen_in_training"):
        return  # its run trained on those maps: not comparable with a run that never saw them
    if old_maps == n_maps and cost > old_cost:
        raise WorseThanShipped(
            None,
            f"{src}: step {step} has search cost {cost:.1f} on the {n_maps} selection maps, worse than the shipped "
            f"{name} ({old_cost:.1f}, {path}); nothing was replaced (force ships it anyway)",
            "force",
        )
