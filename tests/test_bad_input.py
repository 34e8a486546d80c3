"""Bad checkpoints, maps and sizes: clear one-line errors, never code execution, never a traceback."""

import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
import torch
from PIL import Image

import tkheur
from tests.helpers import run_eval
from tkheur.grid.maps import MapError
from tkheur.learning.checkpoint import FORMAT_VERSION, CheckpointError, load_checkpoint, save_checkpoint
from tkheur.learning.config import TrainConfig
from tkheur.learning.heuristic import LearnedHeuristic
from tkheur.learning.training import Trainer


@pytest.fixture(scope="module")
def ckpt_path(tmp_path_factory):
    d = tmp_path_factory.mktemp("ck")
    saved = os.environ.pop("TKHEUR_DATA", None)  # train on generated maps; put the variable back after
    try:
        t = Trainer(
            TrainConfig(steps=1, batch_size=1, val_maps=1, generated_maps=2, out=str(d), device="cpu", threads=1),
            say=lambda *_: None,
        )
        t.train_step()
        t.save()
    finally:
        if saved is not None:
            os.environ["TKHEUR_DATA"] = saved
    return d / "model.pt"


class Evil:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_bad_checkpoints(tmp_path, ckpt_path):
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "nope.pt")
    (tmp_path / "empty.pt").write_bytes(b"")
    with pytest.raises(CheckpointError, match="empty"):
        load_checkpoint(tmp_path / "empty.pt")
    data = ckpt_path.read_bytes()
    (tmp_path / "torn.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "torn.pt")
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(tmp_path / "map.png")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "map.png")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a tkheur checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    ck = load_checkpoint(ckpt_path)
    save_checkpoint(tmp_path / "newer.pt", {k: v for k, v in ck.items() if k not in ("format", "format_version")})
    raw = torch.load(tmp_path / "newer.pt", weights_only=True)
    raw["format_version"] = FORMAT_VERSION + 1
    torch.save(raw, tmp_path / "newer.pt")
    with pytest.raises(CheckpointError, match="newer"):
        load_checkpoint(tmp_path / "newer.pt")
    arch = dict(ck)
    arch["model_config"] = dict(ck["model_config"], encoder_channels=[8, 16, 32])
    torch.save(arch, tmp_path / "arch.pt")
    with pytest.raises(CheckpointError, match="does not match this architecture"):
        LearnedHeuristic(tmp_path / "arch.pt")


def test_checkpoint_never_runs_code(tmp_path):
    marker = tmp_path / "evil_marker"  # this test's own folder: parallel runs never share it
    (tmp_path / "evil.pt").write_bytes(pickle.dumps({"format": "tkheur-checkpoint", "x": Evil(marker)}))
    with pytest.raises(CheckpointError):
        load_checkpoint(tmp_path / "evil.pt")
    assert not os.path.exists(marker)


def test_map_with_no_free_cell(tmp_path):
    Image.fromarray(np.zeros((5, 5), np.uint8)).save(tmp_path / "black.png")
    with pytest.raises(MapError, match="no free cell"):
        tkheur.load_map(tmp_path / "black.png")


@pytest.mark.parametrize("kind", ["torn", "other", "dir"])
def test_eval_bad_model_one_line_error(tmp_path, ckpt_path, kind):
    if kind == "torn":
        path = tmp_path / "torn.pt"
        path.write_bytes(ckpt_path.read_bytes()[:1000])
    elif kind == "other":
        path = tmp_path / "other.pt"
        torch.save([1, 2, 3], path)
    else:
        path = tmp_path
    p = run_eval(
        [
            "--methods",
            "learned-greedy",
            "--model",
            str(path),
            "--envs",
            "forest",
            "--limit",
            "1",
            "--out",
            str(tmp_path / "r.json"),
        ],
        tmp_path,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert len([ln for ln in p.stderr.splitlines() if ln.startswith("eval: error")]) == 1


def test_other_sizes_work_everywhere(tmp_path, ckpt_path):
    """Non-square, non-201 maps: features, BD, every planner and the CNN (fully convolutional)."""
    root = tmp_path / "data"
    (root / "forest" / "validation").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i, shape in enumerate([(150, 230), (97, 64)]):
        img = np.where(rng.random(shape) < 0.15, 0, 255).astype(np.uint8)
        img[0, 0] = img[-1, -1] = 255
        Image.fromarray(img).save(root / "forest" / "validation" / f"{i}.png")
    out = tmp_path / "r.json"
    p = run_eval(
        [
            "--data-dir",
            str(root),
            "--envs",
            "forest",
            "--out",
            str(out),
            "--model",
            str(ckpt_path),
            "--methods",
            "optimal-greedy,euclid-greedy,euclid-astar,dijkstra,learned-greedy",
            "--max-expansions",
            "100000",
        ],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr
    import json

    res = json.loads(out.read_text())
    rows = {r["method"]: r for r in res["results"]}
    assert rows["dijkstra"]["n_maps"] == 2
    assert rows["learned-greedy"]["cnn_ms_median"] > 0
    from tkheur.grid import reference as ref
    from tkheur.grid.maps import load_map

    for i in range(2):  # A* and Dijkstra are optimal on each non-square map; every method's path is a path
        free = load_map(root / "forest" / "validation" / f"{i}.png")
        H, W = free.shape
        best = ref.cost_to_go(free, (H - 1, W - 1))[0, 0]
        per = {r["method"]: r for r in res["maps"] if r["map"] == f"{i}.png"}
        if not np.isfinite(best):
            assert not per["dijkstra"]["solvable"]
            continue
        for m in ("euclid-astar", "dijkstra", "optimal-greedy"):
            assert per[m]["path_quality"] == pytest.approx(best, rel=1e-9), m
        for m in ("euclid-greedy", "learned-greedy"):
            assert not per[m]["found"] or per[m]["path_quality"] >= best - 1e-9, m


@pytest.mark.parametrize(
    "module",
    [
        "train",
        "eval",
        "train.ship",
        "train.bench",
        "train.compare",
        "train.bnspread",
        "eval.bench",
        "eval.scale",
        "eval.viewer_check",
        "eval.reexpansions",
    ],
)
def test_every_command_prints_its_help(module, tmp_path):
    """``--help`` of every entry point exits 0 with its usage (a stray % in a help text, e.g. "1% of
    lr", once made argparse's formatter raise)."""
    env = {**os.environ, "RERUN": "off"}
    p = subprocess.run(
        [sys.executable, "-m", module, "--help"],
        cwd=os.path.dirname(os.path.dirname(__file__)),
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0 and p.stdout.startswith(f"usage: python -m {module}") and "Traceback" not in p.stderr
