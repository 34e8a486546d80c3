"""Every Taichi kernel against its numpy/scipy reference."""

import numpy as np
import pytest

import tkheur
from kernels.distance import DistanceConfig, edt_kernel, scratch_size
from tests.conftest import random_map
from tkheur.grid import reference as ref
from tkheur.grid.fields import cost_to_go_batch, cost_to_go_jacobi, distance_config
from tkheur.grid.generators import generate_maps


@pytest.mark.parametrize(
    "shape,density", [((1, 1), 0.0), ((7, 13), 0.3), ((64, 64), 0.1), ((50, 31), 0.6), ((201, 201), 0.2)]
)
def test_obstacle_distance_equals_scipy(rng, shape, density):
    free = random_map(rng, *shape, density)
    free.flat[rng.integers(free.size)] = False  # at least one obstacle
    got = tkheur.obstacle_distance(free)
    assert got.dtype == np.float32 and got.shape == shape
    np.testing.assert_allclose(got, ref.obstacle_distance(free), rtol=1e-6, atol=1e-6)


def test_obstacle_distance_batch_and_no_obstacle(rng):
    maps = np.stack([random_map(rng, 40, 30, d) for d in (0.05, 0.3, 0.7)])
    maps[:, 0, 0] = False
    got = tkheur.obstacle_distance(maps)
    for i in range(3):
        np.testing.assert_allclose(got[i], ref.obstacle_distance(maps[i]), rtol=1e-6, atol=1e-6)
    assert np.isinf(tkheur.obstacle_distance(np.ones((5, 6), bool))).all()


@pytest.mark.parametrize("serial", [True, False])
def test_edt_kernel_both_schedules_equal_scipy(rng, serial):
    """The EDT kernel run on one thread in order and in parallel chunks of rows and columns (the
    wrappers pick by batch size, ``distance_config``), on one batch: maps of several densities, one
    without obstacles, one with a single obstacle row (every other row's envelope has one apex)."""
    maps = np.stack([random_map(rng, 70, 45, d) for d in (0.02, 0.3, 0.8, 0.0, 0.0)])
    maps[:3, 0, 0] = False
    maps[4, 35, :] = False
    cfg = DistanceConfig(serial=serial)
    g = np.empty(maps.shape, np.int32)
    e = np.empty(scratch_size(maps.shape, cfg), np.int32)
    out = np.empty(maps.shape, np.float32)
    edt_kernel(cfg)(maps.view(np.uint8).reshape(-1), g.reshape(-1), e, out.reshape(-1), *maps.shape)
    for i in (0, 1, 2, 4):
        np.testing.assert_allclose(out[i], ref.obstacle_distance(maps[i]), rtol=1e-6, atol=1e-6)
    assert np.isinf(out[3]).all()
    assert distance_config((1, 224, 224)).serial and not distance_config((2, 224, 224)).serial


def test_obstacle_distance_on_generated_maps():
    for env in ("forest", "mazes", "single_bugtrap"):
        free = generate_maps(env, 1, seed=4)[0]
        np.testing.assert_allclose(tkheur.obstacle_distance(free), ref.obstacle_distance(free), rtol=1e-6, atol=1e-5)


def test_goal_distance(rng):
    got = tkheur.goal_distance((3, 9, 11), np.array([[0, 0], [8, 10], [4, 5]]))
    rr, cc = np.indices((9, 11))
    for i, (r, c) in enumerate([(0, 0), (8, 10), (4, 5)]):
        np.testing.assert_allclose(got[i], np.hypot(rr - r, cc - c), rtol=1e-6)


def _check_ctg(got, free, goal, corner_cutting):
    want = ref.cost_to_go(free, goal, corner_cutting)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    fin = np.isfinite(want)
    np.testing.assert_allclose(got[fin], want[fin], atol=1e-3, rtol=0)


@pytest.mark.parametrize("corner_cutting", [True, False])
@pytest.mark.parametrize("density", [0.0, 0.2, 0.45])
def test_cost_to_go_equals_scipy_dijkstra(rng, density, corner_cutting):
    for _ in range(3):
        free = random_map(rng, 37, 53, density)
        goal = (int(rng.integers(37)), int(rng.integers(53)))
        free[goal] = True
        _check_ctg(tkheur.cost_to_go(free, goal, corner_cutting), free, goal, corner_cutting)


@pytest.mark.parametrize("env", ["mazes", "multiple_bugtraps", "gaps_and_forest", "shifting_gaps"])
def test_cost_to_go_on_trap_maps(env):
    """Maps whose shortest paths turn many times need many sweep rounds."""
    free = generate_maps(env, 1, seed=7)[0]
    goal = (0, 200) if env == "mazes" else (200, 200)
    _check_ctg(tkheur.cost_to_go(free, goal), free, goal, True)


def test_cost_to_go_spiral_needs_many_rounds():
    n = 41
    free = np.ones((n, n), bool)
    for k in range(2, n // 2, 4):  # concentric walls with alternating doors
        free[k, k : n - k] = False
        free[n - 1 - k, k : n - k] = False
        free[k : n - k, k] = False
        free[k : n - k, n - 1 - k] = False
        door = (k, n // 2) if (k // 4) % 2 == 0 else (n - 1 - k, n // 2)
        free[door] = True
    got, rounds = cost_to_go_batch(free[None], np.array([[n // 2, n // 2]]), return_rounds=True)
    assert rounds[0] > 2
    _check_ctg(got[0], free, (n // 2, n // 2), True)


def test_cost_to_go_batch_of_32(rng):
    maps = np.stack([random_map(rng, 48, 48, 0.25) for _ in range(32)])
    goals = rng.integers(0, 48, size=(32, 2))
    maps[np.arange(32), goals[:, 0], goals[:, 1]] = True
    maps[5, goals[5, 0], goals[5, 1]] = False  # one blocked goal: inf everywhere
    got = cost_to_go_batch(maps, goals)
    assert got.shape == (32, 48, 48)
    assert np.isinf(got[5]).all()
    for i in range(32):
        if i != 5:
            _check_ctg(got[i], maps[i], tuple(goals[i]), True)


def test_cost_to_go_unreachable_is_inf():
    free = np.ones((10, 10), bool)
    free[:, 5] = False
    ctg = tkheur.cost_to_go(free, (0, 9))
    assert np.isinf(ctg[:, :5]).all() and np.isfinite(ctg[:, 6:]).all() and np.isinf(ctg[:, 5]).all()


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_jacobi_equals_sweep(rng, corner_cutting):
    maps = np.stack([random_map(rng, 30, 25, 0.3) for _ in range(4)])
    goals = np.array([[0, 0], [29, 24], [15, 12], [3, 20]])
    maps[np.arange(4), goals[:, 0], goals[:, 1]] = True
    a = cost_to_go_batch(maps, goals, corner_cutting)
    b = cost_to_go_jacobi(maps, goals, corner_cutting)
    np.testing.assert_array_equal(np.isinf(a), np.isinf(b))
    np.testing.assert_allclose(a[np.isfinite(a)], b[np.isfinite(b)], atol=1e-3)


@pytest.mark.parametrize("steps", [0, 1, 3])
@pytest.mark.parametrize("corner_cutting", [True, False])
def test_td_sweep_equals_numpy(rng, steps, corner_cutting):
    free = random_map(rng, 12, 15, 0.3)
    goal = (6, 7)
    free[goal] = True
    h = rng.uniform(-5, 30, size=free.shape).astype(np.float32)
    got = tkheur.td_sweep(h, free, np.array([goal]), steps, corner_cutting)
    want = ref.td_sweep(h, free, goal, steps, corner_cutting)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], rtol=1e-5, atol=1e-4)


def test_td_sweep_fixed_point_is_cost_to_go(rng):
    free = random_map(rng, 20, 20, 0.2)
    free[10, 10] = True
    ctg = tkheur.cost_to_go(free, (10, 10))
    out = tkheur.td_sweep(ctg, free, np.array([(10, 10)]), 3)
    fin = np.isfinite(ctg)
    np.testing.assert_allclose(out[fin], ctg[fin], atol=1e-4)
