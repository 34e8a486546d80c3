"""The CI regression gate: the shipped sparse models, on the first validation maps of each env.

``models/gate.json`` holds one search-cost ceiling per env, written by ``python -m train.ship``
from the model's own full-split run (a margin over its figure on these maps, never looser than a
third of euclid-greedy's). This test fails when a change to the features, the model, the loader or
the search raises the learned-greedy search cost above it.

An env whose shipped model is itself above a third of euclid-greedy's cost (``meets_floor``
false in gate.json) cannot be given an honest threshold: its test is a strict xfail, which turns
into a failure as soon as a better model is shipped without updating gate.json.
"""

import json

import numpy as np
import pytest

from tkheur.evaluation.protocol import METHODS, evaluate_maps, summarize
from tkheur.grid.maps import ENVS, dataset_files, load_map
from tkheur.learning.heuristic import LearnedHeuristic
from tkheur.zoo import registry as zoo

ROOT = zoo.models_dir()


def _gate():
    path = ROOT / "gate.json"
    assert path.exists(), f"{path}: no gate file; ship the sparse models with python -m train.ship"
    return json.loads(path.read_text())


def test_gate_has_every_env_with_a_strict_threshold():
    gate = _gate()
    assert sorted(gate["envs"]) == sorted(ENVS), "every env needs a shipped sparse model and a threshold"
    for env, g in gate["envs"].items():
        assert (ROOT / g["model"]).exists(), f"{env}: {g['model']} is not in {ROOT}"
        assert g["threshold"] <= g["euclid"] / 3, f"{env}: threshold {g['threshold']} is looser than euclid / 3"
        assert g["meets_floor"] == (g["measured"] <= g["threshold"]), f"{env}: meets_floor disagrees with the figures"


@pytest.mark.parametrize("env", ENVS)
def test_shipped_sparse_model_holds_its_search_cost(env, data_dir, request):
    gate = _gate()
    g = gate["envs"].get(env)
    assert g is not None, f"{env}: no gate entry"
    if not g["meets_floor"]:
        request.applymarker(
            pytest.mark.xfail(
                strict=True,
                reason=(
                    f"{env}: the shipped sparse model ({g['measured']:.0f}) is above a third of euclid-greedy "
                    f"({g['euclid']:.0f}); "
                    "see RESULTS.md"
                ),
            )
        )
    files = dataset_files(data_dir, env, "validation")[: gate["maps"]]
    maps = [load_map(f) for f in files]
    h = LearnedHeuristic(ROOT / g["model"], backend="eager")  # the figures gate.json was made with
    assert h.target == "sparse" and h.env == env
    rows = evaluate_maps(
        env,
        maps,
        [f.name for f in files],
        [METHODS["learned-greedy"], METHODS["euclid-greedy"]],
        providers={"learned": h},
        progress=False,
    )
    s = {r["method"]: r for r in summarize(rows)}
    learned, euclid = s["learned-greedy"], s["euclid-greedy"]
    assert learned["n_solved"] == learned["n_solvable"], f"{env}: learned-greedy failed on a solvable map"
    assert learned["search_cost_mean"] <= g["threshold"], (
        f"{env}: learned-greedy search cost {learned['search_cost_mean']:.1f} over the gate {g['threshold']} "
        f"(shipped figure {g['measured']:.1f})"
    )
    assert learned["search_cost_mean"] <= euclid["search_cost_mean"] / 3
    assert np.isclose(euclid["search_cost_mean"], g["euclid"]), "euclid-greedy changed: the gate's baseline moved"


def _shipped_cnns():
    """The shipped CNNs the wide gate holds: every paper-size per-env model and the multi-env ones."""
    out = []
    for fig in sorted(ROOT.glob("*.json")):
        if fig.name == "gate.json":
            continue
        f = json.loads(fig.read_text())
        if f.get("method") == "sail" or f.get("model_size", "paper") != "paper" or "eval" not in f:
            continue
        out.append(fig.stem)
    return out


@pytest.mark.parametrize("name", _shipped_cnns())
def test_every_shipped_model_holds_its_own_figure(name, data_dir):
    """Each shipped CNN under ``--cnn-backend auto`` (its recorded choice) on the first validation maps
    of each of its envs: at most MODEL_MARGIN times the figure its shipping measured there under that
    same backend (``first_learned``; ``eager_first_learned`` is eager torch's). A regression in the
    features, the model, a backend or the search fails it."""
    from tkheur.zoo.gate import MODEL_MARGIN

    fig = json.loads((ROOT / f"{name}.json").read_text())
    per_env = fig.get("eval_by_env") or {fig["env"]: fig["eval"]}
    h = LearnedHeuristic(ROOT / f"{name}.pt", backend="auto")
    same = lambda b: (b or "").removesuffix("-bf16")  # noqa: E731  (a CPU without bfloat16 runs the float32 form)
    backends = {same(e.get("backend")) for e in per_env.values()}
    assert backends == {same(h.backend)}, f"{name}: figures of {backends}, run under {h.backend}"
    for env, e in per_env.items():
        files = dataset_files(data_dir, env, "validation")[: e["first_maps"]]
        rows = evaluate_maps(
            env, [load_map(f) for f in files], [f.name for f in files], [METHODS["learned-greedy"]],
            providers={"learned": h}, progress=False,
        )  # fmt: skip
        got = summarize(rows)[0]
        assert got["n_solved"] == got["n_solvable"], f"{name} on {env}: failed on a solvable map"
        assert got["search_cost_mean"] <= MODEL_MARGIN * e["first_learned"], (
            f"{name} ({h.backend}) on {env}: search cost {got['search_cost_mean']:.1f} over {MODEL_MARGIN}x its "
            f"shipped figure {e['first_learned']:.1f}"
        )


def test_the_wide_gate_holds_every_model():
    """Every per-env model of the 3 targets, and the multi-env model, is in the wide gate."""
    names = set(_shipped_cnns())
    assert {f"{e}-{t}" for e in ENVS for t in ("bd", "sparse", "sparse-td")} <= names
    assert "all-bd" in names


def test_gate_fails_a_model_that_learned_nothing(data_dir):
    """The gate can fail: the forest model with its output layer zeroed (the residual alone is left,
    a straight-line heuristic) must land above forest's threshold."""
    import torch

    gate = _gate()
    g = gate["envs"]["forest"]
    files = dataset_files(data_dir, "forest", "validation")[: gate["maps"]]
    h = LearnedHeuristic(ROOT / g["model"], backend="eager")  # the figures gate.json was made with
    last = [m for m in h.model.modules() if isinstance(m, torch.nn.Conv2d)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    rows = evaluate_maps(
        "forest",
        [load_map(f) for f in files],
        [f.name for f in files],
        [METHODS["learned-greedy"]],
        providers={"learned": h},
        progress=False,
    )
    assert summarize(rows)[0]["search_cost_mean"] > g["threshold"]


ALTERNATING_GAPS_BAR = 1.5  # not in the paper; the bar issue 10 set for it


def paper_ratio(env: str) -> float:
    """The paper's Table 2 ratio of Learned (Sparse) search cost to optimal-greedy's for ``env``."""
    from tkheur.evaluation.tables import paper_tables

    t = paper_tables()
    if (env, "learned_sparse_greedy") not in t:
        return ALTERNATING_GAPS_BAR
    return t[(env, "learned_sparse_greedy")][0] / t[(env, "optimal_greedy")][0]


@pytest.mark.parametrize("env", ENVS)
def test_shipped_sparse_model_against_the_papers_ratio(env, data_dir, request):
    """An independent bar, not the model's own figure: on the gate's maps, the shipped sparse
    model's search cost over optimal-greedy's (both computed here) is at most the paper's ratio.
    Where gate.json records the model above that ratio the test is a strict xfail, so a model that
    reaches the paper without its gate entry being renewed fails here too."""
    gate = _gate()
    g = gate["envs"][env]
    bar = paper_ratio(env)
    if g["measured"] / g["optimal"] > bar:
        request.applymarker(
            pytest.mark.xfail(
                strict=True,
                reason=(
                    f"{env}: the shipped sparse model is {g['measured'] / g['optimal']:.2f}x optimal-greedy on these "
                    "maps; "
                    f"the paper's ratio is {bar:.2f}x (RESULTS.md, issue 10)"
                ),
            )
        )
    files = dataset_files(data_dir, env, "validation")[: gate["maps"]]
    h = LearnedHeuristic(ROOT / g["model"], backend="eager")
    rows = evaluate_maps(
        env,
        [load_map(f) for f in files],
        [f.name for f in files],
        [METHODS["learned-greedy"], METHODS["optimal-greedy"]],
        providers={"learned": h},
        progress=False,
    )
    s = {r["method"]: r for r in summarize(rows)}
    ratio = s["learned-greedy"]["search_cost_mean"] / s["optimal-greedy"]["search_cost_mean"]
    assert ratio <= bar, f"{env}: {ratio:.2f}x optimal-greedy, the paper's ratio is {bar:.2f}x"


def test_paper_ratio_reads_table_2():
    """The bar itself, from the paper's numbers as printed (forest: 308 / 252)."""
    assert paper_ratio("forest") == pytest.approx(308 / 252)
    assert paper_ratio("multiple_bugtraps") == pytest.approx(1697 / 274)
    assert paper_ratio("alternating_gaps") == ALTERNATING_GAPS_BAR
