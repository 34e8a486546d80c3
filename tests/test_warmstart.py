"""--init: a run that starts from the weights of another checkpoint (a warm start)."""

import hashlib

import pytest
import torch

from tests.helpers import TINY, run_module, tiny_cfg
from tkheur.learning.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from tkheur.learning.config import train_command
from tkheur.learning.training import Trainer
from tkheur.zoo.cards import init_line
from tkheur.zoo.ship import export

SAY = lambda *_: None  # noqa: E731


def _donor(tmp_path, **kw):
    """A 2-step run whose model.pt the tests start from."""
    t = Trainer(tiny_cfg(tmp_path, steps=2, out=str(tmp_path / "donor"), **kw), say=SAY)
    assert t.run() == 0
    return tmp_path / "donor" / "model.pt"


def _same(model, weights):
    sd = model.state_dict()
    assert set(sd) == set(weights)
    return all(torch.equal(sd[k].float(), weights[k].float()) for k in sd)


def test_init_starts_the_model_and_the_ema_from_the_checkpoint_eval_weights(tmp_path, monkeypatch):
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    path = _donor(tmp_path, ema=0.9)
    saved = torch.load(path, map_location="cpu", weights_only=True)["model"]  # the donor's eval (EMA) weights
    fresh = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "fresh"), seed=5, ema=0.9), say=SAY)
    assert not _same(fresh.model, saved)  # a random init differs: the check below can fail
    t = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "warm"), seed=5, ema=0.9, init=str(path)), say=SAY)
    assert _same(t.model, saved) and _same(t.ema_model, saved)
    assert t.init["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest() and t.init["step"] == 2
    assert t.run() == 0
    ck = load_checkpoint(tmp_path / "warm" / "model.pt")
    assert ck["init"]["sha256"] == t.init["sha256"]
    assert (
        load_checkpoint(tmp_path / "warm" / "best.pt")["init"] == ck["init"]
    )  # best.pt ships: its card needs the chain
    assert f"--init {path}" in train_command(ck["config"], ck["sessions"])
    line = init_line(ck["init"])  # the card's chain: the donor's own command
    assert f"`{path}`" in line and "--steps 2" in line and "--ema 0.9" in line and t.init["sha256"][:12] in line


def test_init_from_a_shipped_float16_model(tmp_path, monkeypatch):
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    ck = load_checkpoint(_donor(tmp_path))
    shipped = tmp_path / "shipped.pt"
    save_checkpoint(shipped, export(ck, fp16=True))
    t = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "warm"), init=str(shipped)), say=SAY)
    half = {k: (v.half().float() if v.is_floating_point() else v) for k, v in ck["model"].items()}
    assert _same(t.model, half)


def test_init_with_hard_maps_scores_the_train_maps_before_the_first_step(tmp_path, monkeypatch):
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    path = _donor(tmp_path, env="single_bugtrap")
    kw = dict(env="single_bugtrap", steps=2, batch_size=4, hard_maps=0.5, hard_every=100, hard_top=0.34)
    cold = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "cold"), **kw), say=SAY)
    assert cold.run(stop_at=1) == 0 and cold.data.hard is None  # random weights: the first scoring waits for hard_every
    warm = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "warm"), init=str(path), **kw), say=SAY)
    assert warm.run(stop_at=1) == 0
    assert warm.data.hard is not None and len(warm.data.hard) == 3  # ceil(0.34 * 6)


def test_init_of_another_architecture_is_a_one_line_error(tmp_path, monkeypatch):
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    path = _donor(tmp_path, residual=False)
    with pytest.raises(CheckpointError) as e:
        Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "warm"), init=str(path)), say=SAY)
    assert e.value.field == "init" and "goal_residual" in str(e.value) and "\n" not in str(e.value)
    assert e.value.as_flags().startswith("--init: ") and "match its --residual and --target-scale" in e.value.as_flags()


def test_init_cli_errors_and_a_resume_that_no_longer_needs_the_file(tmp_path):
    p = run_module("train", ["--out", str(tmp_path / "x"), "--init", str(tmp_path / "nope.pt"), *TINY], tmp_path)
    assert (
        p.returncode == 2 and "--init:" in p.stderr and "no such checkpoint" in p.stderr and "Traceback" not in p.stderr
    )
    p = run_module("train", ["--out", str(tmp_path / "donor"), "--steps", "2", *TINY[2:]], tmp_path)
    assert p.returncode == 0, p.stderr
    donor = tmp_path / "donor.pt"
    (tmp_path / "donor" / "model.pt").rename(donor)
    p = run_module("train", ["--out", str(tmp_path / "warm"), "--init", "donor.pt", "--stop-at", "2", *TINY], tmp_path)
    assert p.returncode == 0, p.stderr
    assert "init: weights of donor.pt (step 2" in p.stderr
    p = run_module("train", ["--out", str(tmp_path / "warm"), "--resume", "--init", "donor.pt"], tmp_path)
    assert p.returncode == 2 and "--init: not with --resume" in p.stderr
    donor.unlink()  # the resume continues its own weights: the donor file is no longer read
    p = run_module("train", ["--out", str(tmp_path / "warm"), "--resume"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert load_checkpoint(tmp_path / "warm" / "model.pt")["step"] == 3
