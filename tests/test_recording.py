"""Recordings read back with rerun's RrdReader, and the results report."""

import json
import math
import re
from collections import Counter

import numpy as np
import pytest
from PIL import Image

from tests.helpers import TINY, run_module

rc = pytest.importorskip("rerun.chunk")


def _run(mod, args, cwd):
    """An entry point with rerun at its defaults (no RERUN variable), on generated maps."""
    return run_module(mod, args, cwd, RERUN=None)


def _scalars(path, entity):
    """The values logged as Scalars under ``entity``, in log order (static rows carry none)."""
    out = []
    for chunk in rc.RrdReader(str(path)).stream():
        if chunk.entity_path == entity:
            rb = chunk.to_record_batch()
            col = next((n for n in rb.schema.names if n.endswith("scalars")), None)
            if col is not None:
                out += [v[0] for v in rb.column(col).to_pylist() if v]
    return out


def _contents(path):
    reader = rc.RrdReader(str(path))
    rows, timelines = Counter(), set()
    for chunk in reader.stream():
        rows[chunk.entity_path] += chunk.num_rows
        timelines |= set(chunk.timeline_names)
    return reader, rows, timelines


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    d = tmp_path_factory.mktemp("model")
    p = _run("train", ["--env", "forest", "--steps", "4", *TINY[2:], "--out", str(d)], d)
    assert p.returncode == 0, p.stderr
    return d


def test_training_recording(tiny_model):
    reader, rows, timelines = _contents(tiny_model / "train.rrd")  # saved there by default
    assert "step" in timelines
    assert rows["/train/loss"] == 4 and rows["/train/val_mae"] == 2
    import csv

    csv_rows = list(csv.DictReader(open(tiny_model / "metrics.csv")))  # the values, not only the rows
    assert _scalars(tiny_model / "train.rrd", "/train/val_mae") == pytest.approx(
        [float(r["val_mae"]) for r in csv_rows]
    )
    assert _scalars(tiny_model / "train.rrd", "/train/val_search_cost") == pytest.approx(
        [float(r["val_search_cost"]) for r in csv_rows]
    )
    for e in (
        "/world/map",
        "/world/heuristic",
        "/world/target",
        "/world/mask",
        "/world/path/target",
        "/world/start",
        "/world/goal",
    ):
        assert rows[e] >= 2, e
    assert reader.blueprints()


def test_eval_recording_and_animation(tmp_path, tiny_model):
    rrd = tmp_path / "eval.rrd"
    p = _run(
        "eval",
        [
            "--envs",
            "forest,mazes",
            "--limit",
            "2",
            "--methods",
            "optimal-greedy,euclid-greedy,learned-greedy",
            "--model",
            str(tiny_model / "model.pt"),
            "--max-expansions",
            "30000",
            "--animate",
            "1",
            "--save",
            str(rrd),
            "--out",
            str(tmp_path / "r.json"),
            "--quiet",
        ],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr
    reader, rows, timelines = _contents(rrd)
    assert {"map", "search_step"} <= timelines
    assert rows["/world/map"] == 4  # 2 envs x 2 maps
    assert rows["/world/heuristic/optimal"] == 4 and rows["/world/heuristic/learned"] == 4
    for m in ("optimal-greedy", "euclid-greedy", "learned-greedy"):
        assert rows[f"/world/path/{m}"] == 4 and rows[f"/world/expanded/{m}"] == 4
        assert rows[f"/world/search/{m}"] >= 2  # animated: frames on the search_step timeline
        assert rows[f"/eval/forest/{m}/search_cost"] == 3  # 2 maps, and the curve's colour and name once
        want = [
            r["expanded"]
            for r in json.loads((tmp_path / "r.json").read_text())["maps"]
            if r["env"] == "forest" and r["method"] == m
        ]
        assert _scalars(rrd, f"/eval/forest/{m}/search_cost") == want  # the curve shows eval's own figures
    assert reader.blueprints()


def test_report(tmp_path, tiny_model, data_dir):
    rep = tmp_path / "rep"
    out = tmp_path / "r.json"
    p = _run(
        "eval",
        [
            "--data-dir",
            str(data_dir),
            "--envs",
            "forest",
            "--limit",
            "3",
            "--model",
            str(tiny_model / "model.pt"),
            "--methods",
            "optimal-greedy,euclid-greedy,learned-greedy,euclid-astar",
            "--max-expansions",
            "30000",
            "--out",
            str(out),
            "--report",
            str(rep),
            "--quiet",
        ],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr
    md = (rep / "report.md").read_text()
    res = {r["method"]: r for r in json.loads(out.read_text())["results"]}
    row = next(ln for ln in md.splitlines() if ln.startswith("| Forest |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1].startswith(f"{res['optimal-greedy']['search_cost_mean']:,.0f} (252)")
    assert cells[2].startswith(f"{res['euclid-greedy']['search_cost_mean']:,.0f} (9,205)")
    assert cells[3].startswith(f"{res['learned-greedy']['search_cost_mean']:,.0f} (") and cells[3].endswith(
        "[bd]"
    )  # its model's target
    assert "Table 1" in md and "Table 2" in md and "Versions:" in md and "Command:" in md
    pngs = re.findall(r"\]\(([^)]+\.png)\)", md)
    assert {"search_cost_per_map.png", "pareto.png", "learning_curves.png", "best_worst_forest.png"} <= set(pngs)
    for name in pngs:
        img = np.asarray(Image.open(rep / name).convert("L"), float)
        assert (rep / name).stat().st_size > 10_000 and img.std() > 5, name


def test_report_as_a_file_with_notes_and_spread(tmp_path, tiny_model, data_dir):
    out, notes = tmp_path / "r.json", tmp_path / "notes.md"
    notes.write_text("Our discussion, verbatim.\n")
    p = _run(
        "eval",
        [
            "--data-dir",
            str(data_dir),
            "--envs",
            "forest",
            "--limit",
            "3",
            "--model",
            str(tiny_model / "model.pt"),
            "--methods",
            "optimal-greedy,euclid-greedy,learned-greedy",
            "--max-expansions",
            "30000",
            "--out",
            str(out),
            "--report",
            str(tmp_path / "RESULTS.md"),
            "--notes",
            str(notes),
            "--quiet",
        ],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr
    md = (tmp_path / "RESULTS.md").read_text()
    assert "## Discussion\n\nOur discussion, verbatim." in md
    pngs = re.findall(r"\]\(([^)]+\.png)\)", md)
    assert pngs and all(n.startswith("results_figures/") and (tmp_path / n).exists() for n in pngs)
    maps = [r for r in json.loads(out.read_text())["maps"] if r["solvable"]]
    lg = {r["map"]: r["expanded"] for r in maps if r["method"] == "learned-greedy"}
    og = {r["map"]: r["expanded"] for r in maps if r["method"] == "optimal-greedy"}
    med = np.median([lg[k] / og[k] for k in lg])
    row = next(ln for ln in md.split("## Per-map spread")[1].splitlines() if ln.startswith("| Forest | learned-greedy"))
    assert row.split("|")[4].strip() == f"{med:.2f}"
    p = _run(
        "eval",
        ["--envs", "forest", "--limit", "1", "--report", str(tmp_path / "R.md"), "--notes", str(tmp_path / "none.md")],
        tmp_path,
    )
    assert p.returncode == 2 and "--notes:" in p.stderr


def test_eval_models_per_target(tmp_path, tiny_model):
    """Table 1: one model per target for the same env, each as its own method."""
    sparse = tmp_path / "sparse"
    flags = ["--env", "forest", "--target", "sparse", "--steps", "2", *TINY[2:]]
    p = _run("train", [*flags, "--out", str(sparse)], tmp_path)
    assert p.returncode == 0, p.stderr
    out = tmp_path / "r.json"
    args = [
        "--envs",
        "forest",
        "--limit",
        "2",
        "--max-expansions",
        "20000",
        "--out",
        str(out),
        "--quiet",
        "--model",
        f"forest={tiny_model / 'model.pt'}",
        "--model",
        f"forest={sparse / 'model.pt'}",
    ]
    p = _run("eval", args + ["--methods", "optimal-greedy,learned-bd-greedy,learned-sparse-greedy"], tmp_path)
    assert p.returncode == 0, p.stderr
    methods = {r["method"] for r in json.loads(out.read_text())["results"]}
    assert {"learned-bd-greedy", "learned-sparse-greedy"} <= methods
    p = _run("eval", args + ["--methods", "learned-sparse-td-greedy"], tmp_path)
    assert p.returncode == 2 and "--target sparse-td" in p.stderr


def test_every_method_has_its_own_colour():
    """One colour per method everywhere (paths, expanded cells, animation, curves); learned-greedy and
    learned-sparse-greedy are one model and share one."""
    from tkheur.core.recording import method_color
    from tkheur.evaluation.protocol import METHODS

    colours = {m: method_color(m) for m in METHODS if m != "learned-sparse-greedy"}
    assert len(set(colours.values())) == len(colours), colours
    assert method_color("learned-sparse-greedy") == method_color("learned-greedy")
    assert (127, 127, 127) not in colours.values()  # no method falls back to the default grey


def test_fig4_draws_the_maps_evaluation_ran():
    """The report's best and worst maps are the outcomes eval produced, ratio learned / euclid."""
    from types import SimpleNamespace as NS

    from tkheur.evaluation.protocol import MapOutcome
    from tkheur.evaluation.report import ExtremeMaps

    ex = ExtremeMaps()
    free = np.ones((4, 4), bool)
    for name, learned, euclid in (("a", 50, 100), ("b", 10, 100), ("c", 300, 100), ("d", 5, 0)):
        res = {
            "learned-greedy": NS(expanded=learned, path=np.zeros((1, 2), int)),
            "euclid-greedy": NS(expanded=euclid, path=np.zeros((1, 2), int)),
        }
        ex.update(MapOutcome("forest", 0, name, free, (0, 0), (3, 3), {"learned": np.zeros((4, 4))}, res, {}))
    (best, *_), (worst, *_) = ex.picks()["forest"]
    assert best == "best (b)" and worst == "worst (d)"  # d: 5 / max(0, 1) = 5, the largest ratio
    assert ex.picks()["forest"][1][3]["learned-greedy"][1] == 5


def test_viewer_check_takes_a_screenshot(tmp_path, tiny_model):
    """The repeatable viewer check, where Chromium and the websocket client are installed."""
    import shutil

    from eval.viewer_check import BROWSERS

    pytest.importorskip("websocket")
    if not any(shutil.which(b) for b in BROWSERS):
        pytest.skip("no Chromium on PATH")
    out = tmp_path / "shot.png"
    p = _run(
        "eval.viewer_check",
        [str(tiny_model / "train.rrd"), "--out", str(out), "--wait", "8", "--size", "800x500"],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr
    assert Image.open(out).size == (800, 500)


def test_viewer_check_bad_input(tmp_path):
    p = _run("eval.viewer_check", [str(tmp_path / "none.rrd")], tmp_path)
    assert p.returncode == 2 and "no such recording" in p.stderr and "Traceback" not in p.stderr


def test_recording_setup_leaves_the_parsed_arguments_alone(tmp_path, monkeypatch):
    import argparse

    from eval import cli

    monkeypatch.delenv("RERUN", raising=False)
    parser = argparse.ArgumentParser()
    cli.add_args(parser)
    args = parser.parse_args([])
    rec = cli.setup(args, "tkheur_test", default_save=tmp_path / "x.rrd")
    try:
        assert rec.save == str(tmp_path / "x.rrd") and not getattr(args, "save", None)
    finally:
        cli.teardown(rec)
    assert (tmp_path / "x.rrd").exists()


def test_pareto_points_are_means_of_per_map_ratios():
    """Hand-made rows: the figure's points are the mean over maps of (search cost / optimal-greedy's
    on the same map) and of (path / optimal); unsolvable maps and failed searches are left out."""
    from tkheur.evaluation.report import pareto_points

    def row(m, method, expanded, path, opt, solvable=True, found=True):
        return dict(
            env="forest",
            map=m,
            method=method,
            expanded=expanded,
            path_quality=path,
            optimal_cost=opt,
            solvable=solvable,
            found=found,
        )

    maps = [
        row("a", "optimal-greedy", 100, 10.0, 10.0),
        row("a", "learned-focal", 300, 11.0, 10.0),
        row("b", "optimal-greedy", 200, 20.0, 20.0),
        row("b", "learned-focal", 200, 20.0, 20.0),
        row("c", "optimal-greedy", 50, 5.0, 5.0),
        row("c", "learned-focal", 5000, math.inf, 5.0, found=False),
        row("d", "optimal-greedy", 0, math.inf, math.inf, solvable=False),
        row("d", "learned-focal", 0, math.inf, math.inf, False, False),
    ]
    pts = {m: (c, q) for m, c, q in pareto_points({"maps": maps})["forest"]}
    assert pts["optimal-greedy"] == pytest.approx((1.0, 1.0))
    assert pts["learned-focal"] == pytest.approx(((3.0 + 1.0) / 2, (1.1 + 1.0) / 2))


def test_map_axis_spans_exactly_the_recorded_maps():
    """The per-map curves' x range: [0, n - 1] maps, fitted to the recording (one map: [0, 1])."""
    from tkheur.core.recording import eval_blueprint, map_axis

    for n, end in ((1, 1), (3, 2), (20, 19), (57, 56)):
        ax = map_axis(n)
        assert ax.view_range.as_arrow_array().to_pylist() == [{"start": 0, "end": end}]
    assert map_axis(None) is None
    eval_blueprint((201, 201), 3)  # builds


def test_robust_table_ratios_from_hand_made_rows():
    """The repaired-heuristics table: mean cost over mean optimal cost, the worst map's ratio, and
    the mean path ratio, from hand-made rows (a failed search left out)."""
    from tkheur.evaluation.report import format_robust

    def row(m, method, expanded, path, opt, found=True):
        return dict(
            env="forest",
            map=m,
            method=method,
            expanded=expanded,
            path_quality=path,
            optimal_cost=opt,
            solvable=True,
            found=found,
        )

    maps = [
        row("a", "optimal-greedy", 100, 10.0, 10.0),
        row("a", "learned-focal", 150, 10.5, 10.0),
        row("b", "optimal-greedy", 300, 20.0, 20.0),
        row("b", "learned-focal", 300, 20.0, 20.0),
        row("c", "optimal-greedy", 50, 5.0, 5.0),
        row("c", "learned-focal", 9999, math.inf, 5.0, found=False),
    ]
    text = format_robust({"maps": maps, "protocol": {"focal_w": 1.1}})
    line = next(ln for ln in text.splitlines() if "learned-focal" in ln)
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[1] == "learned-focal (w=1.1)" and cells[2] == "2"
    assert cells[3] == f"{450 / 400:.3f}x" and cells[4] == "1.500x" and cells[5] == f"{(1.05 + 1.0) / 2:.3f}x"
    assert format_robust({"maps": [row("a", "optimal-greedy", 1, 1.0, 1.0)]}) == ""


def test_settings_label_only_the_repaired_methods():
    """The figure's and table's labels name TD sweeps for the refinement methods only, never for the
    sparse-td training target."""
    from tkheur.evaluation.report import _setting

    proto = {"td_sweeps": 100, "td_kind": "gauss-seidel", "focal_w": 1.1, "weight": 2.0}
    assert _setting("learned-sparse-td-greedy", proto) == "" and _setting("learned-greedy", proto) == ""
    assert _setting("euclid-td-greedy", proto) == " (K=100, gauss-seidel)"
    assert _setting("learned-focal", proto) == " (w=1.1)" and _setting("learned-wastar", proto) == " (w=2.0)"
