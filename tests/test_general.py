"""A model of any map: the generated families, the cf target and its head, and the Moving AI benchmark."""

import heapq
import json
import math

import numpy as np
import pytest
import torch
from scipy import ndimage

from tests.helpers import run_eval, run_module
from tkheur.grid.families import FAMILIES, generate_family_map, generate_family_maps
from tkheur.grid.maps import ENVS, GENERAL, MapError, parse_envs
from tkheur.learning.config import TrainConfig
from tkheur.learning.features import GOAL_SCALE
from tkheur.learning.model import CF_MIN, HeuristicNet, sized_config
from tkheur.learning.training import cf_loss, model_config

CROSS = ndimage.generate_binary_structure(2, 1)


@pytest.mark.parametrize("family", FAMILIES)
def test_family_maps_are_seeded_connected_and_of_their_shape(family):
    a = generate_family_maps(family, 3, seed=5, shape=(64, 97))
    b = generate_family_maps(family, 3, seed=5, shape=(64, 97))
    c = generate_family_maps(family, 3, seed=6, shape=(64, 97))
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))
    for m in a + c:
        assert m.shape == (64, 97) and m.dtype == bool
        lab, n = ndimage.label(m, structure=CROSS)
        assert n == 1, f"{family}: {n} free components"
        assert m[0, 0] and m[-1, -1] and m[0, -1] and m[-1, 0]
        assert 0.2 < m.mean() < 1.0


def test_families_differ_in_kind():
    """Measured on the maps, not read from the generators: random maps have no long straight walls,
    rooms have full-length wall lines with gaps, mazes have corridors (about half the cells blocked)."""
    rng = np.random.default_rng(0)
    random_ = generate_family_map("random", rng)
    rooms = generate_family_map("rooms", rng)
    maze = generate_family_map("maze", rng)
    walls_of = lambda m: max((~m).sum(axis=1).max(), (~m).sum(axis=0).max()) / m.shape[0]  # noqa: E731
    assert walls_of(rooms) > 0.8 > walls_of(random_)
    assert 0.3 < 1 - maze.mean() < 0.7
    assert 0.6 < random_.mean() < 0.97  # densities 0.05-0.35, less the cut-off pockets


def test_parse_envs_general_and_families():
    assert parse_envs("general", families=True) == list(ENVS) + list(FAMILIES) == list(GENERAL)
    assert parse_envs("forest,rooms", families=True) == ["forest", "rooms"]
    with pytest.raises(MapError, match="unknown environment 'rooms'"):
        parse_envs("rooms")  # where only the dataset's envs make sense
    with pytest.raises(MapError, match="general"):
        parse_envs("cities", families=True)
    with pytest.raises(ValueError, match="unknown map family"):
        generate_family_map("cities", np.random.default_rng(0))


def _cf_net(goal_input="bounded"):
    torch.manual_seed(0)
    return HeuristicNet(sized_config("small", goal_residual=1.0, head="cf", goal_input=goal_input)).eval()


def test_cf_head_divides_the_goal_distance_and_bounds_the_encoder_input():
    net = _cf_net()
    x = torch.rand(2, 3, 32, 40) * 3.0  # (B, 3, H, W); channel 2 the goal distance in feature units
    seen = {}
    net.encoder[0].register_forward_pre_hook(lambda mod, inp: seen.setdefault("x", inp[0].detach().clone()))
    with torch.no_grad():
        h = net(x)  # (B, H, W)
    d = x[:, 2]
    assert torch.allclose(seen["x"][:, 2], d / (1 + d)) and torch.equal(seen["x"][:, :2], x[:, :2])
    assert (h >= d * (1 - 1e-6)).all()  # cf <= 1: never under the straight line
    assert (h <= d / CF_MIN * (1 + 1e-6)).all()
    # the factor the head applied: the decoder's output through a sigmoid, computed here from the layers
    with torch.no_grad():
        y = net.decoder(net.encoder(seen["x"]))[:, 0]
    assert torch.allclose(h, d / torch.sigmoid(y).clamp_min(CF_MIN), rtol=1e-5, atol=1e-6)


def test_cf_loss_against_a_hand_computation():
    cfg = TrainConfig(target="cf", target_scale=50.0)
    rng = np.random.default_rng(1)
    goal = rng.uniform(0.1, 2.0, (2, 4, 5)).astype(np.float32)  # the feature: distance / GOAL_SCALE
    d = goal * GOAL_SCALE / cfg.target_scale  # in target units
    tgt = d / rng.uniform(0.3, 1.0, d.shape)  # cost-to-go >= distance
    tgt[0, 0, 0] = 0.0  # the goal cell: no factor
    pred = d / rng.uniform(0.2, 1.0, d.shape)
    weight = (rng.random(d.shape) < 0.7).astype(np.float32) * 2.0
    want = 0.0
    for w, dd, t, p in zip(weight.ravel(), d.ravel(), tgt.ravel(), pred.ravel()):
        if w > 0 and t > 0:
            want += w * (dd / p - dd / t) ** 2
    got = cf_loss(*(torch.from_numpy(np.asarray(a, np.float32)) for a in (pred, tgt, weight, goal)), cfg)
    assert float(got) == pytest.approx(float(want), rel=1e-4)


def test_model_config_of_the_targets():
    assert model_config(TrainConfig(target="cf", goal_feature="bounded")).head == "cf"
    assert model_config(TrainConfig(target="cf")).goal_residual == GOAL_SCALE / 100.0
    assert model_config(TrainConfig(target="bd", residual=False)).head == "cost"
    with pytest.raises(ValueError, match="goal_feature"):
        from tkheur.learning.config import check_config

        check_config(TrainConfig(goal_feature="log"))


def test_train_cf_on_families_then_eval_it(tmp_path):
    """The train entry point on two generated families and the cf target, then ``--movingai`` on maps
    written in Moving AI's format, with lengths from an independent Dijkstra."""

    out = tmp_path / "run"
    p = run_module(
        "train",
        ["--env", "rooms,street", "--target", "cf", "--goal-feature", "bounded",
         "--steps", "2", "--batch-size", "2", "--generated-maps", "3", "--val-maps", "1", "--eval-every", "2",
         "--model-size", "small", "--compile", "off", "--corner-cutting", "false", "--out", str(out)],
        tmp_path, timeout=600,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "generated rooms maps" in p.stderr and "street validation MAE" in p.stderr
    bench = tmp_path / "bench"
    _write_movingai(bench / "maze" / "m1.map", generate_family_map("maze", np.random.default_rng(3), (40, 48)))
    _write_movingai(bench / "random" / "r1.map", generate_family_map("random", np.random.default_rng(4), (48, 40)))
    res_path = tmp_path / "mai.json"
    p = run_eval(["--movingai", str(bench), "--model", str(out / "model.pt"), "--limit", "3", "--min-length", "5",
                  "--out", str(res_path)], tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = json.loads(res_path.read_text())
    assert {r["env"] for r in res["results"]} == {"maze", "random"}
    assert {r["method"] for r in res["results"]} == {
        "learned-greedy",
        "euclid-greedy",
        "octile-astar",
        "optimal-greedy",
    }
    assert res["protocol"]["length_mismatches"] == []
    for r in res["maps"]:
        assert r["found"] and r["path_quality"] >= r["optimal_cost"] * (1 - 1e-6)
    assert "| maze | learned-greedy | 3/3 |" in p.stdout


def _dijkstra(free, start, goal):
    """Octile shortest path length without corner cutting, by a plain heap Dijkstra."""
    H, W = free.shape
    dist = {start: 0.0}
    heap = [(0.0, start)]
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if (r, c) == goal:
            return d
        if d > dist[(r, c)]:
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                a, b = r + dr, c + dc
                if (dr, dc) == (0, 0) or not (0 <= a < H and 0 <= b < W) or not free[a, b]:
                    continue
                if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                    continue
                nd = d + (math.sqrt(2) if dr and dc else 1.0)
                if nd < dist.get((a, b), math.inf):
                    dist[(a, b)] = nd
                    heapq.heappush(heap, (nd, (a, b)))
    return math.inf


def _write_movingai(path, free, n=6):
    """``free`` as a Moving AI .map, and n scenarios from corner regions with Dijkstra's lengths."""
    path.parent.mkdir(parents=True, exist_ok=True)
    H, W = free.shape
    body = "\n".join("".join("." if v else "@" for v in row) for row in free)
    path.write_text(f"type octile\nheight {H}\nwidth {W}\nmap\n{body}\n")
    rng = np.random.default_rng(H * W)
    cells = np.argwhere(free)
    lines = ["version 1"]
    for _ in range(n):
        s, g = (tuple(int(v) for v in cells[rng.integers(len(cells))]) for _ in range(2))
        opt = _dijkstra(free, s, g)
        lines.append(f"0\t{path.name}\t{W}\t{H}\t{s[1]}\t{s[0]}\t{g[1]}\t{g[0]}\t{opt:.8f}")
    path.with_name(path.name + ".scen").write_text("\n".join(lines) + "\n")


def test_movingai_arena_lengths_exact(movingai_dir, tmp_path):
    """The arena map under Moving AI's rules: every picked scenario's BD length is the file's."""
    from tkheur.grid.maps import read_movingai_scen

    out = tmp_path / "arena.json"
    p = run_eval(["--movingai", str(movingai_dir), "--limit", "30", "--out", str(out)], tmp_path)
    assert p.returncode == 0, p.stderr
    res = json.loads(out.read_text())
    long = [s.optimal for s in read_movingai_scen(movingai_dir / "arena.map.scen") if s.optimal >= 50]
    picked = [long[i] for i in np.linspace(0, len(long) - 1, min(30, len(long))).round().astype(int)]
    rows = [r for r in res["maps"] if r["method"] == "octile-astar"]
    assert [r["optimal_cost"] for r in rows] == pytest.approx(picked, abs=1e-3)
    assert all(r["path_quality"] == pytest.approx(r["optimal_cost"], abs=1e-3) for r in rows)  # A* is optimal


def test_movingai_bad_input(tmp_path):
    p = run_eval(["--movingai", str(tmp_path / "none")], tmp_path)
    assert p.returncode == 2 and "--movingai" in p.stderr and "not a folder" in p.stderr
    assert "Traceback" not in p.stderr
    (tmp_path / "fam").mkdir()
    (tmp_path / "fam" / "x.map").write_text("type octile\nheight 2\nwidth 2\nmap\n..\n..\n")
    p = run_eval(["--movingai", str(tmp_path)], tmp_path)
    assert p.returncode == 2 and "no scenario file x.map.scen" in p.stderr


def test_generated_benchmark_round_trips_with_dijkstra_lengths(tmp_path):
    """Written maps read back cell for cell, and every scenario's length is an independent Dijkstra's."""
    from tkheur.evaluation.movingai import find_movingai, write_generated_benchmark

    files = write_generated_benchmark(tmp_path, ["rooms", "game"], (40, 56), maps=2, scenarios=4, seed=1000)
    assert [f.relative_to(tmp_path).as_posix() for f in files] == [
        "rooms/rooms-1000-0.map", "rooms/rooms-1000-1.map", "game/game-1000-0.map", "game/game-1000-1.map"
    ]  # fmt: skip
    found = {(m.family, m.name): m for m in find_movingai(tmp_path)}
    for fam in ("rooms", "game"):
        want = generate_family_maps(fam, 2, seed=1000, shape=(40, 56))
        for i, free in enumerate(want):
            m = found[(fam, f"{fam}-1000-{i}")]
            assert np.array_equal(m.free, free)
            assert 1 <= len(m.scenarios) <= 4
            assert [s.optimal for s in m.scenarios] == sorted(s.optimal for s in m.scenarios)
            for s in m.scenarios:
                assert s.optimal >= 50 and free[s.start] and free[s.goal]
                assert s.optimal == pytest.approx(_dijkstra(free, s.start, s.goal), rel=1e-5)
                assert s.bucket == int(s.optimal // 4)


def test_shipped_name_of_general_runs():
    from tkheur.core.errors import FieldError
    from tkheur.zoo.ship import shipped_name

    assert shipped_name("general", "cf") == (list(ENVS), "general")
    assert shipped_name("forest", "bd") == (["forest"], "forest-bd")
    with pytest.raises(FieldError, match="general"):
        shipped_name("forest,rooms", "cf")


def test_general_table_against_each_envs_own_model(tmp_path):
    from tkheur.zoo.tables import general_table

    assert general_table(tmp_path) == ""
    own = {"forest": 300.0, "mazes": 400.0}
    gen = {"forest": 330.0, "mazes": 600.0}
    for env, cost in own.items():
        (tmp_path / f"{env}-sparse.pt").write_bytes(b"")
        fig = {"eval": {"learned_search_cost": cost, "learned_path_quality": 290.0}}
        (tmp_path / f"{env}-sparse.json").write_text(json.dumps(fig))
    by_env = {
        e: {"learned_search_cost": c, "optimal_search_cost": 250.0, "learned_path_quality": 300.0}
        for e, c in gen.items()
    }
    (tmp_path / "general.json").write_text(json.dumps({"eval_by_env": by_env}))
    table = general_table(tmp_path)
    rows = {line.split(" | ")[0][2:]: line for line in table.splitlines()[2:]}
    assert set(rows) == {"forest", "mazes"}
    assert f"| {gen['forest'] / own['forest']:.3f}x |" in rows["forest"]  # 1.10x: within the bar
    assert f"| **{gen['mazes'] / own['mazes']:.3f}x** |" in rows["mazes"]  # 1.50x: over it, in bold
