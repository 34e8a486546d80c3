"""The tables of an evaluation, as text: the paper's Tables 1 and 2 beside ours, and the timing breakdown.

Number formats: :func:`fmt` (plain, for the console tables) and :func:`fmt_grouped` (thousands
separated, for the report and the model cards).
"""

import csv
import math
from importlib import resources
from typing import Dict, Optional, Sequence, Tuple


def fmt(x, nd=0) -> str:
    """``x`` with ``nd`` decimals, "-" for None or nan."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{nd}f}"


def fmt_grouped(x, nd=0) -> str:
    """Like :func:`fmt`, with thousands separated by commas."""
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:,.{nd}f}"


def markdown_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table of ``head`` (column names) and ``rows`` (cells, already formatted)."""
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return "\n".join(lines + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows])


def paper_tables() -> Dict[Tuple[str, str], Tuple[float, float]]:
    """The paper's Tables 1 and 2 as {(env, column): (search_cost, path_quality)} (nan when blank)."""
    text = resources.files("tkheur").joinpath("data/paper_tables.csv").read_text()
    out = {}
    for row in csv.DictReader(text.splitlines()):
        f = lambda x: float(x) if x not in ("", None) else math.nan  # noqa: E731
        out[(row["env"], row["column"])] = (f(row["search_cost"]), f(row["path_quality"]))
    return out


def format_table(summary: Sequence[dict], methods: Sequence, paper_columns: Optional[dict] = None) -> str:
    """A Markdown table in the paper's layout: search cost then path quality, ours (paper).

    ``paper_columns`` maps (env, method) to a column of the paper's tables where it depends on the
    env (the learned method's column follows its model's target).
    """
    paper = paper_tables()
    paper_columns = paper_columns or {}
    envs = []
    for s in summary:
        if s["env"] not in envs:
            envs.append(s["env"])
    by = {(s["env"], s["method"]): s for s in summary}
    head = ["env", "solvable"]
    for m in methods:
        head.append(f"{m.name} cost" + (" (exp / eval)" if m.planner == "astar" else ""))
    for m in methods:
        head.append(f"{m.name} path")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for env in envs:
        first = by.get((env, methods[0].name))
        cells = [env, f"{first['n_solvable']}/{first['n_maps']}" if first else "-"]

        def paper_of(m):
            col = paper_columns.get((env, m.name), m.paper_column)
            return paper.get((env, col), (math.nan, math.nan)) if col else (math.nan, math.nan)

        def with_paper(ours, theirs):
            return ours + (f" ({fmt(theirs)})" if not math.isnan(theirs) else "")

        for m in methods:  # search cost columns
            s = by.get((env, m.name))
            if s is None:
                cells.append("-")
                continue
            ours = fmt(s["search_cost_mean"])
            if m.planner == "astar":
                ours += f" / {fmt(s['evaluated_mean'])}"
            if s["n_failed"]:
                ours += f" [{s['n_failed']} failed]"
            cells.append(with_paper(ours, paper_of(m)[0]))
        for m in methods:  # path quality columns
            s = by.get((env, m.name))
            cells.append("-" if s is None else with_paper(fmt(s["path_quality_mean"], 1), paper_of(m)[1]))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_timing(summary: Sequence[dict]) -> str:
    """The paper's timing breakdown: features, CNN and search ms (medians), per env and method, and
    the total per map (the heuristic and the search: what a plan costs end to end)."""
    lines = [
        "| env | method | features ms | CNN ms | refine ms | search ms | total ms |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        lines.append(
            f"| {s['env']} | {s['method']} | {fmt(s['features_ms_median'], 2)} | {fmt(s['cnn_ms_median'], 2)} | "
            f"{fmt(s.get('refine_ms_median', math.nan), 2)} | {fmt(s['search_ms_median'], 2)} | "
            f"{fmt(s.get('total_ms_median', math.nan), 2)} |"
        )
    return "\n".join(lines)
