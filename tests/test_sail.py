"""SaIL (tkheur.learning.sail): its features, its search, its DAgger rounds and its entry points."""

import json
import math

import numpy as np
import pytest
import torch
from scipy import ndimage

from tests.conftest import random_map
from tests.helpers import run_module
from tkheur.grid import reference as ref
from tkheur.grid.planning import PLANNERS, run_search
from tkheur.learning.checkpoint import load_checkpoint
from tkheur.learning.sail import (
    FEATURES,
    SailConfig,
    SailNet,
    SailScorer,
    diagonal,
    greedy_search,
    run_dagger,
    static_features,
)


class Lookup:
    """A score that ignores the search state: h of a (H, W) array."""

    def __init__(self, h):
        self.h = h

    def __call__(self, cells, g, depth, expansions):
        return self.h[cells[:, 0], cells[:, 1]]


def test_static_features_by_hand():
    free = np.ones((7, 9), bool)
    free[2, 3] = free[5, 6] = False
    goal = (6, 1)
    got = static_features(free, goal)
    D = math.hypot(7, 9)
    edt = ndimage.distance_transform_edt(free)
    for r in range(7):
        for c in range(9):
            want = [
                r / D,
                c / D,
                6 / D,
                1 / D,
                math.hypot(r - 6, c - 1) / D,
                (abs(r - 6) + abs(c - 1)) / D,
                edt[r, c] / D,
            ]
            np.testing.assert_allclose(got[r, c], want, rtol=1e-6, atol=1e-7)
    assert (static_features(np.ones((4, 4), bool), (0, 0))[..., 6] == 1.0).all()  # no obstacle: clipped at 1


def test_search_state_features_and_the_mlp_in_numpy_equal_torch():
    torch.manual_seed(0)
    free = np.ones((10, 12), bool)
    net = SailNet()
    scorer = SailScorer(net.numpy_layers(), free, (9, 11), residual=False)
    cells = np.array([[0, 0], [3, 4]])
    x = scorer.features(cells, np.array([2.5, 7.0]), np.array([2.0, 5.0]), 17)
    D = diagonal(free.shape)
    np.testing.assert_allclose(x[:, 7:], [[2.5 / D, 2 / D, 17 / 120], [7 / D, 5 / D, 17 / 120]], rtol=1e-6)
    assert x.shape == (2, len(FEATURES))
    with torch.no_grad():
        want = net(torch.from_numpy(x)).numpy() * D
    np.testing.assert_allclose(scorer(cells, np.array([2.5, 7.0]), np.array([2.0, 5.0]), 17), want, rtol=1e-5)


def test_greedy_search_with_a_fixed_score_is_algorithm_1(rng):
    """Two implementations of one algorithm: with a score that ignores the search state, the Python
    search equals the compiled kernel and the heapq reference, expansions, pushes and path."""
    for trial in range(12):
        free = random_map(rng, 18, 18, float(rng.uniform(0, 0.4)))
        s, g = (int(rng.integers(18)), int(rng.integers(18))), (int(rng.integers(18)), int(rng.integers(18)))
        free[s] = free[g] = True
        h = np.round(rng.normal(0, 2, free.shape) + np.hypot(*np.indices(free.shape) - np.array(g)[:, None, None]))
        h[rng.random(free.shape) < 0.03] = np.inf
        for cc in (True, False):
            got = greedy_search(free, s, g, Lookup(h), corner_cutting=cc).result
            kern = run_search(free, s, g, PLANNERS["greedy"], h, corner_cutting=cc)
            want = ref.search(free, s, g, "greedy", h, True, cc)
            for other in (kern, want):
                assert (got.found, got.expanded, got.evaluated) == (other.found, other.expanded, other.evaluated)
                np.testing.assert_array_equal(got.path, other.path)


def test_the_oracle_rollout_collects_k_states_labelled_with_the_exact_cost_to_go(rng):
    free = random_map(rng, 30, 30, 0.2)
    s, g = (0, 0), (29, 29)
    free[s] = free[g] = True
    ctg = ref.cost_to_go(free, g)  # scipy's Dijkstra: independent of the kernels
    if not math.isfinite(ctg[s]):
        pytest.skip("unsolvable draw")
    scorer = SailScorer(SailNet().numpy_layers(), free, g)
    roll = greedy_search(free, s, g, scorer, oracle=ctg, beta=1.0, k=12, rng=np.random.default_rng(1))
    assert roll.result.found and roll.result.cost == pytest.approx(ctg[s])  # beta 1: the oracle's greedy, optimal
    assert roll.features.shape == (12, len(FEATURES)) and roll.labels.shape == (12,)
    D = diagonal(free.shape)
    cells = np.rint(roll.features[:, :2] * D).astype(int)
    # residual labels: the cost-to-go over the straight line, both / D
    np.testing.assert_allclose(roll.labels + roll.features[:, 4], ctg[cells[:, 0], cells[:, 1]] / D, rtol=1e-5)


def _tiny(tmp_path, **kw):
    base = dict(env="forest", rounds=1, maps_per_round=2, k=5, episode=2000, epochs=2, val_maps=1,
                val_expansions=3000, generated_maps=3, out=str(tmp_path / "sail"), threads=1)  # fmt: skip
    return SailConfig(**{**base, **kw})


def test_a_dagger_round_grows_the_dataset_by_k_per_map_and_a_resume_goes_on(tmp_path, monkeypatch):
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    best = run_dagger(_tiny(tmp_path), lambda *_: None)
    ck = load_checkpoint(tmp_path / "sail" / "model.pt")
    assert ck["step"] == 1 and len(ck["dataset"]["y"]) == 2 * 5 and best["round"] == 1
    assert ck["config"]["method"] == "sail"
    run_dagger(_tiny(tmp_path, rounds=2), lambda *_: None, resume=ck)
    ck2 = load_checkpoint(tmp_path / "sail" / "model.pt")
    assert ck2["step"] == 2 and len(ck2["dataset"]["y"]) == 2 * 2 * 5
    torch.testing.assert_close(ck2["dataset"]["X"][:10], ck["dataset"]["X"])  # aggregated, not replaced
    assert [m["round"] for m in ck2["metrics"]] == [1, 2]
    assert (tmp_path / "sail" / "metrics.csv").read_text().count("\n") == 3


def test_train_sail_then_eval_sail_greedy(tmp_path):
    out = tmp_path / "s"
    args = ["--method", "sail", "--env", "forest", "--rounds", "1", "--maps-per-round", "2", "--k", "5", "--epochs",
            "1", "--val-maps", "1", "--generated-maps", "3", "--val-expansions", "3000", "--out", str(out)]  # fmt: skip
    p = run_module("train", args, tmp_path)
    assert p.returncode == 0, p.stderr
    assert "sail round 1/1" in p.stderr and (out / "best.pt").exists()
    res = tmp_path / "r.json"
    args = ["--methods", "optimal-greedy,sail-greedy", "--sail-model", str(out / "best.pt"), "--envs", "forest",
            "--limit", "2", "--out", str(res), "--max-expansions", "5000"]  # fmt: skip
    p = run_module("eval", args, tmp_path)
    assert p.returncode == 0, p.stderr
    rows = {r["method"]: r for r in json.loads(res.read_text())["results"]}
    assert rows["sail-greedy"]["n_maps"] == 2 and rows["sail-greedy"]["search_ms_median"] > 0


def test_sail_bad_input_is_one_line(tmp_path):
    p = run_module("train", ["--method", "sail", "--rounds", "0", "--out", str(tmp_path / "a")], tmp_path)
    assert p.returncode != 0 and "Traceback" not in p.stderr and "--rounds: must be a positive integer" in p.stderr
    p = run_module("train", ["--method", "nope"], tmp_path)
    assert p.returncode != 0 and "--method: unknown method 'nope'" in p.stderr
    p = run_module("eval", ["--methods", "sail-greedy", "--envs", "forest", "--limit", "1",
                            "--models-dir", str(tmp_path)], tmp_path)  # fmt: skip
    assert p.returncode != 0 and "Traceback" not in p.stderr and "--sail-model: no SaIL model for forest" in p.stderr


def test_a_sail_run_ships_with_its_card_and_validation_figures(tmp_path, data_dir, monkeypatch):
    from tkheur.evaluation.protocol import METHODS, evaluate_maps, summarize
    from tkheur.grid.maps import dataset_files, load_map
    from tkheur.learning.sail import SailModel
    from tkheur.zoo.sailship import ship_sail

    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    run_dagger(_tiny(tmp_path, val_expansions=2000), lambda *_: None)  # generated maps: a tiny run
    shipped = ship_sail(tmp_path / "sail", tmp_path / "models", str(data_dir), limit=2, say=lambda *_: None)
    assert shipped.weights.name == "forest-sail.pt" and shipped.card.read_text().startswith("# forest-sail")
    fig = json.loads(shipped.weights.with_suffix(".json").read_text())
    assert fig["eval"]["n_maps"] == 2 and fig["round"] == 1 and "--method sail --env forest" in fig["command"]
    files = dataset_files(data_dir, "forest", "validation")[:2]  # the same maps, evaluated here
    rows = evaluate_maps("forest", [load_map(f) for f in files], [f.name for f in files], [METHODS["sail-greedy"]],
                         providers={"sail": SailModel(shipped.weights)}, progress=False)  # fmt: skip
    assert fig["eval"]["sail_search_cost"] == pytest.approx(summarize(rows)[0]["search_cost_mean"])


def test_table_2_shows_the_measured_sail_beside_the_papers():
    from tkheur.evaluation.report import format_table2, table_rows

    def row(method, cost, path):
        return {"env": "forest", "method": method, "search_cost_mean": cost, "path_quality_mean": path,
                "evaluated_mean": cost * 2}  # fmt: skip

    results = {"results": [row("optimal-greedy", 250.0, 310.0), row("euclid-greedy", 9000.0, 330.0),
                           row("euclid-astar", 20000.0, 310.0), row("sail-greedy", 300.0, 320.0)]}  # fmt: skip
    line = next(ln for ln in format_table2(table_rows(results, {})).splitlines() if ln.startswith("| Forest"))
    cells = [c.strip() for c in line.split("|")]
    assert cells[6] == "300 (357) 1.200x" and cells[-2] == "320.0 (327)"  # ours (the paper's) and / optimal-greedy


def test_the_sail_table_names_the_winner_per_env(tmp_path):
    from tests.test_zoo import _training_ckpt
    from tkheur.learning.checkpoint import save_checkpoint
    from tkheur.zoo.registry import shipped_path
    from tkheur.zoo.ship import export
    from tkheur.zoo.tables import sail_table

    for env, cnn, sail in (("forest", 274.0, 253.0), ("mazes", 367.0, 900.0)):
        path = shipped_path(tmp_path, env, "sparse")
        save_checkpoint(path, export(_training_ckpt(env, "sparse")))
        path.with_suffix(".json").write_text(
            json.dumps({"eval": {"learned_search_cost": cnn, "learned_path_quality": 330.0}})
        )
        fig = {
            "sail_search_cost": sail,
            "optimal_search_cost": 250.0,
            "sail_path_quality": 320.0,
            "optimal_path_quality": 310.0,
        }
        (tmp_path / f"{env}-sail.json").write_text(json.dumps({"eval": fig}))
    lines = {
        ln.split("|")[1].strip(): [c.strip() for c in ln.split("|")] for ln in sail_table(tmp_path).splitlines()[2:]
    }
    assert lines["forest"][-2] == "sail-greedy" and lines["mazes"][-2] == "learned-greedy"
    assert lines["forest"][5] == f"{253 / 250:.3f}x" and lines["mazes"][6] == f"{1035 / 266:.3f}x"  # ours, the paper's


def test_eval_spread_reads_a_results_file(tmp_path):
    maps = []
    for i, (opt, sail) in enumerate([(100, 100), (100, 300), (200, 200), (100, 5000)]):
        for method, exp in (("optimal-greedy", opt), ("sail-greedy", sail)):
            maps.append({"env": "forest", "map": f"{i}.png", "method": method, "solvable": True, "found": True,
                         "expanded": exp})  # fmt: skip
    (tmp_path / "r.json").write_text(json.dumps({"results": [], "maps": maps}))
    p = run_module("eval.spread", [str(tmp_path / "r.json")], tmp_path)
    assert p.returncode == 0, p.stderr
    row = [c.strip() for c in p.stdout.splitlines()[2].split("|")]
    ratios = np.array([1.0, 3.0, 1.0, 50.0])
    assert row[1:5] == ["Forest", "sail-greedy", "4", f"{np.median(ratios):.2f}"]
    assert row[6] == "50.0" and row[7] == "50%" and row[8] == f"{100 * 5000 / 5600:.0f}%"
    (tmp_path / "bad.json").write_text("{")
    p = run_module("eval.spread", [str(tmp_path / "bad.json")], tmp_path)
    assert p.returncode != 0 and "Traceback" not in p.stderr and "not a readable results file" in p.stderr
