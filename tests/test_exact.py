"""Exact values on hand-made inputs, each against an expected value computed here: the training loss
(mask, scale, the TD term and its weight), the EMA update, the schedules and eval's accounting."""

import math

import numpy as np
import pytest
import torch

from tkheur.evaluation.protocol import MapRow, summarize
from tkheur.learning.config import TrainConfig
from tkheur.learning.targets import Batch
from tkheur.learning.training import Trainer


def _trainer(tmp_path, monkeypatch, **kw):
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    base = dict(
        env="forest",
        steps=4,
        batch_size=2,
        val_maps=2,
        generated_maps=4,
        device="cpu",
        out=str(tmp_path / "run"),
        threads=1,
        amp="off",
    )
    base.update(kw)
    return Trainer(TrainConfig(**base), say=lambda *_: None)


class _Constant(torch.nn.Module):
    """A stand-in CNN that predicts a fixed (B, S, S) field, so the loss is known in closed form."""

    def __init__(self, field):
        super().__init__()
        self.field = torch.nn.Parameter(torch.as_tensor(field, dtype=torch.float32))

    def forward(self, x):
        return self.field.expand(x.shape[0], -1, -1)


def _hand_batch(H=12, W=12):
    free = np.ones((2, H, W), bool)
    free[1, 4, :] = False  # map 1: a wall cuts the top rows off from the goal below
    target = np.zeros((2, H, W), np.float32)
    mask = np.zeros((2, H, W), bool)
    mask[0, 2, 3], target[0, 2, 3] = True, 50.0
    mask[0, 7, 7], target[0, 7, 7] = True, 20.0
    mask[1, 9, 9], target[1, 9, 9] = True, 10.0
    goals = np.array([[10, 10], [10, 10]])
    return Batch(free, goals.copy(), goals, target, mask, [])


@pytest.mark.parametrize("target,lam", [("sparse", 0.0), ("sparse-td", 0.0), ("sparse-td", 0.001), ("sparse-td", 0.5)])
def test_loss_is_eq4_plus_lambda_eq6(tmp_path, monkeypatch, target, lam):
    t = _trainer(tmp_path, monkeypatch, target=target, td_lambda=lam, td_steps=1)
    H = W = 12
    S = 16
    field = np.full((S, S), 0.3, np.float32)  # prediction 30 cells everywhere (target_scale 100)
    t.model = t.net = _Constant(field)
    t.shape = (H, W)
    b = _hand_batch(H, W)
    offsets = np.array([[0, 0], [2, 3]])
    x = np.zeros((2, 3, S, S), np.float32)
    main, td, _ = (v.detach() for v in t.loss(b, offsets, x))
    # eq. 4 over the 3 labelled cells, in units of target_scale, normalised by their count
    want_main = ((0.3 - 0.5) ** 2 + (0.3 - 0.2) ** 2 + (0.3 - 0.1) ** 2) / 3
    assert float(main) == pytest.approx(want_main, rel=1e-6)  # float32 rounding only
    if target == "sparse" or lam == 0:
        assert float(td) == 0.0
        return
    # one TD sweep from h = 30 everywhere: the goal is 0; its 8 neighbours get cost + 0; every other
    # cell of the goal's region gets 1 + 30 (a straight move to a neighbour at 30; diagonal: sqrt2 + 30)
    sq2 = math.sqrt(2.0)
    err = 0.0
    for m in range(2):
        for r in range(H):
            for c in range(W):
                if b.mask[m, r, c] or (m == 1 and r <= 4):
                    continue  # labelled, or blocked / cut off from the goal: no TD term
                dr, dc = abs(r - 10), abs(c - 10)
                if (r, c) == (10, 10):
                    h = 0.0
                elif max(dr, dc) == 1:
                    h = sq2 if dr and dc else 1.0
                else:
                    h = 31.0  # below the wall too: a straight neighbour at 30 is always there
                err += (0.3 - h / 100) ** 2
    assert float(td) == pytest.approx(lam * err / 3, rel=1e-5)


def test_ema_update_is_the_exponential_average(tmp_path, monkeypatch):
    t = _trainer(tmp_path, monkeypatch, ema=0.9)
    before = {k: v.clone() for k, v in t.ema_model.named_parameters()}
    t.train_step()
    raw = dict(t.model.named_parameters())
    for k, v in t.ema_model.named_parameters():
        torch.testing.assert_close(v, 0.9 * before[k] + 0.1 * raw[k].detach(), rtol=1e-6, atol=1e-7)


def test_cosine_and_constant_schedules(tmp_path, monkeypatch):
    t = _trainer(tmp_path, monkeypatch, lr=0.01, lr_schedule="cosine", steps=10)
    assert t.lr_at(0) == pytest.approx(0.01)
    assert t.lr_at(5) == pytest.approx(0.01 * (0.01 + 0.99 * 0.5))  # halfway: the mean of peak and floor
    assert t.lr_at(10) == pytest.approx(0.0001)
    c = _trainer(tmp_path, monkeypatch, lr=0.01, lr_schedule="constant", steps=10)
    assert {c.lr_at(s) for s in range(11)} == {0.01}


def test_warmup_ramps_the_first_steps_and_the_step_uses_it(tmp_path, monkeypatch):
    """--warmup N: step t < N trains at (t + 1) / N of the schedule's lr, the cosine unchanged beneath
    it; the optimiser's lr on the first step is the ramped one; the card describes it; a warmup as
    long as the run is a one-line --warmup error."""
    import math

    from tkheur.learning.config import check_config
    from tkheur.zoo.cards import describe_schedule

    t = _trainer(tmp_path, monkeypatch, lr=0.01, lr_schedule="cosine", steps=10, warmup=4)
    cos = [0.01 * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * s / 10))) for s in range(11)]
    expect = [cos[s] * min((s + 1) / 4, 1.0) for s in range(11)]
    assert [t.lr_at(s) for s in range(11)] == pytest.approx(expect)
    assert t.lr_at(0) == pytest.approx(0.0025) and t.lr_at(3) == pytest.approx(cos[3])
    c = _trainer(tmp_path, monkeypatch, lr=0.01, lr_schedule="constant", steps=10, warmup=5)
    assert [c.lr_at(s) for s in range(7)] == pytest.approx([0.002, 0.004, 0.006, 0.008, 0.01, 0.01, 0.01])
    c.train_step()
    assert [g["lr"] for g in c.opt.param_groups] == pytest.approx([0.002] * len(c.opt.param_groups))
    assert "linear warmup over its first 5 steps" in describe_schedule(c.schedule)
    assert "warmup" not in _trainer(tmp_path, monkeypatch, steps=10).schedule[0]  # off: the old schedule record
    with pytest.raises(ValueError, match=r"^warmup: must be an integer in \[0, steps\)") as e:
        check_config(TrainConfig(steps=10, warmup=10))
    assert e.value.as_flags().startswith("--warmup: must be an integer in [0, --steps)")


def _row(method, solvable, found, expanded, path=100.0):
    return MapRow("forest", f"m{expanded}", method, solvable, found, expanded, expanded, path, 1.0, 0.0, 90.0)


def test_summarize_counts_failures_and_leaves_them_out_of_the_means():
    rows = [
        _row("a", True, True, 100, 10.0),
        _row("a", True, True, 300, 30.0),
        _row("a", True, False, 5000, math.nan),
        _row("a", False, False, 7, math.nan),
    ]
    s = summarize(rows)[0]
    assert (s["n_maps"], s["n_solvable"], s["n_solved"], s["n_failed"]) == (4, 3, 2, 1)
    assert s["search_cost_mean"] == 200.0 and s["path_quality_mean"] == 20.0


def test_feature_channels_on_a_hand_made_map():
    """Each channel's scale as the README's feature table states it: obstacles 1, obstacle distance in
    cells / 32 clipped at 1, goal distance in cells / 100, on a map whose distances are known by hand."""
    from tkheur.learning.features import features

    free = np.ones((1, 40, 40), bool)
    free[0, :, 0] = False  # a wall along column 0
    x = features(free, np.array([[10, 10]]), np.array([[0, 0]]), (40, 40))[0]  # (3, 40, 40), no padding
    assert x[0, 5, 0] == 1.0 and x[0, 5, 1] == 0.0
    assert x[1, 5, 17] == pytest.approx(17 / 32)  # 17 cells from the wall along the row
    assert x[1, 5, 39] == pytest.approx(1.0)  # 39 cells: clipped
    assert x[2, 10, 10] == 0.0
    assert x[2, 10, 40 - 1] == pytest.approx(29 / 100)
    assert x[2, 13, 14] == pytest.approx(5 / 100)  # a 3-4-5 triangle


def test_the_query_of_each_environment():
    """The protocol's start and goal: (0, 0) -> (H-1, W-1); mazes use (H-1, 0) -> (0, W-1)."""
    from tkheur.grid.maps import ENVS, default_query

    for env in ENVS:
        want = ((200, 0), (0, 200)) if env == "mazes" else ((0, 0), (200, 200))
        assert default_query(env, (201, 201)) == want, env
    assert default_query("forest", (30, 50)) == ((0, 0), (29, 49))


def test_training_validates_under_the_protocols_query(tmp_path, monkeypatch):
    t = _trainer(tmp_path, monkeypatch, env="mazes")
    H, W = t.shape
    assert t.vals["mazes"].queries[0] == ((H - 1, 0), (0, W - 1))
