"""The results report: ``python -m eval ... --report DIR`` writes DIR/report.md and PNG figures.

results.json -> tables in the paper's layout (ours, the paper's, ratios to optimal-greedy) ->
figures (the paper's Fig. 4 best/worst maps, learning curves, search cost per map) -> report.md.
Every file is written atomically. Needs matplotlib (``pip install -e .[report]``).
"""

import io
import math
import platform
import shlex
from pathlib import Path
from typing import List, Optional

import numpy as np

from tkheur.core.files import atomic_write_bytes, atomic_write_text
from tkheur.core.runtime import describe_machine, machine_info
from tkheur.evaluation.protocol import METHODS
from tkheur.evaluation.tables import fmt_grouped, format_timing, paper_tables
from tkheur.learning.runstate import read_metrics

ENV_TITLES = {
    "shifting_gaps": "Shifting gap",
    "bugtrap_forest": "Bugtrap and Forest",
    "forest": "Forest",
    "gaps_and_forest": "Gaps and Forest",
    "single_bugtrap": "Single Bugtrap",
    "mazes": "Mazes",
    "multiple_bugtraps": "Multiple Bugtraps",
    "alternating_gaps": "Alternating gaps",
}
PAPER_ENV_ORDER = [
    "shifting_gaps",
    "bugtrap_forest",
    "forest",
    "gaps_and_forest",
    "single_bugtrap",
    "mazes",
    "multiple_bugtraps",
    "alternating_gaps",
]


_fmt = fmt_grouped  # the report's number format (tkheur.evaluation.tables)


def _ratio(x, base):
    if x is None or base is None or any(isinstance(v, float) and math.isnan(v) for v in (x, base)) or not base:
        return "-"
    return f"{x / base:.3f}x"


def _cell(row, paper_pair, evaluated: bool = False) -> tuple:
    """(ours search cost, ours path, ours evaluated, paper cost, paper path) of one table cell; nan where
    ``row`` (a summary row) is missing, and for ``evaluated`` unless asked for."""
    ours = lambda k: row[k] if row else math.nan  # noqa: E731
    return (ours("search_cost_mean"), ours("path_quality_mean"), ours("evaluated_mean") if evaluated else math.nan,
            paper_pair[0], paper_pair[1])  # fmt: skip


def table_rows(results: dict, learned_targets: dict):
    """{env: {column: (ours search cost, ours path, ours evaluated, paper cost, paper path)}} for Tables 1 and 2."""
    paper = paper_tables()
    by = {(r["env"], r["method"]): r for r in results["results"]}
    envs = [e for e in PAPER_ENV_ORDER if any(k[0] == e for k in by)]
    out = {}
    for env in envs:
        cols = {}
        for col, method in (("optimal", "optimal-greedy"), ("euclid", "euclid-greedy"), ("astar", "euclid-astar")):
            r = by.get((env, method))
            p = paper.get((env, METHODS[method].paper_column), (math.nan, math.nan))
            cols[col] = _cell(r, p, evaluated=True)
        r = by.get((env, "learned-greedy"))
        target = learned_targets.get(env)
        for t in ("bd", "sparse", "sparse_td"):
            p = paper.get((env, f"learned_{t}_greedy"), (math.nan, math.nan))
            own = by.get((env, f"learned-{t.replace('_', '-')}-greedy"))  # a method run for this target
            if own is None and r is not None and target is not None and target.replace("-", "_") == t:
                own = r  # learned-greedy's model has this target
            cols[f"learned_{t}"] = _cell(own, p)
        cols["sail"] = _cell(by.get((env, "sail-greedy")), paper.get((env, "sail"), (math.nan, math.nan)))
        # Table 2's Learned: learned-greedy itself (whichever model serves it), beside the paper's figure
        # for its model's target
        t = (target or "sparse").replace("-", "_")
        p = paper.get((env, f"learned_{t}_greedy"), (math.nan, math.nan))
        cols["learned"] = _cell(r, p)
        cols["learned_target"] = target
        out[env] = cols
    return out


def _seeds(seeds: dict, env: str, target: str) -> int:
    """How many seeds stand behind the cell of (``env``, ``target``): a seeds record's count, else 1."""
    return int(seeds.get((env, target), 1))


def format_table2(rows, seeds: Optional[dict] = None) -> str:
    """Table 2 (one row per env); with ``seeds`` ({(env, target): n}, :func:`tkheur.zoo.tables.seed_counts`)
    the Learned cell names how many seeds stand behind its model."""
    head = (
        "| env | Optimal | Euclid | Learned (paper: same target) | A* Euclid (exp / eval) | SaIL (sail-greedy) "
        "| path: Optimal | Euclid | Learned | SaIL |\n"
        "|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for env, c in rows.items():
        o, e, a = c["optimal"], c["euclid"], c["astar"]
        lr = c["learned"]
        sa = c["sail"]
        cell = lambda v, ref, paper: f"{_fmt(v)} ({_fmt(paper)}) {_ratio(v, ref)}"  # noqa: E731
        target = c.get("learned_target")
        which = f" [{target}]" if target else ""
        if seeds is not None and target:
            n = _seeds(seeds, env, target)
            which = f" [{target}, {n} seed{'s' if n > 1 else ''}]"
        lines.append(
            f"| {ENV_TITLES.get(env, env)} | {_fmt(o[0])} ({_fmt(o[3])}) | {cell(e[0], o[0], e[3])} | "
            f"{cell(lr[0], o[0], lr[3])}{which} "
            f"| {_fmt(a[0])} / {_fmt(a[2])} ({_fmt(a[3])}) | {cell(sa[0], o[0], sa[3])} "
            f"| {_fmt(o[1], 1)} ({_fmt(o[4])}) | "
            f"{_fmt(e[1], 1)} ({_fmt(e[4])}) "
            f"| {_fmt(lr[1], 1)} ({_fmt(lr[4])}) | {_fmt(sa[1], 1)} ({_fmt(sa[4])}) |"
        )
    return "\n".join(lines)


def format_table1(rows, seeds: Optional[dict] = None) -> str:
    """Table 1 (one row per env); with ``seeds`` ({(env, target): n}) a last column gives how many seeds
    stand behind each of its three cells."""
    head = (
        "| env | Learned(BD) | Learned(Sparse) | Learned(Sparse+TD) | path: BD | Sparse | Sparse+TD |"
        + (" seeds: BD / Sparse / Sparse+TD |" if seeds is not None else "")
        + "\n|---|---|---|---|---|---|---|"
        + ("---|" if seeds is not None else "")
    )
    lines = [head]
    for env, c in rows.items():
        o = c["optimal"][0]
        cells = [
            f"{_fmt(c[k][0])} ({_fmt(c[k][3])}) {_ratio(c[k][0], o)}"
            for k in ("learned_bd", "learned_sparse", "learned_sparse_td")
        ]
        paths = [f"{_fmt(c[k][1], 1)} ({_fmt(c[k][4])})" for k in ("learned_bd", "learned_sparse", "learned_sparse_td")]
        if seeds is not None:
            paths.append(" / ".join(str(_seeds(seeds, env, t)) for t in ("bd", "sparse", "sparse-td")))
        lines.append(f"| {ENV_TITLES.get(env, env)} | " + " | ".join(cells + paths) + " |")
    return "\n".join(lines)


def _save_fig(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def fig_search_cost_per_map(results: dict, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = [e for e in PAPER_ENV_ORDER if any(r["env"] == e for r in results["maps"])]
    methods = []
    for r in results["maps"]:
        if r["method"] not in methods:
            methods.append(r["method"])
    n = len(envs)
    cols = 2 if n > 1 else 1
    fig, axes = plt.subplots(
        (n + cols - 1) // cols, cols, figsize=(6 * cols, 3.2 * ((n + cols - 1) // cols)), squeeze=False
    )
    from tkheur.core.recording import method_color

    for ax, env in zip(axes.flat, envs):
        for m in methods:
            rs = [r for r in results["maps"] if r["env"] == env and r["method"] == m and r["solvable"] and r["found"]]
            if rs:
                ax.plot(
                    range(len(rs)),
                    [r["expanded"] for r in rs],
                    ".",
                    ms=4,
                    label=m,
                    color=np.array(method_color(m)) / 255,
                )
        ax.set_yscale("log")
        ax.set_title(ENV_TITLES.get(env, env))
        ax.set_xlabel("map (solved, in order)")
        ax.set_ylabel("search cost")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "search_cost_per_map.png"
    _save_fig(fig, path)
    plt.close(fig)
    return path


def _setting(method: str, proto: dict) -> str:
    """The setting a method ran with, from the protocol (TD sweeps, focal bound, WA* weight)."""
    if method in ("learned-td-greedy", "euclid-td-greedy"):  # not learned-sparse-td-greedy: a training target
        return f" (K={proto.get('td_sweeps')}, {proto.get('td_kind', 'jacobi')})"
    if method == "learned-focal":
        return f" (w={proto.get('focal_w')})"
    if method == "learned-wastar":
        return f" (w={proto.get('weight')})"
    return ""


def pareto_points(results: dict) -> dict:
    """{env: [(method, mean search cost / optimal-greedy's, mean path / optimal path)]} over the maps
    every listed method solved (means of per-map ratios), for the search-cost / path-quality figure."""
    by = {}
    for r in results["maps"]:
        by.setdefault((r["env"], r["map"]), {})[r["method"]] = r
    out = {}
    for env in [e for e in PAPER_ENV_ORDER if any(k[0] == e for k in by)]:
        maps = [v for (e, _), v in by.items() if e == env and "optimal-greedy" in v and v["optimal-greedy"]["solvable"]]
        methods = list(dict.fromkeys(m for v in maps for m in v))
        pts = []
        for m in methods:
            pairs = [
                (
                    v[m]["expanded"] / max(v["optimal-greedy"]["expanded"], 1),
                    v[m]["path_quality"] / v[m]["optimal_cost"],
                )
                for v in maps
                if m in v and v[m]["found"]
            ]
            if pairs:
                pts.append((m, float(np.mean([a for a, _ in pairs])), float(np.mean([b for _, b in pairs]))))
        out[env] = pts
    return out


def fig_pareto(results: dict, out: Path):
    """Per env: mean search cost over optimal-greedy's (log) against mean path suboptimality, one
    point per method (and its setting)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tkheur.core.recording import method_color

    pts = pareto_points(results)
    envs = list(pts)
    cols = 2 if len(envs) > 1 else 1
    rows_n = (len(envs) + cols - 1) // cols
    fig, axes = plt.subplots(rows_n, cols, figsize=(6 * cols, 3.4 * rows_n), squeeze=False)
    proto = results.get("protocol", {})
    for ax, env in zip(axes.flat, envs):
        for m, cost, path in pts[env]:
            ax.plot(path, cost, "o", ms=6, color=np.array(method_color(m)) / 255)
            ax.annotate(m + _setting(m, proto), (path, cost), fontsize=6, xytext=(4, 2), textcoords="offset points")
        ax.set_yscale("log")
        ax.set_title(ENV_TITLES.get(env, env))
        ax.set_xlabel("path / optimal (mean)")
        ax.set_ylabel("search cost / optimal-greedy's (mean)")
    for ax in list(axes.flat)[len(envs) :]:
        ax.axis("off")
    fig.tight_layout()
    path = out / "pareto.png"
    _save_fig(fig, path)
    plt.close(fig)
    return path


def fig_learning_curves(csvs: dict, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.6))
    for label, path in csvs.items():
        rows = read_metrics(Path(path), upto=math.inf)
        steps = [r["step"] for r in rows]
        a.plot(steps, [r.get("val_mae", math.nan) for r in rows], label=label)
        b.plot(steps, [r.get("val_search_cost", math.nan) for r in rows], label=label)
    a.set_title("validation MAE vs BD cost-to-go (cells)")
    b.set_title("learned-greedy search cost (monitoring maps)")
    b.set_yscale("log")
    for ax in (a, b):
        ax.set_xlabel("step")
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "learning_curves.png"
    _save_fig(fig, path)
    plt.close(fig)
    return path


def fig_best_worst(env, picks, out: Path):
    """The paper's Fig. 4 for one env: heuristic map and the paths of euclid, learned and optimal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tkheur.core.recording import method_color

    fig, axes = plt.subplots(len(picks), 2, figsize=(8, 4 * len(picks)), squeeze=False)
    for row, (kind, free, h, paths) in enumerate(picks):
        ax_h, ax_p = axes[row]
        shown = np.where(free, h, np.nan)
        ax_h.imshow(shown, cmap="viridis")
        ax_h.set_title(f"{kind}: learned heuristic")
        ax_p.imshow(free, cmap="gray", vmin=0, vmax=1)
        for method, (path, cost) in paths.items():
            if len(path):
                ax_p.plot(
                    path[:, 1],
                    path[:, 0],
                    "-",
                    lw=1.5,
                    color=np.array(method_color(method)) / 255,
                    label=f"{method}: {cost}",
                )
        ax_p.legend(fontsize=7, loc="lower left")
        ax_p.set_title(f"{kind}: paths (legend: search cost)")
        for ax in (ax_h, ax_p):
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(ENV_TITLES.get(env, env))
    fig.tight_layout()
    path = out / f"best_worst_{env}.png"
    _save_fig(fig, path)
    plt.close(fig)
    return path


def report_paths(target):
    """(report file, figures folder) of ``--report``: DIR gives DIR/report.md and DIR; FILE.md gives
    FILE.md and <file>_figures/ beside it."""
    t = Path(target)
    if t.suffix.lower() == ".md":
        return t, t.parent / f"{t.stem.lower()}_figures"
    return t / "report.md", t


def format_targets(rows) -> str:
    """The issue's targets per env: learned(sparse) / optimal-greedy search cost against the paper's
    ratio and 1.3, and path length against 1.1x optimal."""
    head = (
        "| env | ours: Sparse / Optimal | paper: Sparse / Optimal | at most the paper's | at most 1.3 | path / "
        "optimal path | within 1.1x |\n"
        "|---|---|---|---|---|---|---|"
    )
    lines = [head]
    ok = lambda b: "yes" if b else "no"  # noqa: E731
    for env, c in rows.items():
        o, lr = c["optimal"], c["learned_sparse"]
        if math.isnan(lr[0]) or math.isnan(o[0]):
            continue
        ours, paper = lr[0] / o[0], lr[3] / o[3] if o[3] else math.nan
        pq = lr[1] / o[1]
        vs_paper = "-" if math.isnan(paper) else ok(ours <= paper)
        lines.append(
            f"| {ENV_TITLES.get(env, env)} | {ours:.3f} | {_fmt(paper, 3)} | {vs_paper} | {ok(ours <= 1.3)} | "
            f"{pq:.3f} | {ok(pq <= 1.1)} |"
        )
    return "\n".join(lines)


def format_spread(results: dict, methods=None) -> str:
    """Per-map spread of each learned method's search cost (sail-greedy's too; or of ``methods``) over
    optimal-greedy's on the same map."""
    by = {}
    for r in results["maps"]:
        by.setdefault((r["env"], r["map"]), {})[r["method"]] = r
    ran = dict.fromkeys(r["method"] for r in results["maps"])
    methods = (
        [m for m in ran if m.startswith(("learned", "sail"))] if methods is None else [m for m in methods if m in ran]
    )
    lines = [
        "| env | method | maps | median ratio | 90th percentile | max | within 1.3x | share of expansions on the "
        "worst 10% |",
        "|---|---|---|---|---|---|---|---|",
    ]
    envs = [e for e in PAPER_ENV_ORDER if any(k[0] == e for k in by)]
    for env in envs:
        for m in methods:
            pairs = [
                (v[m]["expanded"], v["optimal-greedy"]["expanded"])
                for (e, _), v in by.items()
                if e == env and m in v and "optimal-greedy" in v and v[m]["solvable"] and v[m]["found"]
            ]
            if not pairs:
                continue
            cost = np.array([a for a, _ in pairs], float)
            ratio = cost / np.maximum([b for _, b in pairs], 1)
            k = max(1, len(cost) // 10)
            worst = np.sort(cost)[-k:].sum() / cost.sum()
            lines.append(
                f"| {ENV_TITLES.get(env, env)} | {m} | {len(cost)} | {np.median(ratio):.2f} | "
                f"{np.percentile(ratio, 90):.2f} "
                f"| {ratio.max():.1f} | {100 * (ratio <= 1.3).mean():.0f}% | {100 * worst:.0f}% |"
            )
    return "\n".join(lines)


ROBUST_METHODS = ("learned-td-greedy", "euclid-td-greedy", "learned-focal", "learned-wastar")


def format_robust(results: dict) -> str:
    """Per env and repaired-heuristic method: mean search cost / optimal-greedy's, the worst map's
    ratio, and mean path / optimal, over the maps both solved ("" when no such method ran)."""
    by = {}
    for r in results["maps"]:
        by.setdefault((r["env"], r["map"]), {})[r["method"]] = r
    methods = [m for m in ROBUST_METHODS if any(r["method"] == m for r in results["maps"])]
    if not methods:
        return ""
    proto = results.get("protocol", {})
    lines = [
        "| env | method | maps | search cost / optimal-greedy (mean) | worst map | path / optimal (mean) |",
        "|---|---|---|---|---|---|",
    ]
    for env in [e for e in PAPER_ENV_ORDER if any(k[0] == e for k in by)]:
        for m in methods:
            rs = [
                v
                for (e, _), v in by.items()
                if e == env and m in v and "optimal-greedy" in v and v[m]["solvable"] and v[m]["found"]
            ]
            if not rs:
                continue
            cost = np.array([v[m]["expanded"] for v in rs], float)
            opt = np.array([max(v["optimal-greedy"]["expanded"], 1) for v in rs], float)
            path = np.array([v[m]["path_quality"] / v[m]["optimal_cost"] for v in rs])
            lines.append(
                f"| {ENV_TITLES.get(env, env)} | {m}{_setting(m, proto)} | {len(rs)} | {cost.mean() / opt.mean():.3f}x "
                f"| {(cost / opt).max():.3f}x | {path.mean():.3f}x |"
            )
    return "\n".join(lines)


def format_models(models: dict) -> str:
    """The checkpoints behind the learned columns (paths relative to the working folder when inside it)."""
    lines = ["| env | model | target | steps | CNN backend |", "|---|---|---|---|---|"]
    for env, ms in models.items():
        for m in ms:
            p = Path(m["path"]).resolve()
            shown = p.relative_to(Path.cwd().resolve()) if Path.cwd().resolve() in p.parents else p
            lines.append(f"| {env} | `{shown}` | {m['target']} | {m['step']} | {m.get('cnn_backend', '-')} |")
    return "\n".join(lines)


class ExtremeMaps:
    """The best and the worst map of each env by learned-greedy / euclid-greedy search cost, kept
    while eval runs (feed it each ``MapOutcome``), for the paper's Fig. 4: the report draws the
    heuristics and paths that evaluation produced, under its own protocol, and searches nothing."""

    def __init__(self):
        self.best, self.worst = {}, {}  # env -> (ratio, name, free, learned h, {method: (path, expanded)})

    def update(self, o) -> None:
        res = o.results
        if "learned-greedy" not in res or "euclid-greedy" not in res or "learned" not in o.heuristics:
            return
        ratio = res["learned-greedy"].expanded / max(res["euclid-greedy"].expanded, 1)
        paths = {
            m: (res[m].path, res[m].expanded) for m in ("euclid-greedy", "learned-greedy", "optimal-greedy") if m in res
        }
        entry = (ratio, o.name, o.free, o.heuristics["learned"], paths)
        if o.env not in self.best or ratio < self.best[o.env][0]:
            self.best[o.env] = entry
        if o.env not in self.worst or ratio > self.worst[o.env][0]:
            self.worst[o.env] = entry

    def picks(self) -> dict:
        """{env: [(title, free, learned h, paths)]}: the best map, then the worst."""
        return {
            env: [
                (f"{kind} ({e[1]})", e[2], e[3], e[4])
                for kind, e in (("best", self.best[env]), ("worst", self.worst[env]))
            ]
            for env in self.best
        }


def draw_figures(results: dict, out: Path, extra_csvs, extremes: Optional[ExtremeMaps]) -> list:
    """The report's PNGs under ``out``: search cost per map, the Pareto plot, the learning curves of
    ``extra_csvs`` (``[LABEL=]PATH`` each) and Fig. 4's best and worst maps of ``extremes``."""
    figures = [fig_search_cost_per_map(results, out), fig_pareto(results, out)]
    csvs = {}
    for spec in extra_csvs:
        label, sep, path = spec.partition("=")
        csvs[label if sep else Path(spec).parent.name] = Path(path if sep else spec)
    if csvs:
        figures.append(fig_learning_curves(csvs, out))
    # Fig. 4: best and worst maps by the learned / euclid search-cost ratio, as evaluation ran them
    for env, picks in (extremes.picks() if extremes is not None else {}).items():
        figures.append(fig_best_worst(env, picks, out))
    return figures


def section(title: str, intro: str, body: str) -> List[str]:
    """A report section's lines: its heading, an intro paragraph (none when empty) and its table."""
    return [f"## {title}", "", *([intro, ""] if intro else []), body, ""]


def table_sections(
    rows,
    results: dict,
    proto: dict,
    multi_env: Optional[str] = None,
    seeds: Optional[str] = None,
    seed_counts: Optional[dict] = None,
) -> List[str]:
    """The report's tables, in order: Tables 2 and 1, the targets, the seeds (when given), the
    multi-environment models (when given), the per-map spread, the repaired heuristics (when run) and
    the timing. ``seed_counts`` ({(env, target): n}): Tables 1 and 2 say how many seeds stand behind
    each learned cell."""
    robust = format_robust(results)
    seeds_intro = (
        'One recipe per target, fixed before its runs, trained with several seeds (docs/models.md, "Seeds"; '
        "`python -m train.seeds`, whose records are `models/seeds/*.json`). Mean ± sd over the seeds of each run's "
        "pick, learned-greedy's search cost / optimal-greedy's on the whole selection and validation splits. The "
        "shipped model is the seed lowest on selection; the tables above read it on validation. Every other "
        "learned cell above is one hand-tuned run, picked on the validation split."
    )
    multi_intro = (
        "Each shipped multi-environment model's learned-greedy search cost / optimal-greedy's on each env's whole "
        "validation split, from its figures in `models/` (`python -m train.ship`, the same protocol), beside the "
        "env's own models."
    )
    spread_intro = (
        "A mean is pulled up by a few maps where greedy search falls into a basin of the learned heuristic; this "
        "table shows how many maps that is."
    )
    robust_intro = (
        "Not the paper's method: the CNN's heuristic refined by TD sweeps before Algorithm 1, or searched with a "
        "bound (docs/planning.md). Ratios to optimal-greedy on the same maps."
    )
    timing_intro = (
        "features and CNN: the learned heuristic's cost before the search; search: the search itself; total: the "
        "heuristic and the search, a whole plan per map (for optimal-greedy, the exact BD field and its search). "
        "Compare totals. "
        f"CNN backend: `--cnn-backend {proto.get('cnn_backend', 'auto')}` (each model's, in the Models table below)."
    )
    seeds_note = (
        "Seeds: how many training seeds of one fixed recipe stand behind a learned cell's model (the Seeds "
        "section below); 1 is one hand-tuned run, picked on the validation split."
        if seed_counts is not None
        else ""
    )
    return [
        *section("Table 2: search cost and path quality by heuristic", seeds_note, format_table2(rows, seed_counts)),
        *section("Table 1: learned heuristics by training target", seeds_note, format_table1(rows, seed_counts)),
        *section("Targets: Learned (Sparse) against optimal-greedy", "", format_targets(rows)),
        *(section("Seeds: one recipe, several seeds", seeds_intro, seeds) if seeds else []),
        *(section("One model for several environments", multi_intro, multi_env) if multi_env else []),
        *section("Per-map spread: learned search cost / optimal-greedy's, map by map", spread_intro,
                 format_spread(results)),
        *(section("Repaired heuristics: TD refinement, focal search, weighted A*", robust_intro, robust)
          if robust else []),
        *section("Timing (medians per map, this machine)", timing_intro, format_timing(results["results"])),
    ]  # fmt: skip


def write_report(
    target,
    results: dict,
    learned: dict,
    extra_csvs,
    argv,
    extremes: Optional[ExtremeMaps] = None,
    notes=None,
    multi_env: Optional[str] = None,
    seeds: Optional[str] = None,
    seed_counts: Optional[dict] = None,
) -> Path:
    """Write the report (DIR/report.md, or FILE.md) and its PNGs; return the report's path.

    ``multi_env``: the shipped multi-environment models beside the per-environment ones
    (:func:`tkheur.zoo.tables.multi_env_table`), and ``seeds``: the seeds behind the shipped models
    (:func:`tkheur.zoo.tables.seeds_table`), each shown as its own section when given; ``seed_counts``
    (:func:`tkheur.zoo.tables.seed_counts`) puts the number of seeds in each learned cell of Tables 1 and 2.

    ``extremes`` holds the best and worst maps that evaluation produced (Fig. 4); nothing is searched here.
    """
    report_file, out = report_paths(target)
    out.mkdir(parents=True, exist_ok=True)
    rows = table_rows(results, {env: h.target for env, h in learned.items()})
    figures = draw_figures(results, out, extra_csvs, extremes)
    proto = results["protocol"]

    def rel(f):
        f = Path(f)
        return f.relative_to(report_file.parent).as_posix() if report_file.parent in f.parents else f.name

    command = " ".join(shlex.quote(a) for a in ["python", "-m", "eval", *argv[1:]])
    md = [
        "# tkheur results" if report_file.name != "report.md" else "# tkheur results report",
        "",
        f"Command: `{command}`",
        "",
        f"Machine: {describe_machine(machine_info())}, Python {platform.python_version()}, tkheur "
        f"{proto.get('tkheur_version')}, device {proto.get('device')}; data: {proto.get('data')}, split "
        f"{proto.get('split')}, limit {proto.get('limit')}.",
        "",
        _versions(),
        "",
        "Cells: ours (the paper's test-split figure) and the ratio to our optimal-greedy search cost.",
        "",
        *table_sections(rows, results, proto, multi_env, seeds, seed_counts),
    ]
    if proto.get("models"):
        md += ["## Models", "", format_models(proto["models"]), ""]
    md += ["## Figures", ""]
    for f in figures:
        md += [f"![{f.stem}]({rel(f)})", ""]
    if notes:
        md += ["## Discussion", "", notes.strip(), ""]
    md += ["## Protocol", "", "```", *(f"{k}: {v}" for k, v in proto.items() if k != "models"), "```", ""]
    atomic_write_text(report_file, "\n".join(md))
    return report_file


def _versions() -> str:
    import importlib.metadata as md

    parts = []
    for pkg in ("torch", "taichi", "numpy", "scipy", "rerun-sdk", "matplotlib"):
        try:
            parts.append(f"{pkg} {md.version(pkg)}")
        except md.PackageNotFoundError:
            pass
    return "Versions: " + ", ".join(parts) + "."
