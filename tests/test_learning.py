"""Features, model, targets, losses and the training/eval entry points (tiny budgets)."""

import json

import numpy as np
import pytest
import torch

import tkheur
from eval.cli import FLAGS
from tests.helpers import TINY, run_module, tiny_cfg
from tkheur.core.errors import FieldError
from tkheur.grid import reference as ref
from tkheur.grid.generators import generate_maps
from tkheur.learning.checkpoint import load_checkpoint
from tkheur.learning.config import TrainConfig
from tkheur.learning.features import (
    DIST_SCALE,
    GOAL_SCALE,
    canvas_shape,
    center_offset,
    centred_features,
    crop,
    features,
    random_offsets,
)
from tkheur.learning.model import HeuristicNet, ModelConfig, TapSumHead, count_parameters, inference_form
from tkheur.learning.targets import bd_targets, path_cost_to_go, sparse_targets, td_targets
from tkheur.learning.training import Trainer


def test_model_output_shape_and_parameter_count():
    m = HeuristicNet()
    y = m(torch.zeros(2, 3, 224, 224))
    assert y.shape == (2, 224, 224)
    assert HeuristicNet()(torch.zeros(1, 3, 64, 96)).shape == (1, 64, 96)  # fully convolutional
    with pytest.raises(ValueError, match="multiples of 8"):
        m(torch.zeros(1, 3, 100, 100))

    # parameters from the architecture: conv (no bias) + BN per layer, deconvs, the last conv with bias
    def conv(cin, cout, k):
        return cin * cout * k * k

    enc = [(3, 16), (16, 16), (16, 16), (16, 32), (32, 32), (32, 32), (32, 64), (64, 64), (64, 64)]
    n = sum(conv(a, b, 3) + 2 * b for a, b in enc)
    for cin, cout, last in [(64, 32, False), (32, 16, False), (16, 16, True)]:
        n += conv(cin, cout, 4) + 2 * cout + conv(cout, cout, 3) + 2 * cout
        n += conv(cout, 1, 3) + 1 if last else conv(cout, cout, 3) + 2 * cout
    assert count_parameters(m) == n


def test_goal_residual_adds_the_goal_channel():
    torch.manual_seed(0)
    a = HeuristicNet(ModelConfig()).eval()
    b = HeuristicNet(ModelConfig(goal_residual=1.0)).eval()
    b.load_state_dict(a.state_dict())
    x = torch.rand(1, 3, 64, 64)
    torch.testing.assert_close(b(x), a(x) + x[:, 2])


def test_features_batch_matches_numpy(rng):
    """The feature kernel (one launch for all three channels; serial on small batches, parallel over
    chunks of rows and columns on the larger ones) against numpy/scipy, map by map: batches of odd
    sizes, random offsets and goals, and a map with no obstacle on a canvas of its own size (channel 1
    is then 1 everywhere)."""
    cases = [(3, 37, 53, 64, 0.3), (2, 201, 201, 224, 0.2), (1, 9, 70, 8, 0.5), (1, 24, 24, 24, 0.0)]
    for B, H, W, minimum, density in cases:
        free = rng.random((B, H, W)) >= density
        canvas = canvas_shape((H, W), minimum)
        off = random_offsets(rng, B, (H, W), canvas)
        goals = np.stack([rng.integers(0, H, B), rng.integers(0, W, B)], 1)
        x = features(free, goals, off, canvas)
        assert x.shape == (B, 3) + canvas
        rr, cc = np.indices(canvas)
        for i in range(B):
            placed = np.zeros(canvas, bool)
            placed[off[i, 0] : off[i, 0] + H, off[i, 1] : off[i, 1] + W] = free[i]
            np.testing.assert_array_equal(x[i, 0], (~placed).astype(np.float32))
            d = ref.obstacle_distance(placed) if (~placed).any() else np.full(canvas, np.inf)
            np.testing.assert_allclose(x[i, 1], np.minimum(d / DIST_SCALE, 1.0), atol=1e-6)
            gr, gc = goals[i] + off[i]
            np.testing.assert_allclose(x[i, 2], np.hypot(rr - gr, cc - gc) / GOAL_SCALE, rtol=1e-6, atol=1e-7)


def test_features_channels(rng):
    free = rng.random((201, 201)) > 0.2
    canvas = canvas_shape(free.shape)
    assert canvas == (224, 224)
    off = np.array([[5, 17]])
    x = features(free[None], np.array([[200, 200]]), off, canvas)
    assert x.shape == (1, 3, 224, 224) and x.dtype == np.float32
    placed = np.zeros(canvas, bool)
    placed[5:206, 17:218] = free
    np.testing.assert_array_equal(x[0, 0], (~placed).astype(np.float32))
    np.testing.assert_allclose(x[0, 1], np.minimum(ref.obstacle_distance(placed) / DIST_SCALE, 1.0), atol=1e-6)
    rr, cc = np.indices(canvas)
    np.testing.assert_allclose(x[0, 2], np.hypot(rr - 205, cc - 217) / GOAL_SCALE, rtol=1e-6)
    np.testing.assert_array_equal(crop(x[:, 0], off, free.shape)[0], (~free).astype(np.float32))
    assert center_offset((201, 201), canvas) == (11, 11)
    assert canvas_shape((2048, 300)) == (2048, 304)


def test_centred_features_place_maps_as_evaluation_does(rng):
    """Eval's placement: every map of a non-square batch centred on its canvas ((224 - 150) // 2 = 37
    rows and (224 - 201) // 2 = 11 columns of padding above and left), its goal moved with it."""
    free = rng.random((2, 150, 201)) > 0.2
    goals = np.array([[0, 0], [149, 200]])
    canvas = canvas_shape(free.shape[1:])
    x, off = centred_features(free, goals, canvas)
    np.testing.assert_array_equal(off, [[37, 11], [37, 11]])
    np.testing.assert_array_equal(x, features(free, goals, np.array([[37, 11]] * 2), canvas))
    np.testing.assert_array_equal(x[:, 0, 37:187, 11:212], (~free).astype(np.float32))
    assert x[0, 2, 37, 11] == 0.0 and x[1, 2, 186, 211] == 0.0  # distance from the goal is 0 at the goal


def test_bd_targets_match_reference(rng):
    maps = np.stack(generate_maps("forest", 3, seed=1))
    b = bd_targets(maps, rng)
    for i in range(3):
        want = ref.cost_to_go(maps[i], tuple(b.goals[i]))
        np.testing.assert_array_equal(b.mask[i], np.isfinite(want))
        np.testing.assert_allclose(b.target[i][b.mask[i]], want[b.mask[i]], atol=1e-3)
        assert maps[i][tuple(b.goals[i])]


def test_sparse_targets_match_reference(rng):
    maps = np.stack(generate_maps("single_bugtrap", 3, seed=2))
    b = sparse_targets(maps, rng)
    for i in range(3):
        p = b.paths[i]
        assert tkheur.is_valid_path(maps[i], p, tuple(b.starts[i]), tuple(b.goals[i]))
        assert b.mask[i].sum() == len(p) and b.mask[i][p[:, 0], p[:, 1]].all()
        want = ref.cost_to_go(maps[i], tuple(b.goals[i]))
        np.testing.assert_allclose(b.target[i][p[:, 0], p[:, 1]], want[p[:, 0], p[:, 1]], atol=1e-3)
        assert (b.target[i][~b.mask[i]] == 0).all()
    np.testing.assert_allclose(path_cost_to_go(np.array([[0, 0], [1, 1], [1, 2]])), [1 + np.sqrt(2), 1, 0])


@pytest.mark.parametrize("labels,paths", [("path", 4), ("closed", 1), ("closed", 3)])
def test_denser_sparse_targets_are_exact_cost_to_go(rng, labels, paths):
    maps = np.stack(generate_maps("bugtrap_forest", 3, seed=5))
    one = sparse_targets(maps, np.random.default_rng(1), True, 1, "path")
    b = sparse_targets(maps, np.random.default_rng(1), True, paths, labels)
    np.testing.assert_array_equal(b.goals[0], one.goals[0])  # the same first draw as the paper's single path
    for i in range(3):
        want = ref.cost_to_go(maps[i], tuple(b.goals[i]))
        m = b.mask[i]
        assert m.sum() > len(one.paths[i])  # more labels than one path
        assert maps[i][m].all() and np.isfinite(want[m]).all()
        np.testing.assert_allclose(b.target[i][m], want[m], atol=1e-3)
        p = b.paths[i]
        assert tkheur.is_valid_path(maps[i], p, tuple(b.starts[i]), tuple(b.goals[i])) and m[p[:, 0], p[:, 1]].all()
        assert (b.target[i][~m] == 0).all()
    with pytest.raises(ValueError, match="labels"):
        sparse_targets(maps, rng, True, 1, "everything")


def test_closed_cost_to_go_is_exact_on_the_closed_set(rng):
    from tkheur.grid.planning import closed_cost_to_go

    for density in (0.1, 0.3):
        free = rng.random((60, 70)) >= density
        free[0, 0] = free[59, 69] = True
        res, ctg, closed = closed_cost_to_go(free, (0, 0), (59, 69))
        want = ref.cost_to_go(free, (59, 69))
        if not np.isfinite(want[0, 0]):
            assert not res.found
            continue
        assert res.found and tuple(res.path[0]) == (0, 0) and tuple(res.path[-1]) == (59, 69)
        assert np.isclose(res.cost, want[0, 0])  # an optimal path, start -> goal
        assert 0 < closed.sum() <= res.expanded and closed[0, 0]  # float ties may re-close a few vertices
        np.testing.assert_allclose(ctg[closed], want[closed], rtol=1e-9, atol=1e-6)
        assert np.isinf(ctg[~closed]).all()


def test_td_term_matches_numpy(rng):
    maps = np.stack(generate_maps("forest", 2, seed=3))[:, :40, :40]
    maps[:, 0, 0] = maps[:, 39, 39] = True
    b = sparse_targets(maps, rng)
    pred = rng.uniform(0, 80, maps.shape).astype(np.float32)
    h, m = td_targets(pred, b, steps=3)
    for i in range(2):
        reach = np.isfinite(ref.cost_to_go(maps[i], tuple(b.goals[i])))  # the goal's region, by a Dijkstra
        want = ref.td_sweep(pred[i], reach, tuple(b.goals[i]), 3)
        wm = reach & ~b.mask[i] & np.isfinite(want)
        np.testing.assert_array_equal(m[i], wm)
        np.testing.assert_allclose(h[i][wm], want[wm], rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_td_mask_leaves_out_a_closed_off_pocket(rng, corner_cutting):
    """Cells walled off from the goal have no finite TD fixed point: no TD target there (the paper's
    h~ = inf on invalid vertices), however long the sweep runs."""
    free = np.ones((1, 30, 30), bool)
    free[0, 5:16, 5] = free[0, 5:16, 15] = free[0, 5, 5:16] = free[0, 15, 5:16] = False  # a walled room
    if not corner_cutting:  # a diagonal gap in the wall: passable only with corner cutting
        free[0, 10, 15] = False
        free[0, 15, 10] = True
        free[0, 14, 10] = False
    pocket = np.zeros_like(free)
    pocket[0, 6:15, 6:15] = True
    b = sparse_targets(free, rng, corner_cutting)
    b = b._replace(goals=np.array([[25, 25]]))
    pred = rng.uniform(0, 50, free.shape).astype(np.float32)
    for steps in (3, 60):
        h, m = td_targets(pred, b, steps=steps, corner_cutting=corner_cutting)
        reach = np.isfinite(ref.cost_to_go(free[0], (25, 25), corner_cutting))
        assert not m[0][pocket[0] & ~reach].any()
        assert not (m[0] & ~reach).any()
        assert m[0][reach & ~b.mask[0]].sum() > 0.9 * (reach & ~b.mask[0]).sum()  # the rest keeps its TD term


@pytest.mark.parametrize("target", ["bd", "sparse", "sparse-td"])
def test_loss_falls_on_a_fixed_batch(tmp_path, target, monkeypatch):
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    t = Trainer(tiny_cfg(tmp_path, target=target, lr=0.003), say=lambda *_: None)
    batch, offsets, x = t.sample_batch()
    losses = []
    for _ in range(40):
        main, td, _ = t.loss(batch, offsets, x)
        t.opt.zero_grad()
        (main + td).backward()
        t.opt.step()
        losses.append(float(main.detach()))
    assert np.median(losses[-5:]) < 0.3 * losses[0], losses[::8]


def test_train_then_eval_smoke(tmp_path):
    p = run_module("train", ["--env", "forest", "--target", "sparse-td", "--out", str(tmp_path / "m"), *TINY], tmp_path)
    assert p.returncode == 0, p.stderr
    assert "config:" in p.stderr and "steps/s" in p.stderr and "ETA" in p.stderr and "generated" in p.stderr
    ck = load_checkpoint(tmp_path / "m" / "model.pt")
    assert ck["step"] == 3 and ck["config"]["target"] == "sparse-td" and {"model", "optimizer", "rng"} <= set(ck)
    lines = (tmp_path / "m" / "metrics.csv").read_text().splitlines()
    assert lines[0].startswith("step,") and len(lines) == 3  # header, step 2, step 3
    out = tmp_path / "r.json"
    p = run_module(
        "eval",
        [
            "--methods",
            "optimal-greedy,learned-greedy",
            "--model",
            str(tmp_path / "m" / "model.pt"),
            "--envs",
            "forest",
            "--limit",
            "2",
            "--out",
            str(out),
            "--max-expansions",
            "20000",
        ],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr
    rows = {r["method"]: r for r in json.loads(out.read_text())["results"]}
    lr = rows["learned-greedy"]
    assert lr["n_maps"] == 2 and lr["cnn_ms_median"] > 0 and lr["features_ms_median"] > 0 and lr["search_ms_median"] > 0
    assert "CNN ms" in p.stdout


def test_resume_continues_and_matches_uninterrupted(tmp_path, monkeypatch):
    """Stop after 2 of 4 steps, resume from the checkpoint: the same weights as an unbroken run."""
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    say = lambda *_: None  # noqa: E731
    full = Trainer(tiny_cfg(tmp_path, steps=4, out=str(tmp_path / "full")), say=say)
    assert full.run() == 0
    part = Trainer(tiny_cfg(tmp_path, steps=4, out=str(tmp_path / "part")), say=say)
    part.train_step()
    part.train_step()
    part.save()  # as if the run had been stopped here
    p = run_module("train", ["--out", str(tmp_path / "part"), "--resume"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert "resumed from step 2" in p.stderr
    a = load_checkpoint(tmp_path / "full" / "model.pt")
    b = load_checkpoint(tmp_path / "part" / "model.pt")
    assert b["step"] == 4
    assert b["sessions"] == [{"from": 0, "to": 4}, {"from": 2, "to": 4}]  # the model card reads the resume from it
    from tkheur.learning.config import train_command

    assert train_command(b["config"], b["sessions"]).endswith(f"&& python -m train --resume --out {tmp_path / 'part'}")
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--env", "jungle"], "--env: unknown environment"),
        (["--target", "dense"], "--target: unknown target"),
        (["--steps", "0"], "--steps: must be a positive integer"),
        (["--steps", "-3"], "--steps: must be a positive integer"),
        (["--batch-size", "0"], "--batch-size: must be a positive integer"),
        (["--device", "tpu"], "--device: unknown device"),
        (["--resume"], "--resume: no checkpoint"),
        (["--out", "/proc/forbidden/run"], "--out: cannot create folder"),
        (["--loss", "l2"], "--loss: unknown loss 'l2'"),
        (["--huber-delta", "0"], "--huber-delta: must be a positive number of cells"),
        (["--grad-loss", "-1"], "--grad-loss: must be a finite weight >= 0"),
        (["--grad-loss", "nan"], "--grad-loss: must be a finite weight >= 0"),
    ],
)
def test_train_bad_input_one_line_error(tmp_path, args, needle):
    p = run_module("train", ["--out", str(tmp_path / "x"), *args] if "--out" not in args else args, tmp_path)
    assert p.returncode == 2, p.stderr
    assert needle in p.stderr and "Traceback" not in p.stderr


def test_train_cuda_without_cuda(tmp_path):
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    p = run_module("train", ["--device", "cuda", "--out", str(tmp_path / "x"), *TINY[:-2]], tmp_path)
    assert p.returncode == 2 and "cuda" in p.stderr.lower() and "Traceback" not in p.stderr


def test_ema_batchnorm_statistics_belong_to_the_ema_weights(tmp_path, monkeypatch):
    """The EMA model's BatchNorm statistics are re-estimated for its own weights: they equal what
    torch's ``swa_utils.update_bn`` computes on the same inputs, not the raw model's statistics."""
    import copy

    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    t = Trainer(tiny_cfg(tmp_path, steps=4, ema=0.5, amp="off", ema_bn_batches=2), say=lambda *_: None)
    for _ in range(3):
        t.train_step()
    want = copy.deepcopy(t.ema_model)
    torch.optim.swa_utils.update_bn([x.to(memory_format=torch.channels_last) for x in t.bn_inputs()], want)
    t.save()  # a checkpoint re-estimates them
    got = dict(t.ema_model.named_buffers())
    raw = dict(t.model.named_buffers())
    for k, v in want.named_buffers():
        if k.endswith("running_mean") or k.endswith("running_var"):
            torch.testing.assert_close(got[k], v, rtol=1e-4, atol=1e-5)
    diff = [float((got[k] - raw[k]).abs().max()) for k in got if k.endswith("running_var")]
    assert max(diff) > 1e-3  # the raw model's statistics are not the EMA's
    ck = load_checkpoint(tmp_path / "run" / "model.pt")
    for k, v in got.items():
        torch.testing.assert_close(ck["model"][k], v)


def _lrs(t, steps):
    return [t.lr_at(s) for s in steps]


def test_resume_keeps_the_planned_schedule_and_extending_is_explicit(tmp_path, monkeypatch):
    import math

    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    say = lambda *_: None  # noqa: E731
    cfg = tiny_cfg(tmp_path, steps=4, lr=0.01, lr_schedule="cosine")
    t = Trainer(cfg, say=say)
    t.train_step()
    t.train_step()
    t.save()
    ck = load_checkpoint(tmp_path / "run" / "model.pt")
    cosine = lambda s, a, b, lr: lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * min((s - a) / (b - a), 1.0))))  # noqa: E731

    same = Trainer(cfg, say=say)
    same.restore(ck)
    assert _lrs(same, range(4)) == pytest.approx([cosine(s, 0, 4, 0.01) for s in range(4)])
    longer = TrainConfig(**{**cfg.__dict__, "steps": 8})
    with pytest.raises(FieldError, match="extend_schedule") as e:
        Trainer(longer, say=say).restore(ck)  # never a silent warm restart
    assert e.value.field == "steps" and "--extend-schedule hold" in e.value.as_flags()
    hold = Trainer(longer, say=say)
    hold.restore(ck, extend="hold")
    assert _lrs(hold, range(8)) == pytest.approx([cosine(s, 0, 4, 0.01) for s in range(4)] + [0.0001] * 4)
    assert hold.sessions[-1] == {"from": 2, "to": 8, "extend": "hold"}
    restart = Trainer(longer, say=say)
    restart.restore(ck, extend="restart")
    assert _lrs(restart, range(8)) == pytest.approx(
        [cosine(s, 0, 4, 0.01) for s in range(2)] + [cosine(s, 2, 8, 0.01) for s in range(2, 8)]
    )
    from tkheur.learning.config import train_command
    from tkheur.zoo.cards import describe_schedule

    assert "--resume --steps 8 --extend-schedule hold" in train_command(hold.cfg.__dict__, hold.sessions)
    assert (
        describe_schedule(hold.schedule) == "cosine to 1% from 0.01 over steps 0-4; then constant 0.0001 over steps 4-8"
    )


def test_anneal_ends_a_long_schedule_early_from_the_current_lr(tmp_path, monkeypatch):
    """--extend-schedule anneal: the rest of a schedule replaced by a cosine from the lr in force at
    the resume step, down to 1% of it at --steps (here before the planned end)."""
    import math

    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    say = lambda *_: None  # noqa: E731
    cfg = tiny_cfg(tmp_path, steps=20, lr=0.01, lr_schedule="cosine")
    t = Trainer(cfg, say=say)
    for _ in range(3):
        t.train_step()
    t.save()
    ck = load_checkpoint(tmp_path / "run" / "model.pt")
    lr3 = 0.01 * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * 3 / 20)))  # the planned cosine at step 3
    short = Trainer(TrainConfig(**{**cfg.__dict__, "steps": 7}), say=say)
    short.restore(ck, extend="anneal")
    want = [0.01 * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * s / 20))) for s in range(3)]
    want += [lr3 * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * (s - 3) / 4))) for s in range(3, 7)]
    assert _lrs(short, range(7)) == pytest.approx(want)
    assert short.sessions[-1] == {"from": 3, "to": 7, "extend": "anneal"}
    with pytest.raises(FieldError, match="^steps: anneal needs a steps after") as e:
        Trainer(TrainConfig(**{**cfg.__dict__, "steps": 3}), say=say).restore(ck, extend="anneal")
    assert e.value.as_flags().startswith("--steps: anneal needs a --steps after")
    from tkheur.learning.config import train_command

    assert "--resume --steps 7 --extend-schedule anneal" in train_command(short.cfg.__dict__, short.sessions)


def test_resume_past_the_schedule_without_a_choice_is_a_one_line_error(tmp_path):
    out = tmp_path / "r"
    p = run_module("train", ["--out", str(out), "--env", "forest", *TINY], tmp_path)
    assert p.returncode == 0, p.stderr
    p = run_module("train", ["--out", str(out), "--resume", "--steps", "5"], tmp_path)
    assert p.returncode == 2 and "--extend-schedule" in p.stderr and "Traceback" not in p.stderr
    p = run_module("train", ["--out", str(out), "--resume", "--steps", "5", "--extend-schedule", "hold"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert load_checkpoint(out / "model.pt")["step"] == 5


def test_symmetries_carry_cost_to_go_with_the_map(rng):
    """Each of the 8 grid symmetries maps the cost-to-go of a map to that of the turned map."""
    from tkheur.learning.targets import symmetry

    free = rng.random((23, 23)) > 0.3
    free[3, 4] = True
    ctg = ref.cost_to_go(free, (3, 4))
    goal = np.zeros_like(free)
    goal[3, 4] = True
    seen = set()
    for k in range(8):
        f, g = symmetry(free, k), symmetry(goal, k)
        gr = tuple(int(x) for x in np.argwhere(g)[0])
        np.testing.assert_allclose(ref.cost_to_go(f, gr), symmetry(ctg, k), rtol=1e-9)
        seen.add(f.tobytes())
    assert len(seen) == 8  # eight different maps


def test_corner_goals_put_goals_in_the_corners(tmp_path, monkeypatch):
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    for target in ("bd", "sparse"):
        t = Trainer(
            tiny_cfg(tmp_path, target=target, batch_size=8, corner_goals=1.0, corner_box=12, augment="d8"),
            say=lambda *_: None,
        )
        batch, _, _ = t.sample_batch()
        H, W = batch.free.shape[1:]
        for r, c in batch.goals:
            assert min(r, H - 1 - r) < 12 and min(c, W - 1 - c) < 12, (r, c)
        assert all(batch.free[i, r, c] for i, (r, c) in enumerate(batch.goals))
    t = Trainer(tiny_cfg(tmp_path, batch_size=16), say=lambda *_: None)
    goals = t.sample_batch()[0].goals
    H = t.shape[0]
    near = [min(r, H - 1 - r) < 12 and min(c, H - 1 - c) < 12 for r, c in goals]
    assert sum(near) < 8  # the paper's uniform goals are rarely in a corner


def test_multi_environment_training_mixes_envs_and_validates_each(tmp_path, monkeypatch):
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    t = Trainer(tiny_cfg(tmp_path, env="forest,mazes", batch_size=16, val_maps=1), say=lambda *_: None)
    assert t.envs == ["forest", "mazes"] and set(t.vals) == {"forest", "mazes"}
    free = t.draw_maps(np.random.default_rng(0)).free
    pools = {e: {m.tobytes() for m in t.pools[e]} for e in t.envs}
    kinds = [next(e for e in t.envs if f.tobytes() in pools[e]) for f in free]
    assert set(kinds) == {"forest", "mazes"}  # both in one batch (16 draws: a miss has probability 2^-15)
    m = t.validate()
    for env in t.envs:
        assert m[f"val_search_cost_{env}"] >= m[f"val_optimal_cost_{env}"] > 0
    assert m["val_mae"] == pytest.approx((m["val_mae_forest"] + m["val_mae_mazes"]) / 2)
    ratios = [m[f"val_search_cost_{e}"] / m[f"val_optimal_cost_{e}"] for e in t.envs]
    assert m["val_search_ratio"] == pytest.approx(np.mean(ratios))  # each source weighs the same


def test_multi_environment_model_serves_each_of_its_envs(tmp_path):
    p = run_module("train", ["--env", "forest,single_bugtrap", "--out", str(tmp_path / "m"), *TINY], tmp_path)
    assert p.returncode == 0, p.stderr
    assert "forest validation MAE" in p.stderr and "single_bugtrap validation MAE" in p.stderr
    header = (tmp_path / "m" / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"val_search_cost_forest", "val_search_cost_single_bugtrap", "val_search_cost"} <= set(header)
    out = tmp_path / "r.json"
    p = run_module(
        "eval",
        [
            "--methods",
            "learned-greedy",
            "--model",
            str(tmp_path / "m" / "model.pt"),
            "--envs",
            "forest,single_bugtrap",
            "--limit",
            "1",
            "--out",
            str(out),
            "--max-expansions",
            "20000",
        ],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr
    assert {r["env"] for r in json.loads(out.read_text())["results"]} == {"forest", "single_bugtrap"}


@pytest.mark.parametrize(
    "env,needle", [("forest,jungle", "unknown environment 'jungle'"), (",", "empty environment list")]
)
def test_bad_environment_lists(tmp_path, env, needle):
    p = run_module("train", ["--env", env, "--out", str(tmp_path / "x"), *TINY], tmp_path)
    assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("dilation,cin", [(1, 16), (3, 16), (2, 5)])
def test_tap_sum_head_is_the_convolution(dilation, cin):
    torch.manual_seed(dilation)
    conv = torch.nn.Conv2d(cin, 1, 3, padding=dilation, dilation=dilation)
    x = torch.randn(2, cin, 24, 40)
    want = torch.nn.functional.conv2d(x, conv.weight, conv.bias, padding=dilation, dilation=dilation)
    torch.testing.assert_close(TapSumHead(conv)(x), want, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="TapSumHead"):
        TapSumHead(torch.nn.Conv2d(cin, 2, 3, padding=1))


def _model_with_batchnorm_far_from_identity() -> HeuristicNet:
    """An eval-mode network whose BatchNorm statistics and affine parameters are far from the identity."""
    torch.manual_seed(0)
    m = HeuristicNet(ModelConfig(goal_residual=1.0))
    g = torch.Generator().manual_seed(1)
    for bn in (mod for mod in m.modules() if isinstance(mod, torch.nn.BatchNorm2d)):
        n = bn.num_features
        bn.running_mean.copy_(torch.rand(n, generator=g) * 2 - 1)
        bn.running_var.copy_(torch.rand(n, generator=g) * 2 + 0.2)
        bn.weight.data.copy_(torch.rand(n, generator=g) + 0.5)
        bn.bias.data.copy_(torch.rand(n, generator=g) - 0.5)
    return m.eval()


def test_inference_form_computes_the_eval_model():
    """BatchNorm folded and the tap-sum head: the same function as the eval-mode network, with
    BatchNorm statistics and affine parameters far from the identity."""
    m = _model_with_batchnorm_far_from_identity()
    f = inference_form(m)
    assert not any(isinstance(mod, torch.nn.BatchNorm2d) for mod in f.modules())
    x = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        torch.testing.assert_close(f(x), m(x), rtol=1e-4, atol=1e-5)
    assert m.training is False and any(isinstance(mod, torch.nn.BatchNorm2d) for mod in m.modules())  # untouched


@pytest.mark.parametrize("bf16", [False, True])
def test_freezing_changes_no_bit_of_the_compiled_inference_form(bf16):
    """The compile backends run with Inductor's freezing on. After the float32 fold there is no
    BatchNorm left for it to fold, so the frozen graph (convolution + LeakyReLU as one prepacked
    oneDNN call) must give the unfrozen graph's heuristic to float32 rounding, and under bfloat16 to
    bfloat16's (the fused LeakyReLU runs before the bfloat16 rounding of the convolution's output, not
    after), and both must be the eval-mode network to those roundings. Freezing that folds BatchNorm in
    bfloat16 itself was off by 57-108 cells on shipped models: hundreds of times these bounds."""
    from tkheur.learning.heuristic import compiled_forward

    m = _model_with_batchnorm_far_from_identity()
    x = torch.rand(1, 3, 64, 64).contiguous(memory_format=torch.channels_last)
    dev = torch.device("cpu")
    with torch.inference_mode():
        frozen = compiled_forward(inference_form(m).to(memory_format=torch.channels_last), dev, bf16, freezing=True)(x)
        plain = compiled_forward(inference_form(m).to(memory_format=torch.channels_last), dev, bf16, freezing=False)(x)
        want = m(x)
    assert frozen.dtype == torch.float32 and frozen.shape == (1, 64, 64)
    tol = dict(rtol=1e-2, atol=1e-2) if bf16 else dict(rtol=1e-5, atol=1e-6)  # heuristic units (target_scale cells)
    torch.testing.assert_close(frozen, plain, **tol)
    torch.testing.assert_close(frozen, want, **tol)


@pytest.mark.parametrize("bf16", [False, True])
def test_aot_forward_runs_the_compiled_graph_per_input_shape(bf16):
    """aot_forward (AOTInductor) compiles the same inference form as compiled_forward ahead of time:
    for every input shape it must give compiled_forward's heuristic and the eval-mode network's, to
    float32 rounding, or under bfloat16 to bfloat16's; a second shape gets its own package, and an
    input in the plain (not channels_last) layout gives the same values."""
    from tkheur.learning.heuristic import aot_forward, compiled_forward

    m = _model_with_batchnorm_far_from_identity()
    dev = torch.device("cpu")
    tol = dict(rtol=1e-2, atol=1e-2) if bf16 else dict(rtol=1e-5, atol=1e-6)  # heuristic units (target_scale cells)
    with torch.inference_mode():
        aot = aot_forward(inference_form(m).to(memory_format=torch.channels_last), dev, bf16)
        jit = compiled_forward(inference_form(m).to(memory_format=torch.channels_last), dev, bf16)
        for shape in ((1, 3, 64, 64), (2, 3, 48, 80)):
            x = torch.rand(shape)
            got = aot(x.contiguous(memory_format=torch.channels_last))
            assert got.dtype == torch.float32 and got.shape == (shape[0], *shape[2:])
            torch.testing.assert_close(got, jit(x.contiguous(memory_format=torch.channels_last)), **tol)
            torch.testing.assert_close(got, m(x), **tol)
            torch.testing.assert_close(aot(x.contiguous()), got, rtol=0, atol=0)


def test_cnn_backends_agree_with_eager(tmp_path, monkeypatch):
    """compile and onnx match eager to float32 rounding; bf16 backends to bfloat16's (8 bits of
    mantissa: about 0.4% of a value, and a heuristic here is at most a few hundred cells); onnx-int8
    to a few percent of the heuristic's range on average (256 levels per activation)."""
    from tkheur.learning.heuristic import BACKENDS, LearnedHeuristic

    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    t = Trainer(tiny_cfg(tmp_path, steps=2), say=lambda *_: None)
    t.train_step()
    t.save()
    free = generate_maps("forest", 2, seed=11)
    goals = [(200, 200), (150, 20)]
    eager = LearnedHeuristic(tmp_path / "run" / "model.pt", backend="eager")
    want = [eager(f, (0, 0), g)[0] for f, g in zip(free, goals)]
    import importlib.util

    for b in BACKENDS:
        if b.startswith("onnx") and importlib.util.find_spec("onnxruntime") is None:  # the optional extra
            with pytest.raises(ValueError, match="onnx needs onnxruntime"):
                LearnedHeuristic(tmp_path / "run" / "model.pt", backend=b)
            continue
        h = LearnedHeuristic(tmp_path / "run" / "model.pt", backend=b)
        got, timing = h.batch(np.stack(free), goals)  # batched: both maps in one call
        assert timing.cnn_ms > 0
        for g_, w, f in zip(got, want, free):
            if b == "onnx-int8":
                span = float(w[f].max() - w[f].min())
                assert np.isfinite(g_[f]).all() and float(np.abs(g_ - w)[f].mean()) <= 0.05 * span, (
                    b,
                    float(np.abs(g_ - w)[f].mean()),
                    span,
                )
                continue
            tol = 1e-3 * (1 + np.abs(w)) if not b.endswith("bf16") else 0.01 * (1 + np.abs(w))
            assert (np.abs(g_ - w)[f] <= tol[f]).all(), (b, float(np.abs(g_ - w)[f].max()))
    with pytest.raises(FieldError, match="^backend: unknown backend 'tpu'") as e:
        LearnedHeuristic(tmp_path / "run" / "model.pt", backend="tpu")
    assert e.value.as_flags(FLAGS).startswith("--cnn-backend: unknown backend 'tpu'")


def test_compiled_training_step_matches_eager(tmp_path, monkeypatch):
    """--compile on (what --compile auto picks for the default 1500-step run) computes the same loss
    and gradients as eager from the same weights and batch, to float32 rounding (inductor reorders
    sums). Weights after an Adam step are not compared: Adam's first step is lr x sign(gradient),
    which turns rounding noise on near-zero gradients into full-size steps."""
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    runs = {}
    for mode in ("off", "on"):
        t = Trainer(tiny_cfg(tmp_path, steps=2, amp="off", compile=mode, out=str(tmp_path / mode)), say=lambda *_: None)
        assert t.compiled == (mode == "on")
        main, td, _ = t.loss(*t.sample_batch())
        (main + td).backward()
        runs[mode] = (float(main.detach()), [p.grad.clone() for p in t.model.parameters()])
    assert runs["on"][0] == pytest.approx(runs["off"][0], rel=1e-4)  # float32 sums reordered over ~1e5 terms
    for a, b in zip(runs["on"][1], runs["off"][1]):
        # element-wise, float32 gradients through BatchNorm on a batch of 2 differ by a few percent
        # between two eager kernel orders (channels_last against contiguous) too; their direction does not
        cos = float(torch.nn.functional.cosine_similarity(a.flatten(), b.flatten(), dim=0))
        assert cos > 0.999, cos


def test_warm_up_runs_once_per_input_shape_before_any_timing(tmp_path, monkeypatch):
    from tkheur.learning.heuristic import LearnedHeuristic

    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    t = Trainer(tiny_cfg(tmp_path, steps=2), say=lambda *_: None)
    t.save()
    h = LearnedHeuristic(tmp_path / "run" / "model.pt", backend="eager")
    calls = []
    forward = h._forward
    h._forward = lambda x: (calls.append(tuple(x.shape)), forward(x))[1]
    free = generate_maps("forest", 1, seed=2)[0]
    for _ in range(3):
        h(free, (0, 0), (200, 200))
    assert calls == [(1, 3, 224, 224)] * 5  # 2 warm-up calls, then one timed call per map
    h.batch(np.stack([free, free]), [(200, 200), (100, 100)])
    assert calls[5:] == [(2, 3, 224, 224)] * 3  # a new shape warms up again


def test_stop_at_ends_a_sitting_and_the_resumed_run_equals_an_unbroken_one(tmp_path):
    from tkheur.learning.config import train_command

    a, b = tmp_path / "a", tmp_path / "b"
    args = ["--env", "forest", *TINY[:1], "5", *TINY[2:], "--ckpt-every", "1"]
    assert run_module("train", [*args, "--out", str(a)], tmp_path).returncode == 0
    p = run_module("train", [*args, "--out", str(b), "--stop-at", "3"], tmp_path)
    assert p.returncode == 0, p.stderr
    ck = load_checkpoint(b / "model.pt")
    assert ck["step"] == 3 and ck["sessions"] == [{"from": 0, "to": 5, "stopped": 3}]
    assert ck["schedule"][-1]["to"] == 5  # the planned schedule, not one of 3 steps
    p = run_module("train", ["--out", str(b), "--resume"], tmp_path)
    assert p.returncode == 0, p.stderr
    ck, full = load_checkpoint(b / "model.pt"), load_checkpoint(a / "model.pt")
    assert ck["step"] == 5 and "--stop-at 3 && python -m train --resume" in train_command(ck["config"], ck["sessions"])
    for k in full["model"]:
        torch.testing.assert_close(ck["model"][k], full["model"][k], rtol=1e-4, atol=1e-5)
    p = run_module("train", ["--out", str(b), "--resume", "--stop-at", "2"], tmp_path)
    assert p.returncode == 2 and "--stop-at: 2 is not after" in p.stderr


def test_best_checkpoint_holds_the_lowest_validation_search_cost(tmp_path, monkeypatch):
    """best.pt is the validation with the lowest learned-greedy search cost in metrics.csv; its
    weights give that figure again (validated independently here); it ships but does not resume."""
    import csv

    from tkheur.grid.planning import MODE_GREEDY, run_search
    from tkheur.learning.heuristic import LearnedHeuristic

    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    cfg = tiny_cfg(tmp_path, steps=6, eval_every=1, ckpt_every=3, lr=0.01, val_maps=3)
    t = Trainer(cfg, say=lambda *_: None)
    assert t.run() == 0
    rows = list(csv.DictReader(open(tmp_path / "run" / "metrics.csv")))
    costs = [float(r["val_search_cost"]) for r in rows]
    want_step = int(rows[int(np.argmin(costs))]["step"])  # the first of the lowest
    best = load_checkpoint(tmp_path / "run" / "best.pt")
    assert best["eval_only"] and "optimizer" not in best
    assert best["step"] == want_step and best["best"]["val_search_cost"] == pytest.approx(min(costs))
    h = LearnedHeuristic(best, backend="eager")
    got = []
    for m, (s, g), ok in zip(t.vals["forest"].maps, t.vals["forest"].queries, t.vals["forest"].ok):
        if ok:
            got.append(run_search(m, s, g, MODE_GREEDY, h(m, s, g)[0], max_expansions=200_000).expanded)
    assert np.mean(got) == pytest.approx(min(costs))
    p = run_module(
        "train", ["--out", str(tmp_path / "run"), "--resume", "--steps", "8", "--extend-schedule", "hold"], tmp_path
    )
    assert p.returncode == 0, p.stderr  # resumes from model.pt; the best so far carries over
    assert load_checkpoint(tmp_path / "run" / "model.pt")["best"]["val_search_cost"] <= min(costs)


def _resume_with_a_new_monitor(tmp_path, *flags):
    """A tiny 4-step run stopped at step 2, then resumed with ``flags`` (a new monitor): (its OUT,
    the checkpoint before the resume, the checkpoint after it)."""
    out = tmp_path / "r"
    p = run_module("train", ["--out", str(out), "--env", "forest", *TINY, "--steps", "4", "--stop-at", "2"], tmp_path)
    assert p.returncode == 0, p.stderr
    before = load_checkpoint(out / "model.pt")
    p = run_module("train", ["--out", str(out), "--resume", *flags], tmp_path)
    assert p.returncode == 0, p.stderr
    return out, before, load_checkpoint(out / "model.pt")


def test_a_resume_with_a_larger_monitoring_set_is_in_the_card_command(tmp_path):
    """--val-maps on --resume: the new set validates from there on, best.pt restarts on it, and the
    command chain gives each sitting the set it ran with."""
    from tkheur.learning.config import train_command

    _, _, ck = _resume_with_a_new_monitor(tmp_path, "--val-maps", "3")
    assert (
        ck["config"]["val_maps"] == 3
        and ck["sessions"][1]["val_maps"] == 3
        and ck["sessions"][1]["val_maps_before"] == 2
    )
    assert ck["best"]["step"] > 2  # the best of the new set only
    cmd = train_command(ck["config"], ck["sessions"])
    first, second = cmd.split(" && ")
    assert "--val-maps 2" in first and "--val-maps 3" in second and "--resume" in second


def test_a_resume_that_lifts_the_monitoring_cap_is_in_the_card_command(tmp_path):
    """--monitor-cap on --resume: a new monitor, so best.pt restarts on it, and the command chain
    gives the first sitting the default cap (no flag) and the resume its --monitor-cap."""
    from tkheur.learning.config import train_command

    out, before, ck = _resume_with_a_new_monitor(tmp_path, "--monitor-cap", "0")
    assert before["config"]["monitor_cap"] == 200_000 and before["best"]["step"] <= 2
    assert ck["config"]["monitor_cap"] == 0 and ck["sessions"][1]["monitor_cap_before"] == 200_000
    assert ck["best"]["step"] > 2  # the best of the new monitor only
    first, second = train_command(ck["config"], ck["sessions"]).split(" && ")
    assert "--monitor-cap" not in first and "--resume --monitor-cap 0" in second
    p = run_module(
        "train",
        ["--out", str(out), "--resume", "--steps", "6", "--extend-schedule", "hold", "--monitor-cap", "-1"],
        tmp_path,
    )
    assert p.returncode == 2 and "--monitor-cap: must be an integer >= 0 (0 = no cap), got -1" in p.stderr
    assert "Traceback" not in p.stderr and load_checkpoint(out / "model.pt")["step"] == 4  # refused before any work


def test_a_resume_with_a_denser_validation_keeps_the_stream_and_the_best(tmp_path):
    """--eval-every on --resume: a cadence, not a monitor. The weights end as an unbroken run's,
    validation follows the new cadence, best.pt keeps its figures, and the command chain has it."""
    import csv

    from tkheur.learning.config import train_command

    out, before, ck = _resume_with_a_new_monitor(tmp_path, "--eval-every", "1")
    full = tmp_path / "full"
    p = run_module("train", ["--out", str(full), "--env", "forest", *TINY, "--steps", "4"], tmp_path)
    assert p.returncode == 0, p.stderr
    a = load_checkpoint(full / "model.pt")
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], ck["model"][k], rtol=1e-4, atol=1e-5)
    steps = [int(r["step"]) for r in csv.DictReader(open(out / "metrics.csv"))]
    assert steps == [2, 3, 4]  # every 2 to the stop, every step after it
    assert ck["sessions"][1]["eval_every"] == 1 and ck["sessions"][1]["eval_every_before"] == 2
    assert ck["best"]["val_search_cost"] <= before["best"]["val_search_cost"]  # the earlier best still counts
    first, second = train_command(ck["config"], ck["sessions"]).split(" && ")
    assert "--eval-every 2" in first and "--resume --eval-every 1" in second


def test_neighbour_loss_against_a_loop(rng):
    """--grad-loss's term: every 8-neighbour pair with both cells labelled, once, by a plain loop."""
    from tkheur.learning.training import neighbour_loss

    B, H, W = 2, 7, 9
    pred, tgt = rng.random((B, H, W)), rng.random((B, H, W))
    mask = (rng.random((B, H, W)) > 0.3).astype(np.float32)
    want = 0.0
    for b in range(B):
        for r in range(H):
            for c in range(W):
                for dr in (-1, 0, 1):
                    for dc in (-1, 0, 1):
                        rr, cc = r + dr, c + dc
                        if (dr, dc) != (0, 0) and 0 <= rr < H and 0 <= cc < W and mask[b, r, c] and mask[b, rr, cc]:
                            want += ((pred[b, rr, cc] - pred[b, r, c]) - (tgt[b, rr, cc] - tgt[b, r, c])) ** 2
    got = neighbour_loss(torch.from_numpy(pred), torch.from_numpy(tgt), torch.from_numpy(mask))
    assert float(got) == pytest.approx(want / 2)  # the loop sees each pair from both ends
    shifted = neighbour_loss(torch.from_numpy(tgt + 3.0), torch.from_numpy(tgt), torch.from_numpy(mask))
    assert float(shifted) == pytest.approx(0.0, abs=1e-9)  # a constant offset orders neighbours the same


def test_monitoring_counts_the_searches_it_stopped_at_the_cap(tmp_path, monkeypatch):
    """val_capped counts the monitored searches that hit the expansion cap (--monitor-cap), checked
    against a plain greedy search with the same heuristic and no cap: with a cap below every map's
    uncapped cost all are counted, with one above none is, and with 0 (no cap) none is either."""
    from dataclasses import replace

    import tkheur.learning.monitor as validation
    from tkheur.grid.planning import MODE_GREEDY, run_search

    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    t = Trainer(tiny_cfg(tmp_path, val_maps=3), say=lambda *_: None)
    (val,) = t.vals.values()
    model = t.model.eval()
    with torch.inference_mode():
        y = model(torch.from_numpy(val.x).to(memory_format=torch.channels_last)).float().numpy() * t.cfg.target_scale
    H, W = val.maps[0].shape
    uncapped = []
    for i, (m, (s, g), ok) in enumerate(zip(val.maps, val.queries, val.ok)):
        r0, c0 = val.offsets[i]
        if ok:
            h = y[i, r0 : r0 + H, c0 : c0 + W].astype(np.float64)
            uncapped.append(run_search(m, s, g, MODE_GREEDY, h, corner_cutting=t.cfg.corner_cutting).expanded)
    assert uncapped and min(uncapped) > 1
    low = validation.validate_env(model, val, replace(t.cfg, monitor_cap=min(uncapped) - 1), t.device)
    assert low["val_capped"] == len(uncapped) and low["val_search_cost"] == min(uncapped) - 1
    high = validation.validate_env(model, val, replace(t.cfg, monitor_cap=max(uncapped) + 1), t.device)
    assert high["val_capped"] == 0 and high["val_search_cost"] == pytest.approx(np.mean(uncapped))
    none = validation.validate_env(model, val, replace(t.cfg, monitor_cap=0), t.device)
    assert none["val_capped"] == 0 and none["val_search_cost"] == pytest.approx(np.mean(uncapped))


def test_metrics_csv_keeps_columns_a_resumed_run_adds(tmp_path):
    """A run resumed by newer code may log a column its first rows lack: the CSV carries every
    column, older rows leave it empty, and reading back restores each row as it was."""
    from tkheur.learning.runstate import read_metrics, write_metrics

    rows = [{"step": 100, "loss": 0.5}, {"step": 200, "loss": 0.25, "val_capped": 3.0}]
    write_metrics(tmp_path / "metrics.csv", rows)
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines[0] == "step,loss,val_capped" and lines[1] == "100,0.5,"
    assert read_metrics(tmp_path / "metrics.csv", 10_000) == rows
    assert read_metrics(tmp_path / "metrics.csv", 150) == rows[:1]


def test_cell_losses_against_their_formulas(rng):
    """mse, l1 and huber per cell against numpy written from the definitions, on errors either side
    of the huber threshold; huber is continuous at it, and a training step runs with each."""
    from tkheur.learning.training import cell_loss

    d = rng.normal(0, 0.05, size=(4, 9, 9))
    delta = 0.03
    a = np.abs(d)
    want = {"mse": d**2, "l1": a, "huber": np.where(a <= delta, d**2 / 2, delta * a - delta**2 / 2)}
    assert (a < delta).any() and (a > delta).any()
    for kind, w in want.items():
        np.testing.assert_allclose(cell_loss(torch.from_numpy(d), kind, delta).numpy(), w, rtol=1e-12, atol=1e-15)
    edge = torch.tensor([delta - 1e-9, delta + 1e-9], dtype=torch.float64)
    lo, hi = cell_loss(edge, "huber", delta).tolist()
    assert abs(lo - hi) < 1e-9 and abs(lo - delta**2 / 2) < 1e-9


@pytest.mark.parametrize("loss", ["l1", "huber"])
def test_robust_losses_train(tmp_path, loss, monkeypatch):
    """The loss falls on a fixed batch under l1 and huber too (the per-cell loss is wired into eq. 4)."""
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    t = Trainer(tiny_cfg(tmp_path, loss=loss, huber_delta=1.0, lr=0.003), say=lambda *_: None)
    batch, offsets, x = t.sample_batch()
    losses = []
    for _ in range(30):
        main, _, pred = t.loss(batch, offsets, x)
        t.opt.zero_grad()
        main.backward()
        t.opt.step()
        losses.append(float(main))
    d = (pred.detach().double().numpy() - batch.target / t.cfg.target_scale)[batch.mask > 0]
    if loss == "l1":  # the value logged is the l1 loss of that prediction, computed by hand
        assert losses[-1] == pytest.approx(float(np.abs(d).mean()), rel=1e-3)
    assert losses[-1] < 0.5 * losses[0]


def test_the_ema_copy_has_plain_batchnorm_with_the_same_weights():
    """Under DDP on CUDA the model's BatchNorm becomes SyncBatchNorm; the EMA copy, whose statistics
    rank 0 re-estimates alone, must not join that collective: it gets plain BatchNorm, same numbers."""
    from tkheur.learning.ema import EMA

    torch.manual_seed(0)
    model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(HeuristicNet(ModelConfig()))
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.SyncBatchNorm):
                m.running_mean.uniform_(-1, 1)
                m.running_var.uniform_(0.5, 2)
    ema = EMA(model, 0.99)
    kinds = {type(m) for m in ema.model.modules()}
    assert torch.nn.SyncBatchNorm not in kinds and torch.nn.BatchNorm2d in kinds
    assert any(isinstance(m, torch.nn.SyncBatchNorm) for m in model.modules())  # the training model keeps its own
    theirs, ours = model.state_dict(), ema.model.state_dict()
    assert theirs.keys() == ours.keys() and all(torch.equal(theirs[k], ours[k]) for k in theirs)
    x = torch.randn(2, 3, 32, 32)
    model.eval()
    assert torch.allclose(ema.model(x), model(x), atol=1e-6)  # eval mode: the same function


def test_a_resume_keeps_a_newer_better_best_pt(tmp_path, monkeypatch):
    """A run killed after it wrote best.pt but before its next model.pt resumes from an older record:
    the best.pt on disk, better under the same monitor, must be the bar, never replaced by a worse one."""
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    t = Trainer(tiny_cfg(tmp_path, steps=2, eval_every=1), say=lambda *a: None)
    t.run()
    best = load_checkpoint(tmp_path / "run" / "best.pt")["best"]
    ck = load_checkpoint(tmp_path / "run" / "model.pt")
    ck["best"] = {"step": 0, "val_search_cost": best["val_search_cost"] + 1000.0}  # an older, worse record
    r = Trainer(tiny_cfg(tmp_path, steps=2, eval_every=1), say=lambda *a: None)
    r.restore(ck)
    assert r.best == best
    before = (tmp_path / "run" / "best.pt").read_bytes()
    worse = {"val_search_cost": best["val_search_cost"] + 1.0, "val_search_ratio": best["val_search_ratio"] * 1.01}
    assert not r.keep_if_best(worse)  # worse than best.pt: kept as is
    assert (tmp_path / "run" / "best.pt").read_bytes() == before
    other = Trainer(tiny_cfg(tmp_path, steps=2, eval_every=1, val_maps=1), say=lambda *a: None)
    other.restore(ck)  # a new monitor: best.pt's figure is of other maps, and best restarts
    assert other.best is None


def test_a_resume_with_only_model_pt_writes_best_pt_again(tmp_path, monkeypatch):
    """A run that goes on across sittings keeps model.pt alone: a resume in a checkout without its
    best.pt writes best.pt again, the weights of the best validation (kept here before the loss) and
    its record, and the run goes on from there; a checkpoint without the copy says so and writes none."""
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    out = tmp_path / "run"
    flags = ["--steps", "4", "--stop-at", "3", "--eval-every", "1", "--lr", "0.01"]
    p = run_module("train", ["--out", str(out), "--env", "forest", *TINY, *flags], tmp_path)
    assert p.returncode == 0, p.stderr
    kept = load_checkpoint(out / "best.pt")
    (out / "best.pt").unlink()  # what a fresh checkout of the committed model.pt has
    from tkheur.learning.config import config_from_dict

    ck = load_checkpoint(out / "model.pt")
    t = Trainer(config_from_dict(ck["config"]), say=lambda *a: None)  # the run's own config, as --resume reads it
    t.restore(ck)
    back = load_checkpoint(out / "best.pt")
    assert back["best"] == kept["best"] and back["step"] == kept["step"] and back["eval_only"]
    assert back["model"].keys() == kept["model"].keys()
    assert all(torch.equal(back["model"][k], kept["model"][k]) for k in kept["model"])
    assert back["metrics"] == kept["metrics"] and back["sessions"] == kept["sessions"]
    (out / "best.pt").unlink()
    old = load_checkpoint(out / "model.pt")
    del old["best_ckpt"]  # a model.pt written before it carried best.pt
    said = []
    t = Trainer(config_from_dict(old["config"]), say=said.append)
    t.restore(old)
    assert not (out / "best.pt").exists() and t.best == kept["best"]
    assert any("not in" in m and f"step {kept['best']['step']}" in m for m in said)


def test_best_pt_is_picked_on_the_configs_pick(tmp_path, monkeypatch):
    """pick=ratio keeps the validation of the lower mean ratio to optimal-greedy though its plain mean
    cost is higher (a costly source dominates that mean); pick=cost keeps the other. A config saved
    before the field picks on cost, as such runs did."""
    from dataclasses import asdict

    from tkheur.learning.config import check_config, config_from_dict

    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    first = {"val_search_cost": 5000.0, "val_search_ratio": 3.0}
    second = {"val_search_cost": 5200.0, "val_search_ratio": 2.0}
    for pick, kept in (("ratio", second), ("cost", first)):
        t = Trainer(tiny_cfg(tmp_path, pick=pick, out=str(tmp_path / pick)), say=lambda *a: None)
        assert t.keep_if_best(first)
        assert t.keep_if_best(second) == (kept is second)
        assert {k: t.best[k] for k in kept} == kept
        assert load_checkpoint(tmp_path / pick / "best.pt")["best"] == t.best
    saved = asdict(tiny_cfg(tmp_path))
    del saved["pick"]
    assert config_from_dict(saved).pick == "cost" and tiny_cfg(tmp_path).pick == "ratio"
    with pytest.raises(ValueError, match="pick: unknown value 'best'"):
        check_config(tiny_cfg(tmp_path, pick="best"))


def test_features_of_one_map_and_many_goals_equal_those_of_its_copies():
    from tkheur.grid.generators import generate_maps
    from tkheur.learning.features import canvas_shape, centred_features, centred_features_of_one_map

    free = generate_maps("mazes", 1, seed=3)[0]
    goals = np.argwhere(free)[::1231][:6]
    canvas = canvas_shape(free.shape)
    want, woff = centred_features(np.repeat(free[None], len(goals), 0), goals, canvas)
    got, goff = centred_features_of_one_map(free, goals, canvas)
    np.testing.assert_array_equal(got, want)  # bit for bit: the goal channel as the kernel computes it
    np.testing.assert_array_equal(goff, woff)
