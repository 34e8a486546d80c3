"""Shipping a SaIL run (``python -m train --method sail``) as ``models/<env>-sail.pt`` with its card.

The run picked its round on the selection split (``best.pt``); shipping reads the validation split once,
for the figures it reports: sail-greedy beside optimal-greedy and euclid-greedy on the same maps.
"""

import shutil
from pathlib import Path
from typing import Optional

from tkheur.core.errors import FieldError
from tkheur.core.files import atomic_write_json, atomic_write_text
from tkheur.core.progress import LOG
from tkheur.grid.maps import data_dir, dataset_files, load_map
from tkheur.learning.checkpoint import CheckpointError, load_checkpoint
from tkheur.zoo.cards import sail_card, write_index
from tkheur.zoo.registry import sail_path
from tkheur.zoo.ship import Shipped

METHODS = ("optimal-greedy", "euclid-greedy", "sail-greedy")


def sail_figures(run: Path, ckpt: dict, summary, n_maps: int) -> dict:
    """The figures file of a shipped SaIL model: its run, pick and validation figures."""
    from tkheur.evaluation.protocol import summary_value

    cfg, best = ckpt["config"], ckpt.get("best") or {}
    value = lambda m, k: summary_value(summary, m, k)  # noqa: E731
    return {
        "name": f"{cfg['env']}-sail",
        "env": cfg["env"],
        "method": "sail",
        "run": str(run),
        "round": int(ckpt["step"]),
        "rounds": int(cfg["rounds"]),
        "states": int(best.get("states", 0)),
        "command": sail_command(cfg, run),
        "selection": {"sail_search_cost": best.get("selection_expansions"), "n_maps": int(cfg["val_maps"])},
        "eval": {
            "n_maps": n_maps,
            "sail_search_cost": value("sail-greedy", "search_cost_mean"),
            "optimal_search_cost": value("optimal-greedy", "search_cost_mean"),
            "euclid_search_cost": value("euclid-greedy", "search_cost_mean"),
            "sail_path_quality": value("sail-greedy", "path_quality_mean"),
            "optimal_path_quality": value("optimal-greedy", "path_quality_mean"),
            "sail_solved": value("sail-greedy", "n_solved"),
            "sail_search_ms_median": value("sail-greedy", "search_ms_median"),
            "sail_total_ms_median": value("sail-greedy", "total_ms_median"),
        },
    }


def sail_command(cfg: dict, run: Path) -> str:
    """The command that trains the run again (its fields that differ from the defaults)."""
    from dataclasses import fields

    from tkheur.learning.sail import SailConfig

    skip = {"out", "data_dir", "method"}
    parts = ["python -m train --method sail"]
    for f in fields(SailConfig):
        if f.name in skip or f.name not in cfg:
            continue
        if f.name == "env" or cfg[f.name] != f.default:
            parts.append(f"--{f.name.replace('_', '-')} {cfg[f.name]}")
    return " ".join(parts + [f"--out {run}"])


def ship_sail(run: Path, root: Path, data: Optional[str] = None, limit: Optional[int] = None, say=LOG.info):
    """Ship the SaIL run ``run`` (its folder or its ``best.pt``) into ``root`` as ``<env>-sail.pt``,
    ``.json`` and ``.md``, after evaluating it once on the validation split."""
    from tkheur.evaluation.protocol import METHODS as ALL
    from tkheur.evaluation.protocol import evaluate_maps, summarize
    from tkheur.learning.sail import SailModel

    run, root = Path(run), Path(root)
    src = run / "best.pt" if run.is_dir() else run
    ckpt = load_checkpoint(src)
    if ckpt["config"].get("method") != "sail":
        raise CheckpointError(f"{src}: not a SaIL run")
    dataset = data_dir(data)
    if dataset is None:
        raise FieldError("data_dir", "shipping evaluates on the real validation split; set $TKHEUR_DATA", "data_dir")
    env = ckpt["config"]["env"]
    files = dataset_files(dataset, env, "validation")[:limit]
    maps = [load_map(f) for f in files]
    rows = evaluate_maps(env, maps, [f.name for f in files], [ALL[m] for m in METHODS],
                         providers={"sail": SailModel(src)}, progress=False)  # fmt: skip
    fig = sail_figures(run if run.is_dir() else run.parent, ckpt, summarize(rows), len(files))
    root.mkdir(parents=True, exist_ok=True)
    dst = sail_path(root, env)
    tmp = dst.with_name(f".{dst.name}.tmp")
    shutil.copyfile(src, tmp)
    tmp.replace(dst)
    atomic_write_json(dst.with_suffix(".json"), fig)
    atomic_write_text(dst.with_suffix(".md"), sail_card(fig))

    write_index(root)
    say(f"ship {fig['name']}: {dst}, card {dst.with_suffix('.md')}")
    return Shipped(fig["name"], dst, dst.with_suffix(".md"), fig)
