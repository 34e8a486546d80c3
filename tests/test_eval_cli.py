"""The ``python -m eval`` entry point, run for real with tiny budgets."""

import json
import os

import numpy as np
import pytest

from tests.helpers import run_eval, run_module
from tkheur.evaluation.protocol import METHODS

CLASSICAL = [m for m in METHODS if not METHODS[m].heuristic.startswith("learned")]

ROW_KEYS = {
    "env",
    "method",
    "n_maps",
    "n_solved",
    "n_failed",
    "search_cost_mean",
    "evaluated_mean",
    "path_quality_mean",
    "search_ms_median",
    "total_ms_median",
}


def test_eval_generated_maps(tmp_path):
    out = tmp_path / "r.json"
    p = run_eval(
        ["--envs", "forest,mazes", "--limit", "2", "--out", str(out), "--methods", ",".join(CLASSICAL)], tmp_path
    )
    assert p.returncode == 0, p.stderr
    assert "generated maps" in p.stderr
    assert "| forest |" in p.stdout and "(252)" in p.stdout  # the paper's optimal-greedy figure beside ours
    res = json.loads(out.read_text())
    assert set(res) == {"protocol", "results", "maps"}
    assert len(res["results"]) == 2 * len(CLASSICAL) and len(res["maps"]) == 2 * 2 * len(CLASSICAL)
    for row in res["results"]:
        assert ROW_KEYS <= set(row)
        assert row["n_maps"] == 2 and row["n_solved"] == 2 and row["n_failed"] == 0  # mazes: the mirrored query
    by = {(r["env"], r["method"]): r for r in res["results"]}
    for env in ("forest", "mazes"):
        opt = by[(env, "dijkstra")]["path_quality_mean"]
        assert by[(env, "euclid-astar")]["path_quality_mean"] == pytest.approx(opt, abs=1e-3)
        assert by[(env, "octile-astar")]["path_quality_mean"] == pytest.approx(opt, abs=1e-3)
        assert by[(env, "euclid-greedy")]["search_cost_mean"] >= by[(env, "optimal-greedy")]["search_cost_mean"]
    assert (
        by[("forest", "euclid-greedy")]["search_cost_mean"] > 2 * by[("forest", "optimal-greedy")]["search_cost_mean"]
    )
    # the total per map is the heuristic and the search: a map's parts add up, and the median follows the rows
    for m in res["maps"]:
        assert m["total_ms"] == pytest.approx(m["heuristic_ms"] + m["search_ms"])
        if m["method"] == "optimal-greedy":
            assert m["heuristic_ms"] > 0  # the exact BD field is part of optimal-greedy's plan
    for (env, method), row in by.items():
        totals = [m["heuristic_ms"] + m["search_ms"] for m in res["maps"] if m["env"] == env and m["method"] == method]
        assert row["total_ms_median"] == pytest.approx(float(np.median(totals)))
        assert row["total_ms_median"] >= row["search_ms_median"]


def test_eval_real_validation(tmp_path, data_dir):
    out = tmp_path / "r.json"
    p = run_eval(["--data-dir", str(data_dir), "--limit", "2", "--out", str(out), "--quiet"], tmp_path, data=True)
    assert p.returncode == 0, p.stderr
    res = json.loads(out.read_text())
    assert {r["env"] for r in res["results"]} == {d.name for d in data_dir.iterdir() if d.is_dir()}  # all 8
    assert res["maps"][0]["map"] == "800.png"
    from tkheur.grid import reference as ref
    from tkheur.grid.maps import default_query, load_map

    for r in res["maps"]:  # every figure against the BD optimum of the real map (the mazes query mirrored)
        if r["method"] != "euclid-astar":
            continue
        free = load_map(data_dir / r["env"] / "validation" / r["map"])
        s, g = default_query(r["env"], free.shape)
        best = ref.cost_to_go(free, g)[s]
        assert r["solvable"] == bool(np.isfinite(best))
        if r["solvable"]:
            assert r["path_quality"] == pytest.approx(best, rel=1e-9) and r["optimal_cost"] == pytest.approx(
                best, rel=1e-6
            )


def test_eval_unsolvable_query_is_reported(tmp_path):
    out = tmp_path / "r.json"
    p = run_eval(
        ["--envs", "mazes", "--limit", "2", "--start", "0,0", "--goal", "200,200", "--out", str(out), "--quiet"],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr
    assert "unsolvable maps" in p.stdout
    row = json.loads(out.read_text())["results"][0]
    assert row["n_solvable"] == 0 and row["n_solved"] == 0


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--envs", "jungle"], "--envs: unknown value 'jungle'"),
        (["--methods", "magic-greedy"], "--methods: unknown value"),
        (["--data-dir", "/nonexistent/data"], "/nonexistent/data: no such dataset folder"),
        (["--start", "0,x"], "--start: coordinates must be integers"),
        (["--start", "500,0", "--envs", "forest", "--limit", "1"], "--start: (500, 0) is outside"),
        (["--limit", "0"], "--limit: must be >= 1"),
        (["--device", "tpu"], "--device: unknown device"),
        (["--out", "/proc/nope/r.json"], "--out: cannot create folder"),
        (
            ["--methods", "learned-greedy", "--models-dir", "/nonexistent/models"],
            "--models-dir: /nonexistent/models is not a folder",
        ),
        (
            ["--methods", "learned-greedy", "--model", "/nonexistent/model.pt"],
            "/nonexistent/model.pt: no such checkpoint",
        ),
    ],
)
def test_eval_bad_input_one_line_error(tmp_path, args, needle):
    p = run_eval(args, tmp_path)
    assert p.returncode == 2
    assert needle in p.stderr
    assert "Traceback" not in p.stderr
    err_lines = [ln for ln in p.stderr.splitlines() if ln.startswith("eval: error")]
    assert len(err_lines) == 1
    assert not (tmp_path / "results.json").exists()


def test_eval_cuda_without_cuda(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    p = run_eval(["--device", "cuda", "--envs", "forest", "--limit", "1", "--out", str(tmp_path / "r.json")], tmp_path)
    assert p.returncode == 2 and "--device: 'cuda'" in p.stderr and "Traceback" not in p.stderr


def _tiny_dataset(root, env="forest", n=3):
    """A dataset folder of ``n`` generated maps in the dataset's layout (<env>/<split>/<i>.png)."""
    from PIL import Image

    from tkheur.grid.generators import generate_maps

    for split in ("train", "validation"):
        d = root / env / split
        d.mkdir(parents=True)
        for i, m in enumerate(generate_maps(env, n, seed=7)):
            Image.fromarray(np.where(m, 255, 0).astype(np.uint8)).save(d / f"{i}.png")


def test_relative_paths_mean_the_folder_they_were_typed_in(tmp_path):
    """A relative $TKHEUR_DATA, --data-dir, --model and --models-dir name paths under the folder the
    command runs in, also where the CLI changes folder or starts a subprocess (the recording, the report)."""
    work = tmp_path / "work"
    work.mkdir()
    _tiny_dataset(work / "data")
    tr = run_module(
        "train",
        ["--env", "forest", "--steps", "2", "--batch-size", "2", "--val-maps", "2", "--eval-every", "2"]
        + ["--device", "cpu", "--out", "run", "--data-dir", "data"],
        work,
    )
    assert tr.returncode == 0, tr.stderr
    assert "2 maps of " + str(work / "data") in tr.stderr  # 3 train maps, the last one held out for selection
    for how in ("variable", "flag"):
        args = [
            "--envs",
            "forest",
            "--methods",
            "optimal-greedy,learned-greedy",
            "--model",
            "run/model.pt",
            "--out",
            f"r-{how}.json",
        ]
        if how == "variable":
            p = run_eval(args, work, TKHEUR_DATA="data")
        else:
            p = run_eval([*args, "--data-dir", "data"], work)
        assert p.returncode == 0, p.stderr
        res = json.loads((work / f"r-{how}.json").read_text())
        rows = {r["method"]: r for r in res["results"]}
        assert (
            rows["optimal-greedy"]["n_maps"] == 3 and rows["learned-greedy"]["n_solved"] == 3
        )  # the real (tiny) split, not generated maps
        assert "generated" not in p.stderr
    p = run_eval(["--envs", "forest", "--limit", "1", "--models-dir", "nowhere"], work)
    assert p.returncode == 2 and str(work / "nowhere") in p.stderr


def test_path_variables_reach_the_tests_absolute():
    """The README's test command sets a relative TKHEUR_DATA; the subprocess tests run in other
    folders, so the test session must hand them an absolute one."""
    from pathlib import Path

    for name in ("TKHEUR_DATA", "TKHEUR_MOVINGAI", "TKHEUR_MODELS"):
        if os.environ.get(name):
            assert Path(os.environ[name]).is_absolute(), (name, os.environ[name])


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--td-sweeps", "-1"], "--td-sweeps: must be >= 0"),
        (["--weight", "0"], "--weight: must be"),
        (["--weight", "0.9"], "--weight: must be"),
        (["--cnn-backend", "tpu"], "--cnn-backend: unknown"),
        (["--focal-w", "0.9"], "--focal-w: must be"),
        (["--focal-w", "inf"], "--focal-w: must be"),
    ],
)
def test_refinement_and_weight_flags_are_checked(tmp_path, args, needle):
    p = run_eval(["--envs", "forest", "--limit", "1", *args], tmp_path)
    assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr


def test_euclid_td_greedy_with_enough_sweeps_is_optimal_greedy(tmp_path):
    """Enough TD sweeps from the Euclidean heuristic give the exact cost-to-go: the same search as
    optimal-greedy (a reference computed by the protocol's own BD field)."""
    out = tmp_path / "r.json"
    p = run_eval(
        [
            "--envs",
            "forest",
            "--limit",
            "2",
            "--methods",
            "optimal-greedy,euclid-td-greedy",
            "--td-sweeps",
            "1000",
            "--out",
            str(out),
        ],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr
    rows = {(r["map"], r["method"]): r for r in json.loads(out.read_text())["maps"]}
    for (m, meth), r in rows.items():
        if meth == "euclid-td-greedy":
            assert r["expanded"] == rows[(m, "optimal-greedy")]["expanded"] and r["path_quality"] == pytest.approx(
                rows[(m, "optimal-greedy")]["path_quality"]
            )


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_eval_figures_equal_the_plain_python_references(tmp_path, corner_cutting):
    """End to end: eval's optimal-greedy path quality is the BD optimum, and every search cost equals
    the plain-Python planner's (heapq Algorithm 1) on the same generated maps, under either edge rule."""
    from tkheur.grid import reference as ref
    from tkheur.grid.generators import generate_maps
    from tkheur.grid.maps import default_query
    from tkheur.grid.planning import euclid_heuristic, octile_heuristic

    out = tmp_path / "r.json"
    args = [
        "--envs",
        "forest,mazes",
        "--limit",
        "2",
        "--methods",
        "optimal-greedy,euclid-greedy,octile-astar",
        "--out",
        str(out),
    ]
    p = run_eval(args + ([] if corner_cutting else ["--no-corner-cutting"]), tmp_path)
    assert p.returncode == 0, p.stderr
    rows = json.loads(out.read_text())["maps"]
    for env in ("forest", "mazes"):
        maps = generate_maps(env, 2, seed=0)  # eval's generated maps (seed 0)
        for i, free in enumerate(maps):
            s, g = default_query(env, free.shape)
            ctg = ref.cost_to_go(free, g, corner_cutting)
            got = {r["method"]: r for r in rows if r["env"] == env and r["map"] == f"generated-0-{i}"}
            assert got["optimal-greedy"]["path_quality"] == pytest.approx(ctg[s], rel=1e-9)
            assert got["octile-astar"]["path_quality"] == pytest.approx(ctg[s], rel=1e-9)
            for method, mode, h in (
                ("optimal-greedy", "greedy", ctg),
                ("euclid-greedy", "greedy", euclid_heuristic(free.shape, g)),
                ("octile-astar", "astar", octile_heuristic(free.shape, g)),
            ):
                want = ref.search(free, s, g, mode, h, True, corner_cutting)
                assert got[method]["expanded"] == want.expanded, (env, i, method)
