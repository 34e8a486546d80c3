"""Model cards (``models/<name>.md``) and the index ``models/README.md``, from the figures files."""

import json
import math
from pathlib import Path

from tkheur.core.files import atomic_write_text
from tkheur.evaluation.tables import fmt_grouped as _f  # the report's number format
from tkheur.zoo.backend import FP16_TOLERANCE, BackendChoice

STUDENT_GFLOP = {"small": "0.28", "fast": "0.17"}
"""GFLOP at 224x224 of the student sizes (``tkheur.learning.model.gflops``; tests/test_learning.py)."""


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


def backend_line(c: dict) -> str:
    """The card's line on the CNN backend that ``--cnn-backend auto`` uses for this model."""
    from tkheur.learning.heuristic import BACKEND_TOLERANCE

    pct = 100 * (c["bf16_search_cost"] / c["eager_search_cost"] - 1) if c["eager_search_cost"] else math.nan
    return (
        f"- CNN backend under `--cnn-backend auto`: **{c['backend']}**. "
        f"{c.get('candidate', BackendChoice._field_defaults['candidate'])}'s search cost is "
        f"{_f(c['bf16_search_cost'], 1)} against eager's {_f(c['eager_search_cost'], 1)} ({pct:+.2f}%); it is chosen "
        f"when at most {100 * BACKEND_TOLERANCE:.0f}% above eager's, else "
        + (
            "the faster of the float32 backends (exact), timed at the ship"
            + (
                " (" + ", ".join(f"{b} {t:.2f} ms" for b, t in c["exact_ms"]) + " per 224x224 map)"
                if c["exact_ms"]
                else ""
            )
            + "."
            if "exact_ms" in c
            else "compile (exact)."
        )
        + (
            f" Per env too, for a model of several: its worst env, {c['worst_env']}, reads "
            f"{100 * (c['worst_env_ratio'] - 1):+.2f}%."
            if c.get("worst_env")
            else ""
        )
    )


def write_index(root: Path) -> Path:
    """``root``/README.md: one row per shipped model, from the figures files."""
    from tkheur.core.progress import format_seconds

    rows, sail = [], []
    for f in sorted(Path(root).glob("*.json")):
        if f.name == "gate.json":
            continue
        fig = json.loads(f.read_text())
        if fig.get("method") == "sail":
            e = fig["eval"]
            sail.append(
                f"| [{fig['name']}]({fig['name']}.md) | {fig['round']} of {fig['rounds']} "
                f"| {_f(e['sail_search_cost'], 1)} "
                f"| {e['sail_search_cost'] / e['optimal_search_cost']:.3f}x | "
                f"{e['sail_path_quality'] / e['optimal_path_quality']:.3f}x | {_f(e['euclid_search_cost'], 0)} |"
            )
            continue
        e, t = fig["eval"], fig["train"]
        r = e["learned_search_cost"] / e["optimal_search_cost"] if e["optimal_search_cost"] else math.nan
        pq = e["learned_path_quality"] / e["optimal_path_quality"] if e["optimal_path_quality"] else math.nan
        rows.append(
            f"| [{fig['name']}]({fig['name']}.md) | {fig['step']} | {format_seconds(t['wall_s'])} | "
            f"{_f(t['val_mae'], 2)} "
            f"| {_f(e['learned_search_cost'], 1)} | {r:.3f}x | {pq:.3f}x | {_f(e['euclid_search_cost'], 0)} | "
            f"{fig['dtype']} |"
        )
    text = "\n".join(
        [
            "# Shipped models",
            "",
            "One heuristic CNN per environment and training target, trained with `python -m train` on the real train "
            "split",
            "and evaluated on the whole validation split by `python -m train.ship` (which wrote this file, the "
            "cards, the",
            "`.json` figures, the `.csv` learning curves and `gate.json`, the CI thresholds). `python -m eval` uses "
            "these",
            "when no `--model` is given. Search cost: mean expanded vertices of learned-greedy; ratios to "
            "optimal-greedy.",
            "",
            "| model | steps | wall time | val MAE (cells) | search cost | / optimal | path / optimal | "
            "euclid-greedy | weights |",
            "|---|---|---|---|---|---|---|---|---|",
            *rows,
            "",
            *(
                [
                    "SaIL models (`python -m train --method sail`, shipped by `python -m train.ship`; sail-greedy's "
                    "search cost on the validation split):",
                    "",
                    "| model | round | search cost | / optimal | path / optimal | euclid-greedy |",
                    "|---|---|---|---|---|---|",
                    *sail,
                    "",
                ]
                if sail
                else []
            ),
        ]
    )
    path = Path(root) / "README.md"
    atomic_write_text(path, text)
    return path


def init_line(init: dict) -> str:
    """The card's line for a run started from another checkpoint's weights (``--init``)."""
    return (
        f"- Started from the weights of `{init['path']}` (sha256 {init['sha256'][:12]}, step {init['step']} of a "
        f"{init['env']} {init['target']} run), trained by: `{init['command']}`"
    )


def run_name(fig: dict) -> str:
    """The run folder's name of a shipped model (its ledger row), from the ``run`` it was shipped from."""
    run = Path(str(fig.get("run", fig["name"])))
    return run.parent.name if run.suffix == ".pt" else run.name


def _ratio(a, b) -> str:
    """``a / b`` as ``1.234x``; "-" when either is missing."""
    return "-" if not a or not b or math.isnan(a) or math.isnan(b) else f"{a / b:.3f}x"


def _path_ratio(e: dict):
    """Learned path length / optimal path length of an ``eval`` figures block (None when missing)."""
    lq, oq = e["learned_path_quality"], e["optimal_path_quality"]
    return lq / oq if lq and oq else None


def training_lines(fig: dict) -> list:
    """The card's Training section."""
    from tkheur.core.progress import format_seconds
    from tkheur.core.runtime import describe_machine

    t = fig["train"]
    machine = (
        describe_machine(t["machine"])
        if t.get("machine")
        else f"not recorded in the checkpoint; shipped on {describe_machine(fig.get('shipped_on') or {})}"
    )
    wall = format_seconds(t["wall_s"]) if t["wall_s"] == t["wall_s"] else "-"
    return [
        "## Training",
        "",
        f"- Command (with `TKHEUR_DATA` set to the dataset): `{t['command']}`",
        *([init_line(t["init"])] if t.get("init") else []),
        f"- Data: {t['data']}",
        f"- Steps: {fig['step']}; wall time {wall}",
        f"- Learning-rate schedule: {describe_schedule(t.get('schedule'))}",
        f"- Machine: {machine}",
        f"- Final monitoring MAE against the BD cost-to-go (first {t['val_maps_monitor']} "
        f"{'selection' if t.get('selection') else 'validation'} maps): "
        f"{_f(t['val_mae'], 2)} cells",
        "",
    ]


def evaluation_lines(fig: dict, paper: dict) -> list:
    """The card's Evaluation section: the table beside optimal-greedy, euclid-greedy and the paper."""
    e = fig["eval"]
    p_cost, p_path = paper.get((fig["env"], _paper_column(fig)), (math.nan, math.nan))
    p_opt = paper.get((fig["env"], "optimal_greedy"), (math.nan, math.nan))[0]
    tol = f"{100 * FP16_TOLERANCE:.0f}%"
    shipped = (
        f"float16 ships (it ships when at most {tol} above float32's search cost)."
        if fig["dtype"] == "float16"
        else f"float32 ships: float16 raised the search cost by more than {tol}."
    )
    if fig.get("eval_by_env"):
        title = (f"## Evaluation: validation split of {len(fig['envs'])} environments, {e['n_maps']} maps "
                 f"({e['n_solvable']} solvable)")  # fmt: skip
    else:
        title = f"## Evaluation: validation split, {e['n_maps']} maps ({e['n_solvable']} solvable)"
    return [
        title,
        "",
        "| method | search cost | path quality | search cost / optimal-greedy |",
        "|---|---|---|---|",
        f"| learned-greedy (this model, {fig['dtype']}{', ' + e['backend'] if e.get('backend') else ''}) "
        f"| {_f(e['learned_search_cost'], 1)} | "
        f"{_f(e['learned_path_quality'], 1)} | {_ratio(e['learned_search_cost'], e['optimal_search_cost'])} |",
        f"| optimal-greedy | {_f(e['optimal_search_cost'], 1)} | {_f(e['optimal_path_quality'], 1)} | 1.00x |",
        f"| euclid-greedy | {_f(e['euclid_search_cost'], 1)} | {_f(e['euclid_path_quality'], 1)} "
        f"| {_ratio(e['euclid_search_cost'], e['optimal_search_cost'])} |",
        f"| the paper's Learned ({fig['target']}), test split | {_f(p_cost)} | {_f(p_path)} "
        f"| {_ratio(p_cost, p_opt)} |",
        "",
        *([eager_line(e, fig["dtype"])] if e.get("backend") else []),
        f"- float32 weights{' under eager torch' if e.get('backend') else ''}: search cost "
        f"{_f(e['fp32_search_cost'], 1)}, path {_f(e['fp32_path_quality'], 1)}; "
        f"float16: {_f(e['fp16_search_cost'], 1)}, path {_f(e['fp16_path_quality'], 1)}. " + shipped,
        *([backend_line(fig["cnn_backend"])] if fig.get("cnn_backend") else []),
        *([selection_line(fig["selection"])] if fig.get("selection") else []),
        f"- Path quality is the path length in cells; this model's paths are {_f(_path_ratio(e), 3)}x the optimal "
        f"length. It solved {e['learned_solved']} of {e['n_solvable']} solvable maps.",
        "- Timings are in RESULTS.md, measured on an otherwise idle machine.",
        f"- First {e['first_maps']} maps (the CI gate's sample): learned {_f(e['first_learned'], 1)}, euclid "
        f"{_f(e['first_euclid'], 1)}, optimal {_f(e['first_optimal'], 1)}.",
        "",
    ]


def eager_line(e: dict, dtype: str) -> str:
    """The card's line on the shipped weights under eager torch, beside the default backend's figure
    that the table gives (``python -m eval``'s, under ``--cnn-backend auto``)."""
    pct = 100 * (e["learned_search_cost"] / e["eager_search_cost"] - 1) if e.get("eager_search_cost") else math.nan
    return (
        f"- The table's figure is the default backend's (`--cnn-backend auto` ran {e['backend']}), the one "
        f"`python -m eval` gives. Under eager torch (`--cnn-backend eager`) the {dtype} weights read search cost "
        f"{_f(e['eager_search_cost'], 1)} ({_ratio(e['eager_search_cost'], e['optimal_search_cost'])}), path "
        f"{_f(e['eager_path_quality'], 1)}: the default backend is {pct:+.2f}% against eager."
    )


def selection_line(sel: dict) -> str:
    """The card's line on the selection split, where float16, the backend and the ship were decided (for
    a model shipped before the split, read later on maps its run trained on: what learned-greedy's choice
    of target reads)."""
    if sel.get("seen_in_training"):
        return (
            f"- Selection split ({sel['n_maps']} maps, the last tenth of the train maps): this model's run trained "
            "on them (it was shipped before the split), so they are not held out for it. Read after its ship "
            "(`python -m train.ship --selection-figures`) for learned-greedy's choice among the env's targets, "
            f"which compares selection figures: learned-greedy (eager torch) {_f(sel['learned_search_cost'], 1)} "
            f"against optimal-greedy's {_f(sel['optimal_search_cost'], 1)} "
            f"({_ratio(sel['learned_search_cost'], sel['optimal_search_cost'])})."
        )
    return (
        f"- Selection split ({sel['n_maps']} maps, the last tenth of the train maps, never trained on), where "
        f"float16, the backend and the ship were decided: learned-greedy (eager torch) "
        f"{_f(sel['learned_search_cost'], 1)} against optimal-greedy's {_f(sel['optimal_search_cost'], 1)} "
        f"({_ratio(sel['learned_search_cost'], sel['optimal_search_cost'])}). The validation figures above were "
        "read once, after."
    )


def _paper_column(fig: dict) -> str:
    return f"learned_{fig['target'].replace('-', '_')}_greedy"


def per_env_lines(fig: dict, paper: dict) -> list:
    """A multi-environment model's section: every env it serves, beside the paper's ratio."""
    lines = [
        "## Per environment",
        "",
        f"`python -m eval --model models/{fig['name']}.pt` serves each of these envs with this one model.",
        "",
        "| env | maps | learned-greedy | optimal-greedy | / optimal | path / optimal | the paper's Learned "
        f"({fig['target']}) / optimal |",
        "|---|---|---|---|---|---|---|",
    ]
    for env, x in fig["eval_by_env"].items():
        pc = paper.get((env, _paper_column(fig)), (math.nan,))[0]
        po = paper.get((env, "optimal_greedy"), (math.nan,))[0]
        lines.append(
            f"| {env} | {x['n_maps']} | {_f(x['learned_search_cost'], 1)} | {_f(x['optimal_search_cost'], 1)} "
            f"| {_ratio(x['learned_search_cost'], x['optimal_search_cost'])} | {_f(_path_ratio(x), 3)}x "
            f"| {_ratio(pc, po)} |"
        )
    return lines + [""]


def sail_card(fig: dict) -> str:
    """The Markdown card of a shipped SaIL model."""
    e, s = fig["eval"], fig["selection"]
    ratio = e["sail_search_cost"] / e["optimal_search_cost"] if e["optimal_search_cost"] else float("nan")
    return "\n".join(
        [
            f"# {fig['name']}",
            "",
            f"SaIL (Bhardwaj et al. 2017) for {fig['env']}, trained by DAgger under this project's protocol "
            "(`tkheur.learning.sail`): an MLP of per-vertex features, called by Algorithm 1 once per expansion.",
            "",
            f"- Command (with `TKHEUR_DATA` set to the dataset): `{fig['command']}`",
            f"- Pick: round {fig['round']} of {fig['rounds']} ({fig['states']:,} aggregated states), the fewest "
            f"expansions on the first {s['n_maps']} selection maps: {s['sail_search_cost']:,.1f}.",
            f"- Validation ({e['n_maps']} maps, read once): search cost {e['sail_search_cost']:,.1f} "
            f"({ratio:.3f}x optimal-greedy's {e['optimal_search_cost']:,.1f}; "
            f"euclid-greedy {e['euclid_search_cost']:,.1f}), "
            f"path {e['sail_path_quality']:.1f} (optimal {e['optimal_path_quality']:.1f}), "
            f"{e['sail_solved']} solved; search {e['sail_search_ms_median']:.1f} ms median (CPU).",
            f"- Evaluate: `python -m eval --methods sail-greedy,optimal-greedy --envs {fig['env']}`",
            "",
        ]
    )


def model_card(fig: dict) -> str:
    """The Markdown model card of one shipped model, from its figures (a SaIL model's:
    :func:`sail_card`)."""
    from tkheur.evaluation.tables import paper_tables

    if fig.get("method") == "sail":
        return sail_card(fig)

    paper = paper_tables()
    size = fig.get("model_size", "paper")
    uses = (
        " for `learned-greedy` and `learned-sparse-greedy`."
        if fig["target"] == "sparse"
        else f" for `learned-{fig['target']}-greedy`."
    )
    lines = [
        f"# Model card: {fig['name']}",
        "",
        f"The `{fig['target']}` heuristic CNN of the `{fig['env']}` environment, {fig['step']} steps, "
        f"{fig['dtype']} weights ({fig['weights_bytes'] / 1024:.0f} KiB). "
        + (
            "The model of any map (docs/general.md), trained on the 8 envs and the generated families: "
            "`python -m eval --movingai DIR` uses it by default for `learned-greedy`, and `python -m eval --model "
            f"models/{fig['name']}.pt` serves every env with it."
            if fig["env"] == "general"
            else f"A student (`--model-size {size}`, {STUDENT_GFLOP.get(size, '?')} GFLOP at 224x224): "
            f"`python -m eval --model-size {size}` uses it" + uses
            if size != "paper"
            else "`python -m eval` uses it by default" + uses
        ),
        "",
        *training_lines(fig),
        *evaluation_lines(fig, paper),
        "Reproduce the evaluation figures from the shipped file alone (with `TKHEUR_DATA` set to the dataset):",
        "",
        "```bash",
        f"python -m eval --envs {','.join(fig.get('envs') or [fig['env']])} --methods optimal-greedy,euclid-greedy,"
        f"learned-greedy --model models/{fig['name']}.pt"
        + ("" if fig["eval"].get("backend") else " --cnn-backend eager"),
        "```",
        "",
        f"The run behind it is the row `{run_name(fig)}` of `checkpoints/LEDGER.md`.",
        "",
    ]
    if fig.get("eval_by_env"):
        lines += per_env_lines(fig, paper)
    return "\n".join(lines)


def rewrite_cards(root: Path) -> list:
    """Render every card under ``root`` again from its figures file (``<name>.json``), and the index.
    Each model's training command chain is rebuilt first from the config in its weights file and the
    sittings in its figures (:func:`tkheur.learning.config.train_command`), and written back to both."""
    from tkheur.core.files import atomic_write_json
    from tkheur.learning.checkpoint import load_checkpoint
    from tkheur.learning.config import train_command

    cards = []
    for f in sorted(Path(root).glob("*.json")):
        if f.name == "gate.json":
            continue
        fig = json.loads(f.read_text())
        weights = f.with_suffix(".pt")
        if weights.exists() and "train" in fig:
            command = train_command(load_checkpoint(weights)["config"], fig["train"].get("sessions"))
            if command != fig["train"].get("command"):
                fig["train"]["command"] = command
                atomic_write_json(f, fig)
        card = f.with_suffix(".md")
        atomic_write_text(card, model_card(fig))
        cards.append(card)
    write_index(root)
    return cards
