"""``python -m train.bnspread`` and the BatchNorm re-estimate it shares with the EMA."""

import csv
import re
import statistics

import numpy as np
import torch

from tests.helpers import TINY, run_module, tiny_cfg
from tkheur.learning.data import TrainingData
from tkheur.learning.ema import recompute_bn
from tkheur.learning.model import HeuristicNet, ModelConfig
from tkheur.learning.monitor import ValSet


def test_recompute_bn_matches_torch_update_bn():
    """recompute_bn (float32) gives the statistics of torch.optim.swa_utils.update_bn on the same
    batches, and leaves the weights alone."""
    torch.manual_seed(0)
    a = HeuristicNet(ModelConfig())
    b = HeuristicNet(ModelConfig())
    b.load_state_dict(a.state_dict())
    batches = [torch.rand(2, 3, 32, 32) * 3 for _ in range(3)]  # (B, 3, S, S)
    weights = {k: v.clone() for k, v in a.named_parameters()}
    recompute_bn(a, batches, torch.device("cpu"), amp=False)
    torch.optim.swa_utils.update_bn([x.to(memory_format=torch.channels_last) for x in batches], b)
    sa, sb = a.state_dict(), b.state_dict()
    stats = [k for k in sa if k.endswith(("running_mean", "running_var"))]
    assert stats
    for k in stats:
        torch.testing.assert_close(sa[k], sb[k], rtol=1e-5, atol=1e-6)
    assert any(not torch.allclose(sa[k], torch.zeros_like(sa[k])) for k in stats if k.endswith("running_mean"))
    for k, v in a.named_parameters():
        assert torch.equal(v, weights[k]), k
    assert not a.training


def test_bnspread_reproduces_the_runs_validation_and_prints_its_draws(tmp_path):
    out = tmp_path / "m"
    p = run_module(
        "train",
        [
            "--env",
            "forest",
            "--target",
            "bd",
            "--ema",
            "0.9",
            "--ema-bn-batches",
            "1",
            "--out",
            str(out),
            *TINY,
            "--steps",
            "2",
        ],
        tmp_path,
    )  # the later --steps wins
    assert p.returncode == 0, p.stderr
    with open(out / "metrics.csv", newline="") as f:
        logged = float(list(csv.DictReader(f))[-1]["val_search_cost"])  # the run's own validation at step 2
    p = run_module("train.bnspread", [str(out / "model.pt"), "--draws", "3", "--threads", "1"], tmp_path)
    assert p.returncode == 0, p.stderr
    stored = float(re.search(r"stored statistics: search cost ([\d.]+)", p.stdout).group(1))
    assert abs(stored - logged) <= 0.05 + 1e-9  # printed to one decimal
    draws = [float(x) for x in re.findall(r"draw \d \(1 training batches of 2\): search cost ([\d.]+)", p.stdout)]
    assert len(draws) == 3
    m = re.search(r"3 draws: median ([\d.]+), range ([\d.]+)-([\d.]+); (\d) of 3 below", p.stdout)
    assert m, p.stdout
    assert (
        float(m.group(1)) == statistics.median(draws)
        and float(m.group(2)) == min(draws)
        and float(m.group(3)) == max(draws)
    )
    assert int(m.group(4)) == sum(d < stored for d in draws)
    q = run_module("train.bnspread", [str(out / "model.pt"), "--draws", "3", "--threads", "1"], tmp_path)
    assert q.stdout == p.stdout  # each draw comes from its own seeded RNG
    r = run_module(
        "train.bnspread", [str(out / "model.pt"), "--draws", "2", "--threads", "1", "--inputs", "protocol"], tmp_path
    )
    assert r.returncode == 0, r.stderr
    assert f"stored statistics: search cost {stored:.1f}" in r.stdout
    assert len(re.findall(r"draw \d \(1 protocol batches of 2\): search cost [\d.]+", r.stdout)) == 2


def test_protocol_batches_present_train_maps_as_validation_does(tmp_path, monkeypatch):
    """Each row of a protocol batch is one train map exactly as a ValSet presents a map (the
    protocol's goal, mazes' included, and the centred placement), and no map repeats."""
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    cfg = tiny_cfg(tmp_path, env="forest,mazes", batch_size=3, generated_maps=4, val_maps=1)
    data = TrainingData(cfg, say=lambda msg: None, with_validation=False)
    batches = data.protocol_batches(np.random.default_rng(0), 2)
    assert [tuple(b.shape) for b in batches] == [(3, 3, *data.canvas)] * 2  # (B, 3, S, S)
    presented = {(env, i): x for env in data.envs for i, x in enumerate(ValSet(data.pools[env], env, cfg).x)}
    hits = [[k for k, x in presented.items() if np.array_equal(row, x)] for b in batches for row in b.numpy()]
    assert all(len(h) == 1 for h in hits), hits
    picked = [h[0] for h in hits]
    assert len(set(picked)) == 6  # 6 of the 8 train maps, none twice
    assert {env for env, _ in picked} == {"forest", "mazes"}  # 6 of 4 + 4 takes both envs


def test_bnspread_bad_input_is_one_line(tmp_path):
    p = run_module("train.bnspread", [str(tmp_path / "nope.pt")], tmp_path)
    assert p.returncode == 2 and "no such checkpoint" in p.stderr and "Traceback" not in p.stderr
    p = run_module("train.bnspread", [str(tmp_path / "nope.pt"), "--draws", "0"], tmp_path)
    assert (
        p.returncode == 2
        and "--draws: expected an integer of at least 1, got '0'" in p.stderr
        and "Traceback" not in p.stderr
    )
    p = run_module("train.bnspread", [str(tmp_path / "nope.pt"), "--threads", "-1"], tmp_path)
    assert (
        p.returncode == 2 and "--threads: expected an integer of at least 0" in p.stderr and "Traceback" not in p.stderr
    )
    p = run_module("train.bnspread", [str(tmp_path / "nope.pt"), "--inputs", "eval"], tmp_path)
    assert p.returncode == 2 and "--inputs: invalid choice: 'eval'" in p.stderr and "Traceback" not in p.stderr
