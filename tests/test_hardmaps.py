"""--hard-maps: the scoring of the train maps, the hard pool, the draw, and a run that resumes."""

import numpy as np
import pytest
import torch

from tests.helpers import TINY, run_module, tiny_cfg
from tkheur.core.errors import FieldError
from tkheur.grid.maps import default_query
from tkheur.grid.planning import MODE_GREEDY, run_search
from tkheur.grid.reference import cost_to_go as reference_cost_to_go
from tkheur.learning.checkpoint import load_checkpoint
from tkheur.learning.config import TrainConfig, check_config
from tkheur.learning.features import canvas_shape, center_offset
from tkheur.learning.hardmaps import HardMaps, draw_indices, hard_indices
from tkheur.learning.targets import make_targets
from tkheur.learning.training import Trainer


def test_hard_indices_are_the_top_share_by_score():
    rng = np.random.default_rng(3)
    scores = rng.random(41) * 10
    scores[[2, 9]] = np.nan  # unreachable queries never count
    got = hard_indices(scores, 0.25)
    valid = [i for i in range(41) if np.isfinite(scores[i])]
    k = -(-len(valid) * 25 // 100)  # ceil(0.25 * 39) = 10
    # independent: a map is in the pool when fewer than k valid maps score higher
    want = [i for i in valid if sum(scores[j] > scores[i] for j in valid) < k]
    assert len(got) == k and sorted(got.tolist()) == sorted(want)
    assert all(scores[got[i]] >= scores[got[i + 1]] for i in range(k - 1))  # hardest first
    assert hard_indices(np.array([np.nan, 5.0]), 0.01).tolist() == [1]  # at least one
    assert len(hard_indices(np.full(4, np.nan), 0.5)) == 0


def test_draw_without_a_pool_is_the_uniform_stream_and_with_one_takes_its_share():
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    assert draw_indices(a, 50, 16, 0.5, None).tolist() == b.choice(50, 16, replace=False).tolist()
    hard = np.array([4, 11, 30])
    for seed in range(20):
        idx = draw_indices(np.random.default_rng(seed), 50, 16, 0.25, hard)
        assert len(idx) == 16 and set(idx[:4].tolist()) <= set(hard.tolist())
        assert all(0 <= i < 50 for i in idx)


def test_scores_are_search_cost_ratios_to_optimal_greedy(tmp_path, monkeypatch):
    """A model whose output is the exact BD field scores 1.0 on every map; a constant one scores what
    greedy search with a flat heuristic expands over what it expands with the exact field."""
    from tkheur.grid.generators import generate_maps

    cfg = tiny_cfg(tmp_path, env="single_bugtrap", target_scale=1.0)
    maps = generate_maps("single_bugtrap", 5, seed=4)
    hm = HardMaps(maps, "single_bugtrap", cfg)
    shape = maps[0].shape
    canvas = canvas_shape(shape, cfg.canvas)
    r0, c0 = center_offset(shape, canvas)
    fields = []
    for m in maps:
        s, g = default_query("single_bugtrap", m.shape)
        fields.append(reference_cost_to_go(m, g))  # plain-python Dijkstra, not the Taichi kernel

    class Exact(torch.nn.Module):  # returns each map's BD field, in the order the maps are fed
        def __init__(self, fs, value=None):
            super().__init__()
            self.fs, self.i, self.value = fs, 0, value

        def forward(self, x):
            out = torch.zeros(x.shape[0], *canvas)
            for b in range(x.shape[0]):
                f = (
                    np.where(np.isfinite(self.fs[self.i]), self.fs[self.i], 1e6)
                    if self.value is None
                    else np.full(shape, self.value)
                )
                out[b, r0 : r0 + shape[0], c0 : c0 + shape[1]] = torch.from_numpy(f.astype(np.float32))
                self.i += 1
            return out

    pool = hm.score(Exact(fields), torch.device("cpu"))
    np.testing.assert_allclose(pool.scores, 1.0)
    flat = hm.score(Exact(fields, value=7.0), torch.device("cpu"))
    for k, (m, f) in enumerate(zip(maps, fields)):
        s, g = default_query("single_bugtrap", m.shape)
        want = (
            run_search(m, s, g, MODE_GREEDY, np.full(shape, 7.0), max_expansions=200_000).expanded
            / run_search(m, s, g, MODE_GREEDY, f).expanded
        )
        assert flat.scores[k] == pytest.approx(want)
    assert flat.cut == pytest.approx(np.sort(flat.scores)[-2])  # top 25% of 5 maps: 2


def test_hard_maps_run_scores_draws_and_resumes(tmp_path, monkeypatch):
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    say = lambda *_: None  # noqa: E731
    t = Trainer(
        tiny_cfg(tmp_path, env="single_bugtrap", batch_size=4, steps=4, hard_maps=0.5, hard_every=2, hard_top=0.34),
        say=say,
    )
    assert t.data.hard is None
    assert t.run(stop_at=2) == 0
    hard = t.data.hard
    assert hard is not None and len(hard) == 3  # ceil(0.34 * 6)
    free = t.draw_maps(np.random.default_rng(0)).free
    pool = {t.data.pool[i].tobytes() for i in hard}
    assert all(f.tobytes() in pool for f in free[:2])  # half the batch from the hard pool (no --augment)
    ck = load_checkpoint(tmp_path / "run" / "model.pt")
    assert ck["hard"] == [int(i) for i in hard]
    assert "hard_cut" in t.metrics[-1] and t.metrics[-1]["hard_cut"] >= 0
    p = run_module("train", ["--out", str(tmp_path / "run"), "--resume"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert (
        "hard maps: optimal-greedy on 6 train maps" in p.stderr
    )  # the resumed run scores with the restored pool in force
    r = Trainer(
        tiny_cfg(
            tmp_path,
            env="single_bugtrap",
            batch_size=4,
            steps=4,
            hard_maps=0.5,
            hard_every=2,
            hard_top=0.34,
            out=str(tmp_path / "other"),
        ),
        say=say,
    )
    r.restore(ck)
    assert r.data.hard.tolist() == hard.tolist()


@pytest.mark.parametrize(
    "kw,needle",
    [
        (dict(hard_maps=1.5), "--hard-maps: must be a share in [0, 1]"),
        (dict(hard_every=0), "--hard-every: must be a positive integer"),
        (dict(hard_top=0.0), "--hard-top: must be a share in (0, 1]"),
        (dict(hard_maps=0.5, env="forest,mazes"), "--hard-maps: needs one environment"),
        (dict(hard_starts=True, target="sparse"), "--hard-starts: needs --hard-maps"),
        (dict(visit_weight=2.0, hard_maps=0.5), "--visit-weight: needs --hard-starts true"),
        (dict(visit_weight=-1.0, hard_maps=0.5, hard_starts=True), "--visit-weight: must be a finite weight >= 0"),
        (
            dict(visit_weight=float("nan"), hard_maps=0.5, hard_starts=True),
            "--visit-weight: must be a finite weight >= 0",
        ),
    ],
)
def test_hard_maps_bad_config(kw, needle):
    with pytest.raises(FieldError) as e:
        check_config(TrainConfig(**kw))
    assert needle in e.value.as_flags()  # the library names the field; the command line prints its flag


def test_hard_maps_bad_flag_one_line_error(tmp_path):
    p = run_module("train", ["--out", str(tmp_path / "x"), "--hard-maps", "2", *TINY], tmp_path)
    assert p.returncode == 2 and "--hard-maps: must be a share in [0, 1]" in p.stderr and "Traceback" not in p.stderr


def test_hard_maps_resume_matches_an_unbroken_run(tmp_path, monkeypatch):
    """Stopped at the step of a scoring and resumed, a --hard-maps run ends with the weights of one
    that never stopped: the pool in force travels in the checkpoint."""
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    say = lambda *_: None  # noqa: E731
    kw = dict(env="single_bugtrap", batch_size=4, steps=4, hard_maps=0.5, hard_every=2, hard_top=0.34)
    full = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "full"), **kw), say=say)
    assert full.run() == 0
    part = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "part"), **kw), say=say)
    assert part.run(stop_at=2) == 0
    again = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "part"), **kw), say=say)
    again.restore(load_checkpoint(tmp_path / "part" / "model.pt"))
    assert again.data.hard is not None
    assert again.run() == 0
    a, b = full.model.state_dict(), again.model.state_dict()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5)
    # and the pool matters: the same run drawing uniformly after step 2 ends elsewhere
    plain = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "plain"), **{**kw, "hard_maps": 0.0}), say=say)
    assert plain.run() == 0
    assert any(
        not torch.allclose(a[k], plain.model.state_dict()[k], rtol=1e-4, atol=1e-5)
        for k in a
        if a[k].is_floating_point()
    )


def test_visited_cells_are_the_cells_an_independent_search_closes():
    """--hard-starts keeps the cells each hard map's search closed: against the greedy search written
    out in tests/test_reexpansions.py, on trap maps where the Euclidean heuristic re-expands."""
    from tests.test_reexpansions import greedy_closings
    from tkheur.grid.generators import generate_maps
    from tkheur.grid.planning import euclid_heuristic
    from tkheur.learning.hardmaps import visited_cells

    cfg = TrainConfig(monitor_cap=0)
    for m in generate_maps("single_bugtrap", 3, seed=4):
        s, g = default_query("single_bugtrap", m.shape)
        h = euclid_heuristic(m.shape, g)
        got, expanded = visited_cells(m, (s, g), h, cfg)
        closings, ever = greedy_closings(m, s, g, h)
        assert expanded == closings
        assert {tuple(int(v) for v in c) for c in np.argwhere(got)} == ever


def test_hard_starts_draw_the_protocol_goal_and_visited_starts(tmp_path, monkeypatch):
    """The hard maps of a batch get the protocol's goal and the visited cells as starts, turned with
    their map under d8; the sparse paths start there; the other maps draw as before; the masks
    travel in the checkpoint."""
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    kw = dict(
        env="single_bugtrap",
        target="sparse",
        batch_size=4,
        steps=4,
        hard_maps=0.5,
        hard_every=2,
        hard_top=0.34,
        hard_starts=True,
        augment="d8",
        sparse_paths=3,
    )
    t = Trainer(tiny_cfg(tmp_path, **kw), say=lambda *_: None)
    assert t.run(stop_at=2) == 0
    hard, visited = t.data.hard, t.data.visited
    assert visited is not None and visited.shape == (len(hard), *t.shape)
    for j, k in enumerate(hard):  # what a search closes is free
        assert visited[j].any() and not (visited[j] & ~t.data.pool[k]).any()
    H, W = t.shape
    goal = default_query("single_bugtrap", t.shape)[1]
    corner = {
        (goal[0], goal[1]),
        (goal[0], W - 1 - goal[1]),
        (H - 1 - goal[0], goal[1]),
        (H - 1 - goal[0], W - 1 - goal[1]),
    }
    for seed in range(3):
        d = t.draw_maps(np.random.default_rng(seed))
        sizes = sorted(int(v.sum()) for v in visited)
        for b in range(2):  # hard_maps 0.5 of 4: the first two
            cells = [tuple(int(x) for x in c) for c in np.argwhere(d.goal_masks[b])]
            assert len(cells) == 1 and cells[0] in corner  # the protocol's goal, turned: a corner of the square map
            assert int(d.start_masks[b].sum()) in sizes and not (d.start_masks[b] & ~d.free[b]).any()
        assert d.start_masks[2:].all() and d.goal_masks[2:].all()
        batch = make_targets(
            "sparse",
            d.free,
            np.random.default_rng(seed),
            True,
            paths=3,
            goal_masks=d.goal_masks,
            start_masks=d.start_masks,
        )
        for b in range(2):
            s = tuple(int(x) for x in batch.starts[b])
            assert d.start_masks[b][s] and d.goal_masks[b][tuple(int(x) for x in batch.goals[b])]
            # every label is the exact cost-to-go to the one goal (plain-python Dijkstra)
            ctg = reference_cost_to_go(d.free[b], tuple(int(x) for x in batch.goals[b]))
            np.testing.assert_allclose(batch.target[b][batch.mask[b]], ctg[batch.mask[b]], rtol=1e-5)
    ck = load_checkpoint(tmp_path / "run" / "model.pt")
    r = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "other"), **kw), say=lambda *_: None)
    r.restore(ck)
    assert np.array_equal(r.data.visited, visited) and r.data.hard.tolist() == hard.tolist()


def test_bd_hard_starts_take_the_protocol_goal(tmp_path, monkeypatch):
    """With bd targets the hard maps of a batch take the protocol's goal (turned with their map)
    and their dense labels are the exact cost-to-go to it; no starts are kept or restricted."""
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    kw = dict(
        env="single_bugtrap",
        target="bd",
        batch_size=4,
        steps=4,
        hard_maps=0.5,
        hard_every=2,
        hard_top=0.34,
        hard_starts=True,
        augment="d8",
    )
    t = Trainer(tiny_cfg(tmp_path, **kw), say=lambda *_: None)
    assert t.run(stop_at=2) == 0
    assert t.data.hard is not None and len(t.data.hard) and t.data.visited is None
    H, W = t.shape
    goal = default_query("single_bugtrap", t.shape)[1]
    corner = {
        (goal[0], goal[1]),
        (goal[0], W - 1 - goal[1]),
        (H - 1 - goal[0], goal[1]),
        (H - 1 - goal[0], W - 1 - goal[1]),
    }
    for seed in range(3):
        d = t.draw_maps(np.random.default_rng(seed))
        assert d.start_masks is None
        for b in range(2):
            cells = [tuple(int(x) for x in c) for c in np.argwhere(d.goal_masks[b])]
            assert len(cells) == 1 and cells[0] in corner
        assert d.goal_masks[2:].all()
        batch = make_targets(
            "bd", d.free, np.random.default_rng(seed), True, goal_masks=d.goal_masks, start_masks=d.start_masks
        )
        for b in range(2):
            g = tuple(int(x) for x in batch.goals[b])
            assert d.goal_masks[b][g]
            ctg = reference_cost_to_go(d.free[b], g)  # plain-python Dijkstra
            assert np.array_equal(batch.mask[b], np.isfinite(ctg))
            np.testing.assert_allclose(batch.target[b][batch.mask[b]], ctg[batch.mask[b]], rtol=1e-5)
    # without --hard-starts the same run's hard maps draw their goals uniformly
    u = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "uniform"), **{**kw, "hard_starts": False}), say=lambda *_: None)
    assert u.run(stop_at=2) == 0
    assert u.draw_maps(np.random.default_rng(0)).goal_masks is None


def test_bd_visit_weight_weighs_the_cells_the_learned_search_closed(tmp_path, monkeypatch):
    """BD with --visit-weight: the scoring keeps the cells each hard map's search closed, the draw
    gives them (turned with their map) as visit masks on the hard maps only, each of those labelled
    cells counts 1 + w times in the loss's sum over the labelled-cell count, and the masks travel in
    the checkpoint."""
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    w = 5.0
    kw = dict(
        env="single_bugtrap",
        target="bd",
        batch_size=4,
        steps=4,
        hard_maps=0.5,
        hard_every=2,
        hard_top=0.34,
        hard_starts=True,
        augment="d8",
        visit_weight=w,
    )
    t = Trainer(tiny_cfg(tmp_path, **kw), say=lambda *_: None)
    assert t.run(stop_at=2) == 0
    hard, visited = t.data.hard, t.data.visited
    assert visited is not None and visited.shape == (len(hard), *t.shape)
    sizes = sorted(int(v.sum()) for v in visited)
    for seed in range(3):
        d = t.draw_maps(np.random.default_rng(seed))
        assert d.start_masks is None  # BD: no path starts to restrict
        for b in range(2):  # hard_maps 0.5 of 4: the first two
            assert int(d.visit_masks[b].sum()) in sizes and not (d.visit_masks[b] & ~d.free[b]).any()
        assert not d.visit_masks[2:].any()
    batch, offsets, x = t.sample_batch()
    assert batch.weight is not None
    assert set(np.unique(batch.weight).tolist()) <= {1.0, 1.0 + w} and (batch.weight[:2] > 1).any()
    assert (batch.weight[2:] == 1.0).all()
    t.net.eval()
    with torch.no_grad():
        main, _, pred = t.loss(batch, offsets, x)
    # the weighted squared error, computed here from the prediction in numpy
    err = (pred.float().numpy() - batch.target / t.cfg.target_scale) ** 2
    m = batch.mask
    expect = float((err * m * batch.weight).sum() / m.sum())
    plain = float((err * m).sum() / m.sum())
    assert abs(float(main) - expect) <= 1e-5 * expect and abs(expect - plain) > 1e-3 * plain
    ck = load_checkpoint(tmp_path / "run" / "model.pt")
    r = Trainer(tiny_cfg(tmp_path, out=str(tmp_path / "other"), **kw), say=lambda *_: None)
    r.restore(ck)
    assert np.array_equal(r.data.visited, visited)


def test_sparse_paths_start_in_the_start_mask():
    """One start cell allowed: every one of the paths starts there, so the labels are that one
    path, and the label at the start is its exact cost-to-go."""
    from tkheur.grid.generators import generate_maps
    from tkheur.learning.targets import sparse_targets

    m = generate_maps("forest", 1, seed=2)[0]
    free = np.argwhere(m)
    s0, g0 = tuple(free[len(free) // 3]), tuple(free[-1])
    sm, gm = np.zeros((1, *m.shape), bool), np.zeros((1, *m.shape), bool)
    sm[0][s0], gm[0][g0] = True, True
    b = sparse_targets(m[None], np.random.default_rng(0), True, 4, "path", gm, sm)
    assert tuple(b.starts[0]) == s0 and tuple(b.goals[0]) == g0
    assert int(b.mask[0].sum()) == len(b.paths[0])
    assert b.target[0][s0] == pytest.approx(reference_cost_to_go(m, g0)[s0], rel=1e-5)
    with pytest.raises(ValueError, match="start_masks"):
        sparse_targets(m[None], np.random.default_rng(0), True, 1, "closed", None, sm)
