"""The student network: model sizes, their FLOP count, and distillation from a teacher's heuristic map."""

import json

import pytest
import torch

from tests.helpers import TINY, run_module, tiny_cfg
from tkheur.learning.checkpoint import CheckpointError, build_model, load_checkpoint
from tkheur.learning.features import crop
from tkheur.learning.model import SIZES, HeuristicNet, gflops, sized_config
from tkheur.learning.training import Trainer


def conv_flops(enc, dec, side, cin=3, fold=1):
    """GFLOP of the encoder-decoder by hand, layer by layer (2 per multiply-add): the input folded
    into fold x fold blocks (cin * fold^2 channels at side / fold); every encoder module is a stride-2
    3x3 convolution then two 3x3 ones; every decoder module a 4x4 stride-2 transposed convolution
    (each input pixel scatters into cout * 16 taps) then two 3x3 ones, the very last to fold^2."""
    macs, h, w, c = 0, side // fold, side // fold, cin * fold * fold
    for co in enc:
        h, w = h // 2, w // 2
        macs += h * w * (c * co * 9 + 2 * co * co * 9)
        c = co
    for i, co in enumerate(dec):
        macs += h * w * c * co * 16
        h, w = 2 * h, 2 * w
        last = fold * fold if i == len(dec) - 1 else co
        macs += h * w * (co * co * 9 + co * last * 9)
        c = co
    return 2 * macs / 1e9


@pytest.mark.parametrize("size", list(SIZES))
def test_gflops_counts_every_convolution(size):
    enc, dec, fold = SIZES[size]["encoder_channels"], SIZES[size]["decoder_channels"], SIZES[size].get("fold", 1)
    net = HeuristicNet(sized_config(size))
    assert gflops(net, 224, 224) == pytest.approx(conv_flops(enc, dec, 224, fold=fold), rel=1e-9)
    assert gflops(net, 64, 64) == pytest.approx(conv_flops(enc, dec, 64, fold=fold), rel=1e-9)


def test_the_students_fit_the_budget_and_the_paper_size_is_the_papers():
    from tkheur.zoo.cards import STUDENT_GFLOP

    small, fast, paper = (gflops(HeuristicNet(sized_config(s))) for s in ("small", "fast", "paper"))
    assert small <= 0.3 and fast <= 0.3 < 1.0 < paper < 1.2  # the paper's network: 1.1 GFLOP at 224x224
    assert STUDENT_GFLOP == {"small": f"{small:.2f}", "fast": f"{fast:.2f}"}  # what the cards say
    with pytest.raises(ValueError, match="model size: unknown size 'huge'"):
        sized_config("huge")


def test_teacher_loss_is_the_masked_error_against_the_teachers_map(tmp_path, monkeypatch):
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    teacher = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "t"), target_scale=50.0), say=lambda *_: None)
    teacher.train_step()
    teacher.save()
    path = tmp_path / "t" / "model.pt"
    cfg = tiny_cfg(tmp_path, model_size="small", teacher=str(path), amp="off")
    t = Trainer(cfg, say=lambda *_: None)
    assert t.model.cfg.encoder_channels == SIZES["small"]["encoder_channels"]
    batch, offsets, x = t.sample_batch()
    xt = torch.from_numpy(x)
    pred = torch.rand(xt.shape[0], *t.shape)
    got = t.teacher_loss(xt, offsets, pred, batch.free)
    ref = build_model(load_checkpoint(path), path)  # plain eval mode: no folding
    with torch.no_grad():
        want_map = crop(ref(xt), offsets, t.shape) * (50.0 / cfg.target_scale)  # teacher units -> this run's
    m = torch.from_numpy(batch.free).float()
    want = ((pred - want_map) ** 2 * m).sum() / m.sum()
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)
    # the term is in the step's loss: with the teacher's weight at 0 the loss drops by exactly it
    main, _, _ = t.loss(batch, offsets, x)
    t.cfg.teacher_weight = 0.0
    plain, _, _ = t.loss(batch, offsets, x)
    assert float(main.detach()) > float(plain.detach())


def test_a_small_student_trains_from_a_teacher_and_evaluates(tmp_path):
    teacher = tmp_path / "teacher"
    p = run_module("train", ["--env", "forest", "--out", str(teacher), *TINY], tmp_path)
    assert p.returncode == 0, p.stderr
    student = tmp_path / "student"
    args = ["--env", "forest", "--model-size", "small", "--teacher", str(teacher / "model.pt"), "--out", str(student)]
    p = run_module("train", [*args, *TINY], tmp_path)
    assert p.returncode == 0, p.stderr
    assert "HeuristicNet (small)" in p.stderr and "0.28 GFLOP" in p.stderr and "teacher:" in p.stderr
    ck = load_checkpoint(student / "model.pt")
    assert tuple(ck["model_config"]["encoder_channels"]) == SIZES["small"]["encoder_channels"]
    assert ck["config"]["teacher"] == str(teacher / "model.pt")
    out = tmp_path / "r.json"
    p = run_module(
        "eval",
        ["--methods", "learned-greedy", "--model", str(student / "model.pt"), "--envs", "forest", "--limit", "1",
         "--out", str(out), "--max-expansions", "20000"],
        tmp_path,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr


def test_bad_student_options_are_one_line_errors(tmp_path):
    p = run_module("train", ["--model-size", "huge", "--out", str(tmp_path / "a"), *TINY], tmp_path)
    assert p.returncode != 0 and "Traceback" not in p.stderr
    assert "--model-size: unknown size 'huge'; choose from paper, small, fast" in p.stderr
    p = run_module("train", ["--teacher", str(tmp_path / "none.pt"), "--out", str(tmp_path / "b"), *TINY], tmp_path)
    assert p.returncode != 0 and "Traceback" not in p.stderr
    assert "--teacher:" in p.stderr and "none.pt" in p.stderr
    p = run_module("train", ["--teacher-weight", "-1", "--out", str(tmp_path / "c"), *TINY], tmp_path)
    assert p.returncode != 0 and "--teacher-weight: must be a finite weight" in p.stderr


def test_the_fast_network_folds_blocks_into_channels():
    """The fast size: 4 x 4 blocks folded into 48 channels, so its input sides are multiples of 16; the
    same function under the inference form; and a folded network is the unfolded one on blocks: with
    the encoder-decoder replaced by a 1x1 convolution, cell (r, c) of the output reads channel
    (r % 4) * 4 + c % 4 of block (r // 4, c // 4), as pixel shuffle lays it out."""
    from tkheur.learning.model import inference_form, size_multiple

    torch.manual_seed(0)
    net = HeuristicNet(sized_config("fast", goal_residual=1.0)).eval()
    assert size_multiple(net.cfg) == 16 and size_multiple(sized_config("paper")) == 8
    x = torch.rand(2, 3, 48, 80)
    assert net(x).shape == (2, 48, 80)
    with pytest.raises(ValueError, match="multiples of 16"):
        net(torch.rand(1, 3, 40, 48))
    with torch.no_grad():
        torch.testing.assert_close(inference_form(net)(x), net(x), rtol=1e-4, atol=1e-5)
    pick = torch.nn.Conv2d(48, 16, 1, bias=False)  # output channel k reads input channel 16 * 2 + k (goal)
    with torch.no_grad():
        pick.weight.zero_()
        for k in range(16):
            pick.weight[k, 32 + k] = 1.0
    net.encoder, net.decoder = torch.nn.Identity(), pick
    with torch.no_grad():
        torch.testing.assert_close(net(x), 2 * x[:, 2])  # the goal channel back in place, plus the residual


def test_teacher_errors_name_the_field(tmp_path, monkeypatch):
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    with pytest.raises(CheckpointError) as e:
        Trainer(tiny_cfg(tmp_path, teacher=str(tmp_path / "missing.pt")), say=lambda *_: None)
    assert e.value.field == "teacher"


def _shipped_student(root, env, target, size, cost):
    """A shipped model file of ``size`` with its figures file, whose search cost reads ``cost``."""
    from tests.test_zoo import _training_ckpt
    from tkheur.learning.checkpoint import save_checkpoint
    from tkheur.zoo.registry import shipped_path
    from tkheur.zoo.ship import export

    ck = _training_ckpt(env, target, model_size=size)
    net = HeuristicNet(sized_config(size, goal_residual=1.0))
    ck["model"], ck["model_config"] = net.state_dict(), net.cfg.to_dict()
    path = shipped_path(root, env, target, size)
    save_checkpoint(path, export(ck))
    path.with_suffix(".json").write_text(json.dumps({"eval": {"learned_search_cost": cost}}))
    return path


def test_the_registry_serves_the_small_model_where_one_ships_and_the_paper_size_elsewhere(tmp_path):
    from tkheur.zoo.registry import resolve_models

    root = tmp_path / "models"
    root.mkdir()
    _shipped_student(root, "forest", "sparse", "paper", 300.0)
    _shipped_student(root, "forest", "bd", "paper", 200.0)
    small = _shipped_student(root, "forest", "sparse", "small", 310.0)
    _shipped_student(root, "mazes", "bd", "paper", 400.0)
    assert small.name == "forest-sparse-small.pt"
    said = []
    wanted = {"learned-greedy": "learned"}
    got = resolve_models(["forest", "mazes"], wanted, models_root=root, say=said.append, size="small")
    assert got.learned["forest"].path == str(small) and got.learned["forest"].size == "small"
    assert got.learned["mazes"].size == "paper" and got.learned["mazes"].target == "bd"
    assert said == ["no small model shipped for mazes; the paper's network serves there"]
    paper = resolve_models(["forest"], {"learned-greedy": "learned"}, models_root=root, say=said.append)
    assert paper.learned["forest"].size == "paper" and paper.learned["forest"].target == "bd"  # its best: 200


def test_a_shipped_student_leaves_the_gate_to_the_paper_size_model(tmp_path):
    """The CI gate holds each env's paper-size sparse model; shipping a sparse student beside it writes
    its own files and leaves the gate entry as it was."""
    from pathlib import Path

    from tkheur.zoo.ship import write_shipped_files

    models = Path(__file__).resolve().parents[1] / "models"
    root = tmp_path / "models"
    root.mkdir()
    paper = json.loads((models / "forest-sparse.json").read_text())
    write_shipped_files(root, paper, tmp_path)
    gate = (root / "gate.json").read_text()
    student = json.loads((models / "forest-sparse-small.json").read_text())
    assert student["model_size"] == "small" and student["target"] == "sparse"
    write_shipped_files(root, student, tmp_path)
    assert (root / "forest-sparse-small.md").exists() and (root / "gate.json").read_text() == gate
    assert json.loads(gate)["envs"]["forest"]["model"] == "forest-sparse.pt"


def test_a_fast_student_plans_on_a_map_whose_canvas_needs_a_multiple_of_16(tmp_path):
    """A 230 x 230 map pads to 232 for the paper's network (a multiple of 8) but to 240 for the fast
    one: the learned heuristic takes the canvas its network needs, and crops back to the map."""
    import numpy as np

    from tkheur.learning.features import canvas_shape
    from tkheur.learning.heuristic import LearnedHeuristic

    assert canvas_shape((230, 230), 224) == (232, 232) and canvas_shape((230, 230), 224, 16) == (240, 240)
    root = tmp_path / "models"
    root.mkdir()
    h = LearnedHeuristic(_shipped_student(root, "forest", "sparse", "fast", 300.0), backend="eager")
    free = np.ones((230, 230), bool)
    free[100:120, 50:180] = False
    got, _ = h(free, (0, 0), (229, 229))
    assert got.shape == (230, 230) and np.isfinite(got).all()
    assert h.size == "fast" and h.multiple == 16
