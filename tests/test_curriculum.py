"""--curriculum: the labels' reach from the goal, for BD and sparse targets, and in a run."""

import math

import numpy as np
import pytest

from tests.helpers import TINY, run_module, tiny_cfg
from tkheur.core.errors import FieldError
from tkheur.grid.generators import generate_maps
from tkheur.grid.reference import cost_to_go as reference_cost_to_go
from tkheur.learning.config import TrainConfig, check_config
from tkheur.learning.targets import make_targets
from tkheur.learning.training import Trainer


def _dist(a, b) -> float:
    return math.hypot(int(a[0]) - int(b[0]), int(a[1]) - int(b[1]))


def test_bd_reach_keeps_the_labels_near_the_goal():
    """The BD mask under a reach is the reachable cells within that straight-line distance of the
    goal (cell by cell, plain python), with their exact cost-to-go; without it, every reachable cell."""
    maps = np.stack(generate_maps("forest", 3, seed=5))
    reach = 20.0
    b = make_targets("bd", maps, np.random.default_rng(3), True, reach=reach)
    full = make_targets("bd", maps, np.random.default_rng(3), True)
    assert np.array_equal(b.goals, full.goals)  # the same draw of goals
    for k in range(len(maps)):
        g = tuple(int(x) for x in b.goals[k])
        ctg = reference_cost_to_go(maps[k], g)  # plain-python Dijkstra
        H, W = maps[k].shape
        want = np.array([[np.isfinite(ctg[i, j]) and _dist((i, j), g) <= reach for j in range(W)] for i in range(H)])
        assert np.array_equal(b.mask[k], want) and want.sum() < np.isfinite(ctg).sum()
        np.testing.assert_allclose(b.target[k][want], ctg[want], rtol=1e-5)
        assert np.array_equal(full.mask[k], np.isfinite(ctg))


@pytest.mark.parametrize("kind", ["sparse", "sparse-td"])
def test_sparse_reach_draws_every_start_near_the_goal(kind):
    """Under a reach, the first start and the start of every further path lie within it, and the
    labels stay the exact cost-to-go; a mutant that ignores the reach draws starts far away."""
    maps = np.stack(generate_maps("forest", 4, seed=6))
    reach = 15.0
    for seed in range(3):
        b = make_targets(kind, maps, np.random.default_rng(seed), True, paths=4, reach=reach)
        for k in range(len(maps)):
            g = tuple(int(x) for x in b.goals[k])
            assert _dist(b.starts[k], g) <= reach
            assert len(b.paths[k]) >= 2 and tuple(b.paths[k][-1]) == g
            ctg = reference_cost_to_go(maps[k], g)
            np.testing.assert_allclose(b.target[k][b.mask[k]], ctg[b.mask[k]], rtol=1e-5)
    far = make_targets(kind, maps, np.random.default_rng(0), True)
    assert max(_dist(s, g) for s, g in zip(far.starts, far.goals)) > reach  # the uniform draw reaches further


@pytest.mark.parametrize("kind", ["sparse", "sparse-td"])
def test_further_paths_start_within_reach_too(kind):
    """On an open map an optimal path never moves away from the goal in either coordinate, so every
    cell of a path from a start within the reach lies within it: all labelled cells do, for the
    further paths as for the first. Without the reach, labels lie further out."""
    free = np.ones((3, 64, 64), bool)
    for reach, inside in ((10.0, True), (None, False)):
        b = make_targets(kind, free, np.random.default_rng(4), True, paths=8, reach=reach)
        far = max(_dist(c, b.goals[k]) for k in range(len(free)) for c in np.argwhere(b.mask[k]))
        assert (far <= 10.0) == inside


def test_reach_grows_to_the_whole_map_and_a_run_uses_it(tmp_path, monkeypatch):
    """reach_at follows D * (start + (1 - start) t / curriculum), is None from the curriculum's end;
    the batch of step 0 has its starts within reach, and a run with it trains and checkpoints."""
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    t = Trainer(
        tiny_cfg(tmp_path, target="sparse", curriculum=10, curriculum_start=0.1, batch_size=4), say=lambda *_: None
    )
    D = math.hypot(*t.shape)
    assert t.reach_at(0) == pytest.approx(0.1 * D)
    assert t.reach_at(5) == pytest.approx(D * (0.1 + 0.9 * 0.5))
    assert t.reach_at(10) is None and t.reach_at(11) is None
    batch, _, _ = t.sample_batch()
    assert all(_dist(s, g) <= 0.1 * D for s, g in zip(batch.starts, batch.goals))
    assert t.run() == 0
    off = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "off"), target="sparse"), say=lambda *_: None)
    assert off.reach_at(0) is None


@pytest.mark.parametrize(
    "kw,needle",
    [
        (dict(curriculum=-1), "--curriculum: must be an integer >= 0"),
        (dict(curriculum_start=0.0), "--curriculum-start: must be a share in (0, 1]"),
        (
            dict(curriculum=100, target="sparse", sparse_labels="closed"),
            "--curriculum: draws the starts of path labels",
        ),
    ],
)
def test_curriculum_bad_config(kw, needle):
    with pytest.raises(FieldError) as e:
        check_config(TrainConfig(**kw))
    assert needle in e.value.as_flags()  # the library names the field; the command line prints its flag


def test_curriculum_bad_flag_one_line_error(tmp_path):
    p = run_module("train", ["--out", str(tmp_path / "x"), "--curriculum-start", "2", *TINY], tmp_path)
    assert (
        p.returncode == 2
        and "--curriculum-start: must be a share in (0, 1]" in p.stderr
        and "Traceback" not in p.stderr
    )
