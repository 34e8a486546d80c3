"""Shipped models: float16 export, the no-``--model`` default of eval, cards, and gate thresholds."""

import json
import os
import subprocess
import sys
from dataclasses import asdict

import numpy as np
import pytest
import torch

from tests.helpers import TINY, run_eval, run_module
from tkheur.grid.fields import cost_to_go
from tkheur.grid.generators import generate_maps
from tkheur.grid.maps import dataset_files, default_query, load_map
from tkheur.grid.planning import MODE_GREEDY, run_search
from tkheur.learning.checkpoint import load_checkpoint, save_checkpoint
from tkheur.learning.config import TrainConfig, train_command
from tkheur.learning.heuristic import LearnedHeuristic
from tkheur.learning.model import HeuristicNet, ModelConfig
from tkheur.zoo import registry as zoo
from tkheur.zoo.cards import model_card
from tkheur.zoo.gate import gate_threshold
from tkheur.zoo.ship import WorseThanShipped, export, ship
from tkheur.zoo.tables import cells_table, multi_env_table


def _training_ckpt(env="forest", target="sparse", **cfg):
    torch.manual_seed(0)
    model = HeuristicNet(ModelConfig(goal_residual=1.0))
    for m in model.modules():  # non-trivial BatchNorm statistics
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 1.5)
    opt = torch.optim.Adam(model.parameters())
    return {
        "model": model.state_dict(),
        "model_config": model.cfg.to_dict(),
        "optimizer": opt.state_dict(),
        "step": 7,
        "rng": {},
        "config": asdict(TrainConfig(env=env, target=target, **cfg)),
        "metrics": {"val_mae": 1.0},
    }


def test_fp16_export_is_half_the_size_and_gives_the_same_heuristic(tmp_path):
    ckpt = _training_ckpt()
    save_checkpoint(tmp_path / "model.pt", ckpt)
    save_checkpoint(tmp_path / "ship.pt", export(ckpt, fp16=True))
    shipped = load_checkpoint(tmp_path / "ship.pt")
    assert shipped["shipped"]["dtype"] == "float16" and "optimizer" not in shipped
    assert all(v.dtype == torch.float16 for v in shipped["model"].values() if v.is_floating_point())
    assert (tmp_path / "ship.pt").stat().st_size < 0.6 * (tmp_path / "model.pt").stat().st_size
    free = generate_maps("forest", 1, seed=3)[0]
    s, g = (0, 0), (free.shape[0] - 1, free.shape[1] - 1)
    h32, _ = LearnedHeuristic(tmp_path / "model.pt")(free, s, g)
    h16, _ = LearnedHeuristic(tmp_path / "ship.pt")(free, s, g)
    assert h16.dtype == np.float64 and h16.shape == free.shape
    assert np.max(np.abs(h32 - h16)) < 1e-2 * max(1.0, np.max(np.abs(h32)))
    assert not np.array_equal(h32, h16)  # the weights really were rounded


def test_shipped_model_cannot_resume(tmp_path):
    (tmp_path / "run").mkdir()
    save_checkpoint(tmp_path / "run" / "model.pt", export(_training_ckpt()))
    p = run_module("train", ["--resume", "--out", str(tmp_path / "run")], tmp_path, timeout=300)
    assert p.returncode == 2 and "is a shipped model" in p.stderr and "Traceback" not in p.stderr


def test_train_command_round_trips_through_the_parser():
    from train.main import build_parser, make_config

    cfg = asdict(
        TrainConfig(env="mazes", target="sparse-td", steps=500, ema=0.99, sparse_paths=8, residual=False, out="runs/x")
    )
    cmd = train_command(cfg)
    assert cmd.startswith("python -m train --env mazes --target sparse-td --steps 500")
    again = asdict(make_config(build_parser().parse_args(cmd.split()[3:])))
    assert again == cfg


def test_gate_threshold_never_looser_than_a_third_of_euclid():
    assert gate_threshold(100.0, 9000.0) == 150.0  # the margin
    assert gate_threshold(2000.0, 6000.0) == 2000.0  # capped at euclid / 3
    assert gate_threshold(5000.0, 6000.0) == 2000.0  # even when the model is worse: the gate then fails it


def test_eval_without_model_uses_the_shipped_models(tmp_path):
    models = tmp_path / "models"
    models.mkdir()
    save_checkpoint(zoo.shipped_path(models, "forest", "sparse"), export(_training_ckpt("forest", "sparse")))
    out = tmp_path / "r.json"
    p = run_eval(
        ["--envs", "forest,mazes", "--generated", "1", "--methods", "optimal-greedy,learned-greedy"]
        + ["--models-dir", str(models), "--out", str(out)],
        tmp_path,
        TKHEUR_MODELS=None,
    )
    assert p.returncode == 0, p.stderr
    assert "learned-greedy: no shipped model for mazes; left out there" in p.stderr
    res = json.loads(out.read_text())
    assert res["protocol"]["models"]["forest"][0]["path"].endswith("forest-sparse.pt")
    methods = {(r["env"], r["method"]) for r in res["results"]}
    assert ("forest", "learned-greedy") in methods and ("mazes", "learned-greedy") not in methods
    # with TKHEUR_MODELS instead of the flag, and no shipped model of the asked target at all
    p = run_eval(
        ["--envs", "forest", "--generated", "1", "--methods", "learned-bd-greedy", "--out", str(out)],
        tmp_path,
        TKHEUR_MODELS=models,
    )
    assert p.returncode == 2 and "no shipped model" in p.stderr and "learned-bd-greedy" in p.stderr


def _greedy_expansions(h, data_dir, split: str, n: int) -> list:
    """Expanded vertices of greedy search with heuristic ``h`` on the first ``n`` forest maps of ``split``
    under the protocol's query, for the maps it solves: the figures a ship must agree with."""
    from tkheur.grid.maps import dataset_files, default_query, load_map
    from tkheur.grid.planning import MODE_GREEDY, run_search

    out = []
    for f in dataset_files(data_dir, "forest", split)[:n]:
        m = load_map(f)
        s, g = default_query("forest", m.shape)
        res = run_search(m, s, g, MODE_GREEDY, h(m, s, g)[0])
        out += [res.expanded] if res.found else []
    return out


def test_ship_writes_weights_card_figures_and_gate(tmp_path, data_dir, monkeypatch):
    run = tmp_path / "runs" / "forest-sparse"
    run.mkdir(parents=True)
    save_checkpoint(run / "model.pt", _training_ckpt("forest", "sparse", steps=7))
    (run / "metrics.csv").write_text("step,val_mae,val_search_cost,elapsed_s\n7,3.5,300,12.5\n")
    shipped = ship(run, tmp_path / "models", str(data_dir), limit=3, say=lambda m: None)
    fig = json.loads((tmp_path / "models" / "forest-sparse.json").read_text())
    assert fig["eval"]["n_maps"] == 3 and fig["train"]["val_mae"] == 3.5 and fig["train"]["wall_s"] == 12.5
    e = fig["eval"]  # the 1% rule: float16 ships only at most 1% above float32's search cost
    assert fig["dtype"] == ("float16" if e["fp16_search_cost"] <= 1.01 * e["fp32_search_cost"] else "float32")
    assert shipped.weights.exists()
    dtypes = {v.dtype for k, v in load_checkpoint(shipped.weights)["model"].items() if v.is_floating_point()}
    assert dtypes == ({torch.float16} if fig["dtype"] == "float16" else {torch.float32})
    card = shipped.card.read_text()
    assert "python -m train --env forest --target sparse --steps 7" in card and "3.50 cells" in card
    gate = json.loads((tmp_path / "models" / "gate.json").read_text())
    g = gate["envs"]["forest"]
    # the gate's tests run eager torch: its threshold comes from the eager figure of the weights that ship
    assert e["eager_search_cost"] == pytest.approx(
        e["fp16_search_cost" if fig["dtype"] == "float16" else "fp32_search_cost"]
    )
    assert g["threshold"] == gate_threshold(e["eager_first_learned"], e["first_euclid"])
    assert (tmp_path / "models" / "forest-sparse.csv").exists()
    # --cnn-backend auto: aot-bf16 only at most 1% above eager's search cost on the selection maps, measured again
    c = fig["cnn_backend"]
    assert c["eager_search_cost"] == pytest.approx(fig["selection"]["learned_search_cost"])  # chosen on selection
    assert c["candidate"] == "aot-bf16"
    costs = _greedy_expansions(LearnedHeuristic(shipped.weights, backend="aot-bf16"), data_dir, "selection", 3)
    assert c["bf16_search_cost"] == pytest.approx(float(np.mean(costs)))
    if c["bf16_search_cost"] <= 1.01 * c["eager_search_cost"]:
        assert c["backend"] == "aot-bf16" and c["exact_ms"] == []
    else:  # refused: the faster float32 backend, as timed
        times = dict(c["exact_ms"])
        assert set(times) == {"compile", "aot"} and c["backend"] == min(times, key=times.get)
    from tkheur.learning import heuristic

    monkeypatch.setattr(heuristic, "cpu_has_bf16", lambda: True)  # the record as it is (see the next test)
    assert LearnedHeuristic(shipped.weights).backend == c["backend"] and "--cnn-backend auto" in card
    # the validation figures are the default backend's, as python -m eval runs it, searched again here
    assert e["backend"] == c["backend"]
    solved = _greedy_expansions(LearnedHeuristic(shipped.weights, backend=c["backend"]), data_dir, "validation", 3)
    assert e["learned_search_cost"] == pytest.approx(float(np.mean(solved))) and e["learned_solved"] == len(solved)
    assert e["first_learned"] == pytest.approx(float(np.mean(solved)))  # fewer than 10 maps: all of them
    assert f"learned-greedy (this model, {fig['dtype']}, {c['backend']})" in card and "Under eager torch" in card
    # a model shipped before: its learned figures were eager's; reading it again moves them to eager_*
    from tkheur.zoo.reread import restamp_default_backend

    old = {k: v for k, v in fig.items() if k != "eval"}
    old["eval"] = {k: v for k, v in e.items() if k != "backend" and not k.startswith("eager_")}
    old["eval"].update(learned_search_cost=e["eager_search_cost"], first_learned=e["eager_first_learned"])
    (tmp_path / "models" / "forest-sparse.json").write_text(json.dumps(old))
    again = restamp_default_backend(shipped.weights, str(data_dir), say=lambda m: None)["eval"]
    assert again["eager_search_cost"] == e["eager_search_cost"] and again["backend"] == c["backend"]
    assert again["learned_search_cost"] == pytest.approx(float(np.mean(solved)))
    twice = restamp_default_backend(shipped.weights, str(data_dir), say=lambda m: None)["eval"]
    assert twice["eager_search_cost"] == e["eager_search_cost"]  # a second reading keeps eager's
    assert json.loads((tmp_path / "models" / "gate.json").read_text()) == gate  # the gate stays as it was
    # a model shipped before the selection split: its selection figures read later, on maps its run saw
    from tkheur.zoo.reread import read_selection
    from tkheur.zoo.ship import refuse_if_worse

    with pytest.raises(ValueError, match="has selection figures already"):
        read_selection(shipped.weights, str(data_dir), say=lambda m: None, limit=2)
    bare = json.loads((tmp_path / "models" / "forest-sparse.json").read_text())
    bare.pop("selection")
    (tmp_path / "models" / "forest-sparse.json").write_text(json.dumps(bare))
    sel = read_selection(shipped.weights, str(data_dir), say=lambda m: None, limit=2)["selection"]
    got = _greedy_expansions(LearnedHeuristic(shipped.weights, backend="eager"), data_dir, "selection", 2)
    assert sel["n_maps"] == 2 and sel["seen_in_training"] and sel["split"] == "selection"
    assert sel["learned_search_cost"] == pytest.approx(float(np.mean(got)))
    assert "run trained on them" in (tmp_path / "models" / "forest-sparse.md").read_text()
    refuse_if_worse(tmp_path / "models", "forest-sparse", 2, 1e9, shipped.weights, 7)  # not comparable: no refusal
    bare["selection"] = {**sel, "seen_in_training": False}
    (tmp_path / "models" / "forest-sparse.json").write_text(json.dumps(bare))
    with pytest.raises(WorseThanShipped):  # the same figures, held out: a worse run is refused
        refuse_if_worse(tmp_path / "models", "forest-sparse", 2, 1e9, shipped.weights, 7)


def test_the_exact_fallback_is_the_faster_float32_backend_as_timed(tmp_path):
    """Where bfloat16 is refused, shipping times compile and aot on the model in turns and records the
    faster: both are timed, each figure a positive median."""
    from tkheur.zoo.backend import time_exact

    path = tmp_path / "m.pt"
    save_checkpoint(path, export(_training_ckpt("forest", "sparse")))
    said = []
    got = time_exact(path, said.append, side=32, repeats=3)
    assert [b for b, _ in got] == ["compile", "aot"] and all(t > 0 for _, t in got)
    assert "compile" in said[0] and "aot" in said[0]


def test_auto_backend_reads_the_shipped_choice(tmp_path, monkeypatch):
    """``auto`` (the default) runs a shipped model under the backend recorded when it shipped; a
    training checkpoint, or a shipped model with no record, runs under compile; a named backend wins.
    On a CPU without native bfloat16, a bfloat16 record runs in its float32 form (on the CPU only)."""
    from tkheur.learning import heuristic

    monkeypatch.setattr(heuristic, "cpu_has_bf16", lambda: True)
    save_checkpoint(tmp_path / "run.pt", _training_ckpt())
    shipped = export(load_checkpoint(tmp_path / "run.pt"))
    save_checkpoint(tmp_path / "plain.pt", shipped)
    save_checkpoint(tmp_path / "bf16.pt", {**shipped, "shipped": {**shipped["shipped"], "cnn_backend": "bf16"}})
    assert LearnedHeuristic(tmp_path / "run.pt").backend == "compile"
    assert LearnedHeuristic(tmp_path / "plain.pt").backend == "compile"
    assert LearnedHeuristic(tmp_path / "bf16.pt").backend == "bf16"
    assert LearnedHeuristic(tmp_path / "bf16.pt", backend="eager").backend == "eager"
    monkeypatch.setattr(heuristic, "cpu_has_bf16", lambda: False)
    assert LearnedHeuristic(tmp_path / "bf16.pt").backend == "eager"
    assert LearnedHeuristic(tmp_path / "bf16.pt", backend="bf16").backend == "bf16"  # asked for by name
    for record, cpu in (("aot-bf16", "aot"), ("compile-bf16", "compile"), ("aot", "aot"), ("compile", "compile")):
        ckpt = {"shipped": {"cnn_backend": record}}
        assert heuristic.resolve_backend("auto", ckpt) == cpu
        assert heuristic.resolve_backend("auto", ckpt, "cuda") == record
    for argv, needle in (
        (["--pick-backend", str(tmp_path / "run.pt")], "not a shipped model"),
        (["--pick-backend", str(tmp_path / "bf16.pt")], "not a shipped model"),
    ):
        p = run_module("train.ship", argv, tmp_path, timeout=300)
        assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr
    (tmp_path / "bf16.json").write_text("{}")
    p = run_module("train.ship", ["--pick-backend", str(tmp_path / "bf16.pt")], tmp_path, timeout=300)
    assert p.returncode == 2 and "--data-dir" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize(
    "args,needle",
    [
        (["/nonexistent/run"], "/nonexistent/run: no checkpoint"),
        (["RUN"], "--data-dir: shipping evaluates on the real validation split"),
        (["RUN", "--limit", "0"], "--limit: must be >= 1"),
        (["RUN", "--default-figures"], "--data-dir: --default-figures evaluates on the real dataset"),
        (["RUN", "--selection-figures"], "--data-dir: --selection-figures evaluates on the real dataset"),
        (["RUN", "--default-figures", "--data-dir", "TMP"], "run: not a shipped model"),
        (["RUN/model.pt", "--selection-figures", "--data-dir", "TMP"], "model.pt: not a shipped model"),
    ],
)
def test_ship_bad_input_one_line_error(tmp_path, args, needle):
    (tmp_path / "run").mkdir()
    save_checkpoint(tmp_path / "run" / "model.pt", _training_ckpt())
    where = {"RUN": str(tmp_path / "run"), "RUN/model.pt": str(tmp_path / "run" / "model.pt"), "TMP": str(tmp_path)}
    argv = [where.get(a, a) for a in args]
    p = run_module("train.ship", [*argv, "--models-dir", str(tmp_path / "m")], tmp_path, timeout=300)
    assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "m").exists()


def test_shipped_lookup_finds_a_multi_environment_model(tmp_path, monkeypatch):
    from tkheur.learning.checkpoint import save_checkpoint
    from tkheur.learning.config import TrainConfig
    from tkheur.learning.training import Trainer
    from tkheur.zoo.registry import load_shipped
    from tkheur.zoo.ship import export

    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    t = Trainer(
        TrainConfig(
            env="forest,mazes",
            target="sparse",
            steps=1,
            batch_size=2,
            val_maps=1,
            generated_maps=4,
            device="cpu",
            out=str(tmp_path / "run"),
            threads=1,
        ),
        say=lambda *_: None,
    )
    root = tmp_path / "models"
    root.mkdir()
    save_checkpoint(root / "forest+mazes-sparse.pt", export(t.state()))
    got = load_shipped(root, ["forest", "mazes", "shifting_gaps"], ["learned"])
    assert set(got) == {"forest", "mazes"}
    assert got["forest"]["learned"] is got["mazes"]["learned"] and got["forest"]["learned"].envs == ["forest", "mazes"]


def test_learned_greedy_takes_the_best_shipped_model_of_its_env(tmp_path):
    from tkheur.zoo.registry import best_shipped, load_shipped

    root = tmp_path / "models"
    root.mkdir()
    for target, cost in (("sparse", 900.0), ("bd", 300.0), ("sparse-td", 500.0)):
        save_checkpoint(zoo.shipped_path(root, "forest", target), export(_training_ckpt("forest", target)))
        (root / f"forest-{target}.json").write_text(json.dumps({"eval": {"learned_search_cost": cost}}))
    assert best_shipped(root, "forest") == zoo.shipped_path(root, "forest", "bd")
    got = load_shipped(root, ["forest"], ["learned", "learned-sparse"])["forest"]
    assert got["learned"].target == "bd" and got["learned-sparse"].target == "sparse"
    for target in ("bd", "sparse-td"):
        (root / f"forest-{target}.json").write_text(json.dumps({"eval": {"learned_search_cost": 900.0}}))
    assert best_shipped(root, "forest") == zoo.shipped_path(root, "forest", "sparse")  # a tie goes to sparse
    # with selection figures on every candidate, those decide, whatever validation reads
    for target, val, sel in (("sparse", 100.0, 700.0), ("bd", 900.0, 400.0), ("sparse-td", 800.0, 600.0)):
        fig = {"eval": {"learned_search_cost": val}, "selection": {"learned_search_cost": sel}}
        (root / f"forest-{target}.json").write_text(json.dumps(fig))
    assert best_shipped(root, "forest") == zoo.shipped_path(root, "forest", "bd")
    # one candidate without them (shipped before the split): the validation figures compare all three
    (root / "forest-sparse-td.json").write_text(json.dumps({"eval": {"learned_search_cost": 800.0}}))
    assert best_shipped(root, "forest") == zoo.shipped_path(root, "forest", "sparse")


def test_glance_table_takes_each_envs_best_shipped_model(tmp_path):
    """Hand-made figures: the table's row of an env is its lowest-search-cost model, with the ratio
    computed from those figures and the paper's Table 2 ratio beside it."""
    import json

    from tkheur.zoo.tables import glance_table

    def ship_fake(name, step, learned, optimal=250.0, euclid=9000.0):
        (tmp_path / f"{name}.pt").write_bytes(b"")
        ev = {"learned_search_cost": learned, "optimal_search_cost": optimal, "euclid_search_cost": euclid}
        (tmp_path / f"{name}.json").write_text(json.dumps({"name": name, "step": step, "eval": ev}))

    ship_fake("forest-sparse", 500, 400.0)
    ship_fake("forest-bd", 900, 300.0)
    rows = [ln for ln in glance_table(tmp_path).splitlines() if ln.startswith("| forest |")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cells[3] == "**300**" and cells[4] == f"{300 / 250:.3f}x" and cells[5] == f"{308 / 252:.3f}x"
    assert "forest-bd" in cells[6] and "(900)" in cells[6]


def test_ship_a_multi_environment_model_per_environment(tmp_path, data_dir):
    """A model trained on forest and mazes ships as forest+mazes-<target> with figures per env: each
    env's optimal-greedy figure is greedy search on that env's BD field (tkheur.plan here) under
    its own query, the totals cover both, and eval's shipped lookup serves both envs with it."""
    import tkheur

    tiny = ["--steps", "2", *TINY[2:]]  # the smoke budget, in 2 steps
    p = run_module("train", ["--env", "forest,mazes", *tiny, "--out", str(tmp_path / "run")], tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr
    out = tmp_path / "models"
    p = run_module(
        "train.ship",
        [str(tmp_path / "run"), "--models-dir", str(out), "--limit", "2"],
        tmp_path,
        timeout=600,
        TKHEUR_DATA=data_dir,
    )
    assert p.returncode == 0, p.stderr
    fig = json.loads((out / "forest+mazes-bd.json").read_text())
    assert fig["envs"] == ["forest", "mazes"] and fig["eval"]["n_maps"] == 4
    for e in ("forest", "mazes"):
        costs = []
        for f in dataset_files(data_dir, e, "validation")[:2]:
            free = load_map(f)
            s, g = default_query(e, free.shape)
            costs.append(tkheur.plan(free, s, g, "greedy", "optimal").expanded)
        assert fig["eval_by_env"][e]["optimal_search_cost"] == pytest.approx(np.mean(costs))
    card = (out / "forest+mazes-bd.md").read_text()
    assert "| forest | 2 |" in card and "| mazes | 2 |" in card
    assert not (out / "gate.json").exists()  # the gate holds per-env models only
    from tkheur.zoo import registry as zoo

    served = zoo.load_shipped(out, ["forest", "mazes"], ["learned-bd"])
    assert set(served) == {"forest", "mazes"} and served["forest"]["learned-bd"] is served["mazes"]["learned-bd"]


def test_cells_table_counts_the_cells_at_the_papers_ratio(tmp_path):
    """``train.ship --cells``: each cell's ratio against the paper's, read here from the CSV itself."""
    import csv
    from importlib import resources

    rows = list(csv.DictReader(resources.files("tkheur").joinpath("data/paper_tables.csv").read_text().splitlines()))
    paper = {(r["env"], r["column"]): float(r["search_cost"]) for r in rows}
    opt = paper[("forest", "optimal_greedy")]
    bar_sparse, bar_bd = paper[("forest", "learned_sparse_greedy")] / opt, paper[("forest", "learned_bd_greedy")] / opt
    root = tmp_path / "models"
    root.mkdir()

    def model(name, ratio):
        (root / f"{name}.pt").write_bytes(b"")
        (root / f"{name}.json").write_text(
            json.dumps({"eval": {"learned_search_cost": 200.0 * ratio, "optimal_search_cost": 200.0}})
        )

    model("forest-sparse", bar_sparse * 0.99)  # under: sparse and learned-greedy (the best) both count
    model("forest-bd", bar_bd * 1.01)  # over
    model("alternating_gaps-sparse-td", 1.49)  # under the 1.5x bar; also alternating_gaps' best model
    table, met, total = cells_table(root)
    assert (met, total) == (4, 32)
    forest = next(line for line in table.splitlines() if line.startswith("| forest |"))
    assert (
        f"**{bar_sparse * 0.99:.3f}x** ({bar_sparse:.2f}x)" in forest
        and f"| {bar_bd * 1.01:.3f}x ({bar_bd:.2f}x) |" in forest
    )
    assert table.count("missing") == 32 - 5


def test_multi_env_table_puts_each_env_beside_its_own_models(tmp_path):
    """The multi-environment section of RESULTS.md and ``--cells``: per env, the multi-environment
    model's ratio from its ``eval_by_env``, the env's own model of the target and its best model."""
    import csv
    from importlib import resources

    rows = list(csv.DictReader(resources.files("tkheur").joinpath("data/paper_tables.csv").read_text().splitlines()))
    paper = {(r["env"], r["column"]): float(r["search_cost"]) for r in rows}
    root = tmp_path / "models"
    root.mkdir()
    assert multi_env_table(root) is None

    def fig(name, **extra):
        (root / f"{name}.pt").write_bytes(b"")
        (root / f"{name}.json").write_text(json.dumps(extra))

    fig(
        "forest+mazes-bd",
        step=700,
        envs=["forest", "mazes"],
        eval_by_env={
            "forest": {"learned_search_cost": 300.0, "optimal_search_cost": 250.0},
            "mazes": {"learned_search_cost": 900.0, "optimal_search_cost": 300.0},
        },
    )
    fig("forest-bd", eval={"learned_search_cost": 275.0, "optimal_search_cost": 250.0})
    fig("forest-sparse", eval={"learned_search_cost": 260.0, "optimal_search_cost": 250.0})
    table = multi_env_table(root)
    forest = next(line for line in table.splitlines() if "| forest |" in line)
    bar = paper[("forest", "learned_bd_greedy")] / paper[("forest", "optimal_greedy")]
    assert (
        forest
        == f"| forest+mazes-bd | 700 | forest | {300 / 250:.3f}x | {275 / 250:.3f}x | {260 / 250:.3f}x | {bar:.2f}x |"
    )
    mazes = next(line for line in table.splitlines() if "| mazes |" in line)
    assert f"| {900 / 300:.3f}x | - | - |" in mazes  # mazes has no model of its own here


def test_compare_prints_curves_at_common_steps(tmp_path):
    """``python -m train.compare``: the common steps only, each run's best and median over them."""
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    va = {100: 900.0, 200: 500.0, 300: 700.0}
    vb = {100: 800.0, 200: 600.0, 300: 400.0, 400: 100.0}  # step 400 is b's alone
    for d, v in ((a, va), (b, vb)):
        (d / "metrics.csv").write_text("step,loss,val_search_cost\n" + "".join(f"{s},0.1,{x}\n" for s, x in v.items()))
    p = run_module("train.compare", [str(a), str(b)], tmp_path, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "| 300 | 700.0 | 400.0 |" in p.stdout and "| 400 |" not in p.stdout
    assert "a: best 500.0 at step 200; median 700.0 over the 3 common steps (100-300)" in p.stdout
    assert "b: best 400.0 at step 300; median 600.0" in p.stdout
    p = run_module("train.compare", [str(a), str(b), "--column", "nope"], tmp_path, timeout=300)
    assert p.returncode == 2 and "--column: " in p.stderr and "Traceback" not in p.stderr


def test_ship_refuses_to_replace_a_better_shipped_model(tmp_path, data_dir):
    """A run whose search cost on the same selection maps is worse than the shipped model's leaves
    every shipped file as it was (exit code 1 from the command); figures on other maps, or a shipped
    model with validation figures alone (shipped before the selection split), do not block; --force
    replaces. Every choice reads the selection split; the validation figures are reported beside."""
    run = tmp_path / "runs" / "forest-sparse"
    run.mkdir(parents=True)
    save_checkpoint(run / "model.pt", _training_ckpt("forest", "sparse", steps=7))
    models = tmp_path / "models"
    models.mkdir()
    # a shipped model far better on validation, with no selection figures: not comparable, so it is replaced
    (models / "forest-sparse.json").write_text(json.dumps({"eval": {"learned_search_cost": 1.0, "n_maps": 2}}))
    first = ship(run, models, str(data_dir), limit=2, say=lambda m: None)
    cost = first.figures["selection"]["learned_search_cost"]
    assert first.figures["selection"]["n_maps"] == 2 and first.figures["selection"]["split"] == "selection"
    assert first.figures["eval"]["n_maps"] == 2 and first.figures["eval"]["split"] == "validation"
    assert cost > 2.0 and "Selection split (2 maps" in (models / "forest-sparse.md").read_text()
    # the selection figure is that of the first two selection maps: train/720.png and 721.png of the real data
    sel = [load_map(f) for f in dataset_files(data_dir, "forest", "selection")[:2]]
    assert [f.name for f in dataset_files(data_dir, "forest", "selection")[:2]] == ["720.png", "721.png"]
    expected = []
    for m in sel:  # optimal-greedy written out: greedy search on the exact cost-to-go of the protocol's goal
        s, g = default_query("forest", m.shape)
        expected.append(run_search(m, s, g, MODE_GREEDY, cost_to_go(m, g).astype(np.float64)).expanded)
    assert first.figures["selection"]["optimal_search_cost"] == pytest.approx(np.mean(expected))
    # now pretend the shipped one is twice as good on the same 2 selection maps
    fig = json.loads((models / "forest-sparse.json").read_text())
    fig["selection"]["learned_search_cost"] = cost / 2
    (models / "forest-sparse.json").write_text(json.dumps(fig))
    before = {p.name: p.read_bytes() for p in models.iterdir()}
    p = run_module(
        "train.ship",
        [str(run), "--models-dir", str(models), "--limit", "2", "--data-dir", str(data_dir)],
        tmp_path,
        drop=("TKHEUR_MODELS",),
        timeout=600,
    )
    assert p.returncode == 1, p.stderr
    assert "refused" in p.stderr and "worse than the shipped forest-sparse" in p.stderr and "Traceback" not in p.stderr
    assert {q.name: q.read_bytes() for q in models.iterdir()} == before  # nothing replaced, no temporary left
    with pytest.raises(WorseThanShipped):
        ship(run, models, str(data_dir), limit=2, say=lambda m: None)
    forced = ship(run, models, str(data_dir), limit=2, say=lambda m: None, force=True)
    shipped = json.loads((models / "forest-sparse.json").read_text())
    assert shipped["selection"]["learned_search_cost"] == pytest.approx(cost)
    assert forced.figures["selection"]["learned_search_cost"] == pytest.approx(cost)
    assert not [q for q in models.iterdir() if q.name.startswith(".")]


def test_shipped_cards_are_their_figures_rendered():
    """Each shipped card is ``model_card`` of the figures beside it (``NAME.json``), so a change of
    the card's wording or of the figures shows up here until the cards are written again."""
    from pathlib import Path

    root = Path(zoo.__file__).resolve().parents[2] / "models"
    figures = [p for p in sorted(root.glob("*.json")) if "name" in json.loads(p.read_text())]
    assert len(figures) >= 24  # 8 envs x 3 targets, plus the multi-environment models
    stale = [p.stem for p in figures if p.with_suffix(".md").read_text() != model_card(json.loads(p.read_text()))]
    assert not stale, f"cards that differ from their figures: {stale}"


def test_the_readme_tables_are_the_shipped_figures():
    """The README's glance and SaIL tables are what ``python -m train.ship --glance`` and
    ``--sail-glance`` print from the shipped figures: a model shipped, or its figures read again,
    without the README written again fails here."""
    from pathlib import Path

    from tkheur.zoo.tables import glance_table, sail_table

    repo = Path(zoo.__file__).resolve().parents[2]
    readme = repo / "README.md"
    if not readme.exists():
        pytest.skip("not a checkout: no README.md")
    text = readme.read_text()
    for table in (glance_table(repo / "models"), sail_table(repo / "models")):
        assert table.splitlines()[0] in text, "a README table is missing"
        assert table in text, f"the README's table differs from the shipped figures:\n{table}"


def test_aot_packages_are_kept_on_disk_and_read_by_a_later_process(tmp_path):
    """The first process that runs a model under ``aot`` compiles it and keeps the package in
    $TKHEUR_CACHE; a second process loads it without compiling and gives the same heuristic, bit for
    bit. Other weights get another package."""
    path = tmp_path / "m.pt"
    save_checkpoint(path, export(_training_ckpt()))
    script = (
        "import sys, logging, numpy as np\n"
        "logging.basicConfig(level=logging.INFO, format='%(message)s')\n"
        "import tkheur\n"
        "from tkheur.grid.generators import generate_maps\n"
        "from tkheur.learning.heuristic import LearnedHeuristic\n"
        "tkheur.init('cpu')\n"
        "m = generate_maps('forest', 1, seed=3)[0]; m[0, 0] = m[-1, -1] = True\n"
        "h, _ = LearnedHeuristic(sys.argv[1], backend='aot')(m, (0, 0), (200, 200))\n"
        "np.save(sys.argv[2], h)\n"
    )
    env = {**os.environ, "TKHEUR_CACHE": str(tmp_path / "cache"), "RERUN": "off"}

    def run(out):
        return subprocess.run([sys.executable, "-c", script, str(path), str(out)], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=600)  # fmt: skip

    first = run(tmp_path / "a.npy")
    assert first.returncode == 0, first.stderr[-2000:]
    assert "aot: compiling the CNN" in first.stderr
    packages = list((tmp_path / "cache" / "aot").glob("*.pt2"))
    assert len(packages) == 1 and not list((tmp_path / "cache" / "aot").glob(".*"))  # no temporary left
    second = run(tmp_path / "b.npy")
    assert second.returncode == 0, second.stderr[-2000:]
    assert "aot: compiling" not in second.stderr
    assert np.array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "b.npy"))
    other = export(_training_ckpt())
    other["model"] = {k: v + 1 if v.is_floating_point() else v for k, v in other["model"].items()}
    save_checkpoint(path, other)  # new weights in the same file: a new key
    third = run(tmp_path / "c.npy")
    assert third.returncode == 0 and "aot: compiling the CNN" in third.stderr
    assert len(list((tmp_path / "cache" / "aot").glob("*.pt2"))) == 2


def test_worst_env_is_the_env_where_bfloat16_reads_worst_against_eager():
    from tkheur.zoo.backend import worst_env

    costs = {"forest": (100.0, 101.0), "mazes": (200.0, 230.0), "bugtrap_forest": (50.0, 40.0)}  # (eager, bf16)
    summary = [
        {"env": env, "method": method, "search_cost_mean": cost}
        for env, pair in costs.items()
        for method, cost in zip(("eager", "bf16"), pair)
    ]
    summary.append({"env": "shifting_gaps", "method": "bf16", "search_cost_mean": 999.0})  # no eager: left out
    env, ratio = worst_env(summary)
    assert env == "mazes" and ratio == pytest.approx(230.0 / 200.0)
    assert worst_env([s for s in summary if s["method"] == "bf16"]) is None
