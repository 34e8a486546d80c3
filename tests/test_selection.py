"""The selection split: the last tenth of each env's train maps, held out of training and monitored
on, so that picks never read the validation split that is reported."""

import numpy as np
import pytest
from PIL import Image

from tests.helpers import run_eval
from tkheur.grid.maps import dataset_files, grid_digest, load_map, train_copies
from tkheur.learning.config import TrainConfig, config_from_dict, train_command
from tkheur.learning.data import TrainingData

N_TRAIN, N_VAL, SIZE = 20, 4, 24


def _map(index: int) -> np.ndarray:
    """A free square map with ``index`` written in binary as walls in row 8: each index its own grid."""
    free = np.ones((SIZE, SIZE), bool)
    for bit in range(8):
        if index >> bit & 1:
            free[8, 3 + 2 * bit] = False
    return free


def _dataset(tmp_path, copies=()):
    """A dataset folder with N_TRAIN train maps (index i) and N_VAL validation maps (index 100 + i, or
    the train map named in ``copies`` {validation i: train index})."""
    for split, names in (("train", range(N_TRAIN)), ("validation", range(N_TRAIN, N_TRAIN + N_VAL))):
        folder = tmp_path / "forest" / split
        folder.mkdir(parents=True)
        for n in names:
            index = dict(copies).get(n - N_TRAIN, n if split == "train" else 100 + n)
            Image.fromarray(np.where(_map(index), 255, 0).astype(np.uint8)).save(folder / f"{n}.png")
    return tmp_path


def test_selection_is_the_last_tenth_of_train_in_numeric_order(tmp_path):
    root = _dataset(tmp_path)
    names = lambda split: [f.name for f in dataset_files(root, "forest", split)]  # noqa: E731
    numeric = [f"{i}.png" for i in range(N_TRAIN)]  # 0, 1, ..., 10, ... (not 0, 1, 10, 11, ...)
    assert names("train") == numeric
    assert names("selection") == numeric[-2:]  # a tenth of 20
    assert names("train-fit") == numeric[:-2]


def test_selection_maps_never_reach_training(tmp_path):
    root = _dataset(tmp_path)
    cfg = TrainConfig(env="forest", data_dir=str(root), val_maps=5, batch_size=8, augment="none")
    data = TrainingData(cfg, say=lambda *_: None)
    held = {grid_digest(load_map(f)) for f in dataset_files(root, "forest", "selection")}
    assert len(held) == 2
    assert {grid_digest(m) for m in data.pool}.isdisjoint(held)  # the pool that batches, hard maps and BN draw from
    assert len(data.pool) == N_TRAIN - 2
    assert {grid_digest(m) for m in data.vals["forest"].maps} == held  # the monitor reads the selection maps
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(30):
        seen |= {grid_digest(m) for m in data.draw_maps(rng).free}
    assert seen and seen.isdisjoint(held)
    data.hard = np.arange(len(data.pool))[:4]  # a hard pool is indices into the same pool
    assert {grid_digest(data.pool[i]) for i in data.hard}.isdisjoint(held)
    bn = data.bn_batches(np.random.default_rng(1), 2)  # BatchNorm re-estimation draws through draw_maps
    assert len(bn) == 2 and bn[0].shape[0] == cfg.batch_size


def test_without_selection_a_run_trains_on_every_train_map_and_monitors_validation(tmp_path):
    root = _dataset(tmp_path)
    cfg = TrainConfig(env="forest", data_dir=str(root), val_maps=3, selection=False)
    data = TrainingData(cfg, say=lambda *_: None)
    assert len(data.pool) == N_TRAIN
    want = [grid_digest(load_map(f)) for f in dataset_files(root, "forest", "validation")[:3]]
    assert [grid_digest(m) for m in data.vals["forest"].maps] == want


def test_a_config_saved_before_the_split_reads_as_without_it():
    old = {k: v for k, v in TrainConfig(env="forest", steps=100).__dict__.items() if k != "selection"}
    assert config_from_dict(old).selection is False
    assert "--selection false" in train_command(old)  # its command reproduces it
    assert "--selection" not in train_command(TrainConfig(env="forest", steps=100).__dict__)


def test_train_copies_are_found_by_grid(tmp_path):
    root = _dataset(tmp_path, copies={0: 7, 2: 7, 3: 19})
    assert train_copies(root, "forest") == {"20.png": "7.png", "22.png": "7.png", "23.png": "19.png"}


@pytest.mark.parametrize("bad", [["--split", "test"], ["--split", "selection", "--no-train-copies"]])
def test_eval_split_flags_are_checked(tmp_path, bad):
    p = run_eval(["--envs", "forest", "--limit", "1", *bad], tmp_path, data=True)
    assert p.returncode == 2 and "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
