"""The README's tables from the shipped models' figures: the glance table, the 32 learned cells
against the paper's ratios, the multi-environment models beside the per-env ones, and the seeds
behind the shipped models."""

import json
import math
from pathlib import Path
from typing import Optional, Tuple

from tkheur.evaluation.tables import markdown_table
from tkheur.grid.maps import ENVS
from tkheur.zoo.registry import best_shipped, multi_env_models, shipped_path


def glance_table(root) -> str:
    """The README's "Results at a glance": per env, its best shipped model's figures on the whole
    validation split (from the ``.json`` files ``python -m train.ship`` wrote) beside the paper's
    Learned (Sparse) ratio."""
    from tkheur.evaluation.tables import paper_tables

    paper = paper_tables()
    lines = [
        "| env | optimal-greedy | euclid-greedy | **learned-greedy (ours)** | ours / optimal | paper's "
        "Learned(Sparse) / optimal "
        "| model (steps) |",
        "|---|---|---|---|---|---|---|",
    ]
    for env in ENVS:
        path = best_shipped(root, env)
        if path is None:
            continue
        fig = json.loads(path.with_suffix(".json").read_text())
        e = fig["eval"]
        ps, po = (
            paper.get((env, "learned_sparse_greedy"), (math.nan,))[0],
            paper.get((env, "optimal_greedy"), (math.nan,))[0],
        )
        pr = "-" if math.isnan(ps) or math.isnan(po) else f"{ps / po:.3f}x"
        lines.append(
            f"| {env} | {e['optimal_search_cost']:,.0f} | {e['euclid_search_cost']:,.0f} | "
            f"**{e['learned_search_cost']:,.0f}** "
            f"| {e['learned_search_cost'] / e['optimal_search_cost']:.3f}x | {pr} "
            f"| [{fig['name']}](models/{fig['name']}.md) ({fig['step']}) |"
        )
    return "\n".join(lines)


ALTERNATING_GAPS_BAR = 1.5
"""The bar of alternating_gaps, which the paper's tables lack (issue 10)."""


CELL_COLUMNS = (
    ("learned-greedy", None, "learned_sparse_greedy"),
    ("learned-bd-greedy", "bd", "learned_bd_greedy"),
    ("learned-sparse-greedy", "sparse", "learned_sparse_greedy"),
    ("learned-sparse-td-greedy", "sparse-td", "learned_sparse_td_greedy"),
)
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
            row.append(f"{'**' if ok else ''}{ratio:.3f}x{'**' if ok else ''} ({bar:.2f}x)")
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
                lines = [
                    "| model | steps | env | this model | the env's own model (same target) | the env's "
                    "learned-greedy | paper (alternating_gaps: the 1.5x bar) |",
                    "|---|---|---|---|---|---|---|",
                ]
            for env in envs:
                if env not in by_env:
                    continue
                mine = _ratio_of(by_env[env])
                own = shipped_path(root, env, target).with_suffix(".json")
                best = best_shipped(root, env)
                own_r = _ratio_of(json.loads(own.read_text())["eval"]) if own.exists() else None
                best_r = (
                    _ratio_of(json.loads(best.with_suffix(".json").read_text())["eval"]) if best is not None else None
                )
                bar = _cell_bar(paper, env, column[target])
                cell = lambda r: "-" if r is None else f"{r:.3f}x"  # noqa: E731
                lines.append(
                    f"| {path.stem} | {f.get('step', '-')} | {env} | {cell(mine)} | {cell(own_r)} | {cell(best_r)} | "
                    f"{bar:.2f}x |"
                )
    return "\n".join(lines) if lines else None


def _ratio_of(e: dict) -> Optional[float]:
    """learned-greedy search cost / optimal-greedy's of one ``eval`` figures block."""
    try:
        return float(e["learned_search_cost"]) / float(e["optimal_search_cost"])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return None


GENERAL_BAR = 1.25
"""The general model's search cost may be at most this times the env's own shipped model's."""


def general_table(root, size: str = "paper") -> str:
    """Per env: the general model's validation search cost beside learned-greedy's (the env's best shipped
    model), both from their ``.json`` files, the ratio of the two against :data:`GENERAL_BAR`, and both
    paths. An empty string when no general model ships."""
    from tkheur.zoo.registry import general_path

    fig = general_path(root, size).with_suffix(".json")
    if not fig.exists():
        return ""
    by_env = json.loads(fig.read_text()).get("eval_by_env", {})
    head = ("env", "optimal-greedy", "learned-greedy (own model)", "general", "general / own", "path: own", "general")
    rows = []
    for env in ENVS:
        own = best_shipped(root, env)
        if env not in by_env or own is None:
            continue
        g, c = by_env[env], json.loads(own.with_suffix(".json").read_text())["eval"]
        r = g["learned_search_cost"] / c["learned_search_cost"]
        mark = f"**{r:.3f}x**" if r > GENERAL_BAR else f"{r:.3f}x"
        rows.append([env, f"{g['optimal_search_cost']:,.0f}", f"{c['learned_search_cost']:,.1f}",
                     f"{g['learned_search_cost']:,.1f}", mark, f"{c['learned_path_quality']:.1f}",
                     f"{g['learned_path_quality']:.1f}"])  # fmt: skip
    return markdown_table(head, rows)


def sail_table(root) -> str:
    """Per env with a shipped SaIL model: its validation figures beside learned-greedy's (the env's best
    shipped CNN), both from their ``.json`` files, the paper's SaIL ratio, and which one wins (the lower
    search cost)."""
    from tkheur.evaluation.tables import paper_tables
    from tkheur.zoo.registry import sail_path

    paper = paper_tables()
    lines = [
        "| env | optimal-greedy | learned-greedy | sail-greedy | sail / optimal | paper's SaIL / optimal "
        "| path: learned | sail | optimal | fewer expansions |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for env in ENVS:
        sp, cnn = sail_path(root, env), best_shipped(root, env)
        if not sp.with_suffix(".json").exists() or cnn is None:
            continue
        s = json.loads(sp.with_suffix(".json").read_text())["eval"]
        c = json.loads(cnn.with_suffix(".json").read_text())["eval"]
        ps, po = paper.get((env, "sail"), (math.nan,))[0], paper.get((env, "optimal_greedy"), (math.nan,))[0]
        pr = "-" if math.isnan(ps) or math.isnan(po) else f"{ps / po:.3f}x"
        win = "sail-greedy" if s["sail_search_cost"] < c["learned_search_cost"] else "learned-greedy"
        lines.append(
            f"| {env} | {s['optimal_search_cost']:,.0f} | {c['learned_search_cost']:,.0f} "
            f"| {s['sail_search_cost']:,.0f} "
            f"| {s['sail_search_cost'] / s['optimal_search_cost']:.3f}x | {pr} | {c['learned_path_quality']:.1f} "
            f"| {s['sail_path_quality']:.1f} | {s['optimal_path_quality']:.1f} | {win} |"
        )
    return "\n".join(lines)


SEEDS_FOLDER = "seeds"
"""The seeds records (``python -m train.seeds --out``) live in this folder of the models folder."""


def seed_records(root) -> list:
    """The seeds records in ``root``/seeds/*.json (``python -m train.seeds --out``), by file name."""
    return [json.loads(f.read_text()) for f in sorted((Path(root) / SEEDS_FOLDER).glob("*.json"))]


def seeds_table(root) -> Optional[str]:
    """The seeds behind the shipped models: one line per record in ``root``/seeds/*.json
    (:func:`tkheur.zoo.seeds.format_records`). None when there is none."""
    from tkheur.zoo.seeds import format_records

    return format_records(seed_records(root))


def seed_counts(root) -> dict:
    """{(env, target): number of seeds} of the seeds records in ``root``/seeds/*.json; a cell with no
    record stands on one run."""
    return {(r["env"], r["target"]): len(r["runs"]) for r in seed_records(root)}
