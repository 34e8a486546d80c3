"""The crossover benchmark (``python -m eval.bench --sizes``): its rows, its invariants and its CLI."""

import math

import numpy as np
import pytest
import torch

from tests.helpers import run_module
from tkheur.learning.model import HeuristicNet


def _untrained():
    torch.manual_seed(0)
    net = HeuristicNet()
    return {
        "model": net.state_dict(),
        "model_config": net.cfg.to_dict(),
        "config": {"env": "forest", "target": "bd"},
        "step": 0,
    }


def test_crossover_rows_time_every_planner_and_the_exact_ones_are_optimal():
    from tkheur.evaluation import crossover as xo
    from tkheur.learning.heuristic import LearnedHeuristic

    h = LearnedHeuristic(_untrained(), backend="eager")
    rows = xo.measure([24, 40], "forest", h, maps=2, td_sweeps=200, say=lambda *_: None)
    by = {(r.size, r.planner): r for r in rows}
    for n in (24, 40):
        for p in ("learned-greedy", "learned-td-greedy", "euclid-astar", "octile-astar", "bd-optimal-greedy"):
            r = by[(n, p)]
            assert r.maps >= 1 and r.total_ms > 0
            assert r.total_ms == pytest.approx(sum(r.stages_ms.values()), rel=0.5)  # medians of sums vs sums of medians
        for p in (
            "euclid-astar",
            "octile-astar",
            "bd-optimal-greedy",
            "learned-td-greedy",
        ):  # 200 sweeps on 40x40: exact
            assert by[(n, p)].path_ratio == pytest.approx(1.0), p
        assert by[(n, "learned-greedy")].path_ratio >= 1.0 - 1e-12
        assert set(by[(n, "learned-td-greedy")].stages_ms) == {"features", "cnn", "refine", "search"}
    text = xo.format_rows(rows)
    assert text.count("\n") == len(rows) + 1 and "bd-optimal-greedy" in text


def test_crossing_is_the_first_size_where_one_planner_is_faster():
    from tkheur.evaluation.crossover import CrossoverRow, crossing

    rows = [
        CrossoverRow(n, p, 1, t, {}, math.nan, 1.0)
        for n, p, t in (
            (100, "a", 5.0),
            (100, "b", 1.0),
            (200, "a", 3.0),
            (200, "b", 3.0),
            (400, "a", 2.0),
            (400, "b", 9.0),
        )
    ]
    assert crossing(rows, "a", "b") == 400  # equal at 200 is not faster
    assert crossing(rows, "b", "a") == 100
    assert crossing(rows, "a", "c") is None


def test_bench_sizes_cli_writes_the_table_and_the_plot(tmp_path):
    ck = tmp_path / "m.pt"
    from tkheur.learning.checkpoint import save_checkpoint

    save_checkpoint(ck, {**_untrained(), "optimizer": {}, "rng": {}})

    def run(*a):
        return run_module("eval.bench", a, tmp_path, timeout=600)

    p = run("--sizes", "24,32", "--maps", "1", "--model", str(ck), "--plot", str(tmp_path / "x.png"))
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "x.png").stat().st_size > 5_000
    import importlib.util

    planners = 6 if importlib.util.find_spec("pyastar2d") else 5  # pyastar2d only when installed
    assert sum(ln.startswith("| 24 |") for ln in p.stdout.splitlines()) == planners
    for bad in ("4", "a,b"):
        p = run("--sizes", bad, "--model", str(ck))
        assert p.returncode == 2 and "--sizes" in p.stderr and "Traceback" not in p.stderr


def test_scale_benchmark_runs_every_stage_and_its_figures_agree(tmp_path):
    """``python -m eval.scale`` on a small map: every stage reports; the optimal planners' costs agree
    with each other and with scipy's Dijkstra on the same generated map; the walled-off goal is found
    by none."""
    import re

    import numpy as np

    from tkheur.grid import reference as ref
    from tkheur.grid.generators import generate_map

    p = run_module("eval.scale", ["--size", "48"], tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr
    lines = {
        ln.split()[0]: ln
        for ln in p.stdout.splitlines()
        if ln
        and ln.split()[0]
        in (
            "features",
            "cost_to_go",
            "cnn",
            "optimal-greedy",
            "euclid-astar",
            "octile-astar",
            "dijkstra",
            "learned-greedy",
            "unreachable",
        )
    }
    assert len(lines) == 9, p.stdout
    free = generate_map("forest", np.random.default_rng(0), 48)
    free[0, 0] = free[47, 47] = True
    want = ref.cost_to_go(free, (47, 47))[0, 0]
    for name in ("optimal-greedy", "euclid-astar", "octile-astar", "dijkstra"):
        cost = float(re.search(r"'cost': ([0-9.]+)", lines[name]).group(1))
        assert cost == pytest.approx(want, abs=0.01), (name, cost, want)
    assert "True" not in lines["unreachable"].split("{", 1)[1]
    assert re.search(r"whole pipeline in one process: [0-9.]+ s, peak RSS", p.stdout)


def test_bench_backends_cli_times_every_available_backend(tmp_path):
    """``python -m eval.bench --backends`` on generated maps: a line per backend (or why it was
    skipped), eager's own ratio 1.00x and +0.00%, the auto choice and the batched throughput."""
    from tkheur.learning.heuristic import BACKENDS

    p = run_module("eval.bench", ["--backends", "--maps", "2", "--repeats", "1"], tmp_path)
    assert p.returncode == 0, p.stderr
    for b in BACKENDS:
        assert f"cnn {b:13s}:" in p.stdout or f"{b}: skipped" in p.stdout, b
    assert "1.00x eager" in p.stdout.split("cnn eager")[1].splitlines()[0] and "+0.00% against eager" in p.stdout
    assert "--cnn-backend auto runs this model under" in p.stdout and "B=32" in p.stdout


def test_rapid_rows_time_every_planner_on_the_same_maps_and_both_model_sizes():
    from tkheur.evaluation import crossover as xo
    from tkheur.grid.generators import generate_maps
    from tkheur.learning.heuristic import LearnedHeuristic
    from tkheur.learning.model import sized_config

    paper = LearnedHeuristic(_untrained(), backend="eager")
    net = HeuristicNet(sized_config("small"))
    small = LearnedHeuristic(
        {**_untrained(), "model": net.state_dict(), "model_config": net.cfg.to_dict()}, backend="eager"
    )
    maps = generate_maps("forest", 2, seed=0, size=32)
    queries = {"forest": [(m, (0, 0), (31, 31)) for m in maps]}
    for m in maps:
        m[0, 0] = m[31, 31] = True
    heuristics = {"learned-greedy": {"forest": paper}, "learned-greedy-small": {"forest": small}}
    rows = xo.measure_rapid(queries, heuristics, say=lambda *_: None)
    by = {r.planner: r for r in rows}
    assert set(by) == {
        "learned-greedy",
        "learned-greedy-small",
        "euclid-astar",
        "octile-astar",
        "bd-optimal-greedy",
    } | ({"pyastar2d"} if "pyastar2d" in by else set())
    for p in ("euclid-astar", "octile-astar", "bd-optimal-greedy"):
        assert by[p].path_ratio == pytest.approx(1.0) and by[p].maps == 2
    for p in ("learned-greedy", "learned-greedy-small"):
        assert set(by[p].stages_ms) == {"features", "cnn", "search"} and by[p].path_ratio >= 1.0 - 1e-12
    text = xo.format_rapid(rows)
    octile = next(ln for ln in text.splitlines() if "| octile-astar |" in ln)
    assert "| 1.00x |" in octile and text.count("\n") == len(rows) + 1
    with pytest.raises(ValueError, match="no learned heuristic for mazes"):
        xo.measure_rapid({"mazes": queries["forest"]}, heuristics, say=lambda *_: None)


def test_plan_batch_plans_every_query_as_single_queries_would():
    """Many queries on one map, and one per map: each result is learned-greedy on that query's heuristic,
    which is the single-query heuristic up to float32 rounding of the batched CNN."""
    from tkheur.grid.generators import generate_maps
    from tkheur.grid.planning import PLANNERS, is_valid_path, run_search
    from tkheur.learning.heuristic import LearnedHeuristic, plan_batch

    h = LearnedHeuristic(_untrained(), backend="eager")
    free = generate_maps("forest", 1, seed=2, size=40)[0]
    cells = np.argwhere(free)
    rng = np.random.default_rng(0)
    queries = [(tuple(cells[i]), tuple(cells[j])) for i, j in rng.integers(len(cells), size=(7, 2))]
    got = plan_batch(free, queries, h, batch_size=3)
    assert len(got.results) == 7 and got.cnn_ms > 0 and got.search_ms > 0
    for (s, g), res in zip(queries, got.results):
        single, _ = h(free, s, g)
        batched = h.batch(free[None], [g])[0][0]
        np.testing.assert_allclose(batched, single, rtol=1e-4, atol=1e-3)
        want = run_search(free, s, g, PLANNERS["greedy"], single)
        assert res.found == want.found and (not res.found or is_valid_path(free, res.path, s, g))
    maps = np.stack(generate_maps("forest", 3, seed=4, size=40))
    maps[:, 0, 0] = maps[:, 39, 39] = True
    per_map = plan_batch(maps, [((0, 0), (39, 39))] * 3, h)
    for m, res in zip(maps, per_map.results):
        assert res.expanded == run_search(m, (0, 0), (39, 39), PLANNERS["greedy"], h(m, (0, 0), (39, 39))[0]).expanded
    with pytest.raises(ValueError, match="goal: .* is on an obstacle"):
        blocked = tuple(np.argwhere(~free)[0])
        plan_batch(free, [(queries[0][0], blocked)], h)
