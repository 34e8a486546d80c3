"""The compiled search (Algorithm 1) against the Python reference, and the protocol's guarantees."""

import math
import time

import numpy as np
import pytest

import tkheur
from tests.conftest import random_map
from tkheur.grid import reference as ref
from tkheur.grid.generators import generate_maps
from tkheur.grid.planning import PLANNERS, heuristic_map, is_valid_path, run_search

CASES = [
    ("greedy", "euclid"),
    ("greedy", "octile"),
    ("greedy", "optimal"),
    ("greedy", "noise"),
    ("astar", "euclid"),
    ("astar", "octile"),
    ("astar", "noise"),
    ("dijkstra", "zero"),
]


def _heuristic(rng, free, goal, name, cc):
    if name == "noise":  # a learned-like heuristic: noisy, with ties, negative values and dead cells
        h = np.round(rng.normal(0, 3, free.shape) + heuristic_map(free, goal, "euclid")) / 2
        h[rng.random(free.shape) < 0.03] = np.inf
        return h
    return heuristic_map(free, goal, name, cc)


@pytest.mark.parametrize("planner,hname", CASES)
@pytest.mark.parametrize("reopen", [True, False])
@pytest.mark.parametrize("corner_cutting", [True, False])
def test_compiled_equals_reference(rng, planner, hname, reopen, corner_cutting):
    for trial in range(6):
        h_, w_ = int(rng.integers(2, 24)), int(rng.integers(2, 24))
        free = random_map(rng, h_, w_, float(rng.uniform(0, 0.45)))
        s = (int(rng.integers(h_)), int(rng.integers(w_)))
        g = (int(rng.integers(h_)), int(rng.integers(w_)))
        free[s] = free[g] = True
        h = _heuristic(rng, free, g, hname, corner_cutting)
        got = run_search(
            free, s, g, PLANNERS[planner], h, reopen=reopen, corner_cutting=corner_cutting
        )  # the kernel itself
        want = ref.search(free, s, g, planner, h, reopen, corner_cutting)
        assert (got.found, got.expanded, got.evaluated) == (want.found, want.expanded, want.evaluated)
        np.testing.assert_array_equal(got.path, want.path)
        assert got.cost == pytest.approx(want.cost) if want.found else math.isinf(got.cost)


def test_compiled_equals_reference_on_generated_maps():
    for env in ("forest", "single_bugtrap"):
        free = generate_maps(env, 1, seed=2)[0]
        for planner, hname in [("greedy", "euclid"), ("astar", "euclid"), ("greedy", "optimal")]:
            h = heuristic_map(free, (200, 200), hname)
            got = tkheur.plan(free, (0, 0), (200, 200), planner, h)
            want = ref.search(free, (0, 0), (200, 200), planner, h)
            assert (got.expanded, got.evaluated) == (want.expanded, want.evaluated)
            np.testing.assert_array_equal(got.path, want.path)


def test_ties_pop_earliest_push_first():
    # One row, start in the middle, constant heuristic: FIFO pops W (0,1) before E (0,3), then (0,0),
    # then the goal (0,4): 5 expansions. A LIFO queue would expand only 3.
    free = np.ones((1, 5), bool)
    res = tkheur.plan(free, (0, 2), (0, 4), "greedy", np.zeros((1, 5)))
    assert res.expanded == 5 and res.evaluated == 5


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_optimal_planners_match_cost_to_go_and_paths_are_valid(rng, corner_cutting):
    for env in ("forest", "bugtrap_forest", "gaps_and_forest"):
        for free in generate_maps(env, 2, seed=11):
            s, g = (0, 0), (200, 200)
            if not (free[s] and free[g]):
                continue
            ctg = tkheur.cost_to_go(free, g, corner_cutting)
            for planner, h in [
                ("astar", "euclid"),
                ("astar", "octile"),
                ("dijkstra", "zero"),
                ("greedy", "euclid"),
                ("greedy", "optimal"),
            ]:
                res = tkheur.plan(free, s, g, planner, h, corner_cutting=corner_cutting)
                assert res.found == np.isfinite(ctg[s])
                if not res.found:
                    continue
                assert is_valid_path(free, res.path, s, g, corner_cutting)
                assert res.expanded >= len(res.path)
                if planner != "greedy":
                    assert res.cost == pytest.approx(float(ctg[s]), abs=1e-3)
                else:
                    assert res.cost >= float(ctg[s]) - 1e-3


def test_max_expansions_reports_failure():
    free = np.ones((50, 50), bool)
    res = tkheur.plan(free, (0, 0), (49, 49), "dijkstra", max_expansions=100)
    assert not res.found and res.expanded == 100 and math.isinf(res.cost) and res.path.shape == (0, 2)
    res = tkheur.plan(free, (0, 0), (49, 49), "greedy", "euclid", max_expansions=50)
    assert res.found and res.expanded == 50  # the goal closes exactly at the cap: found


def test_unreachable_goal_terminates_not_found():
    free = np.ones((300, 300), bool)
    free[:, 150] = False
    t = time.perf_counter()
    for planner, reopen in [("dijkstra", True), ("greedy", False)]:
        res = tkheur.plan(free, (0, 0), (299, 299), planner, "euclid", reopen=reopen)
        assert not res.found and res.expanded == 300 * 150  # every reachable cell once
    res = run_search(
        free, (0, 0), (299, 299), PLANNERS["greedy"], "euclid", reopen=True
    )  # re-opening: many re-expansions
    assert not res.found and res.expanded > 300 * 150
    res = tkheur.plan(free, (0, 0), (299, 299), "greedy", "euclid")  # plan() sees the goal is cut off
    assert not res.found and res.expanded == 0 and res.evaluated == 0
    assert time.perf_counter() - t < 60


def test_inf_heuristic_marks_dead_cells():
    free = np.ones((3, 5), bool)
    h = heuristic_map(free, (0, 4), "euclid")
    h[0, 3] = h[1, 3] = np.inf  # the column before the goal is dead except (2, 3)
    res = tkheur.plan(free, (0, 0), (0, 4), "greedy", h)
    assert res.found and (2, 3) in map(tuple, res.path)
    h[2, 3] = np.inf
    assert not tkheur.plan(free, (0, 0), (0, 4), "greedy", h).found


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(start=(-1, 0)), "start.*outside"),
        (dict(goal=(3, 9)), "goal.*outside"),
        (dict(start=(1, 1)), "start.*obstacle"),
        (dict(start=(0.0, 0)), "start.*integers"),
        (dict(start=(0,)), "start.*pair"),
        (dict(heuristic=np.zeros((3, 3))), "heuristic.*shape"),
        (dict(heuristic=np.full((4, 4), np.nan)), "heuristic.*NaN"),
        (dict(heuristic="manhattan"), "heuristic.*unknown"),
        (dict(heuristic=np.array([["a"] * 4] * 4)), "heuristic.*dtype"),
        (dict(planner="bfs"), "planner.*unknown"),
        (dict(max_expansions=0), "max_expansions"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, match):
    free = np.ones((4, 4), bool)
    free[1, 1] = False
    args = dict(free=free, start=(0, 0), goal=(3, 3), planner="greedy", heuristic="euclid")
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        tkheur.plan(**args)


def test_bad_maps_raise_value_error():
    with pytest.raises(ValueError, match="2D"):
        tkheur.plan(np.ones((2, 3, 3), bool), (0, 0), (1, 1))
    with pytest.raises(ValueError, match="goal"):
        tkheur.cost_to_go(np.ones((3, 3), bool), (3, 0))


@pytest.mark.parametrize("hname", ["euclid", "octile", "zero"])
@pytest.mark.parametrize("planner", ["greedy", "astar"])
def test_in_kernel_heuristics_equal_arrays(rng, hname, planner):
    """Named heuristics are computed inside the kernel; they must act exactly like their arrays."""
    for env in ("forest", "mazes"):
        free = generate_maps(env, 1, seed=3)[0]
        s, g = ((200, 0), (0, 200)) if env == "mazes" else ((0, 0), (200, 200))
        a = tkheur.plan(free, s, g, planner, hname)
        b = tkheur.plan(free, s, g, planner, heuristic_map(free, g, hname))
        assert (a.expanded, a.evaluated) == (b.expanded, b.evaluated)
        np.testing.assert_array_equal(a.path, b.path)


def test_refine_heuristic_is_k_sweeps_of_eq5_and_converges_to_the_cost_to_go(rng):
    from tkheur.grid import reference as ref
    from tkheur.grid.planning import refine_heuristic

    free = rng.random((30, 30)) > 0.25
    free[0, 0] = free[29, 29] = True
    g = (29, 29)
    h0 = rng.uniform(0, 40, free.shape)
    for k in (0, 1, 5):
        want = ref.td_sweep(h0, free, g, k)
        got = refine_heuristic(h0, free, g, k, kind="jacobi")
        fin = np.isfinite(want)
        np.testing.assert_array_equal(np.isfinite(got), fin)
        np.testing.assert_allclose(got[fin], want[fin], rtol=1e-5, atol=1e-4)  # float32 sweeps
    exact = ref.cost_to_go(free, g)
    got = refine_heuristic("euclid", free, g, 900, kind="jacobi")  # more sweeps than any shortest path has edges
    reach = np.isfinite(exact)
    np.testing.assert_allclose(got[reach], exact[reach], rtol=1e-5, atol=1e-3)
    with pytest.raises(ValueError, match="sweeps"):
        refine_heuristic(h0, free, g, -1)


@pytest.mark.parametrize("reopen", [True, False])
@pytest.mark.parametrize("corner_cutting", [True, False])
def test_focal_kernel_equals_reference(rng, reopen, corner_cutting):
    """The compiled focal search against the heapq one, step for step, on random maps and a noisy
    learned-like heuristic (ties, negative values, dead cells)."""
    for trial in range(8):
        h_, w_ = int(rng.integers(2, 24)), int(rng.integers(2, 24))
        free = random_map(rng, h_, w_, float(rng.uniform(0, 0.45)))
        s = (int(rng.integers(h_)), int(rng.integers(w_)))
        g = (int(rng.integers(h_)), int(rng.integers(w_)))
        free[s] = free[g] = True
        h = _heuristic(rng, free, g, "noise", corner_cutting)
        h[s] = h[g] = 0.0
        for w in (1.0, 1.1, 2.0):
            got = run_search(free, s, g, PLANNERS["focal"], h, reopen=reopen, corner_cutting=corner_cutting, w=w)
            want = ref.focal_search(free, s, g, h, w, reopen, corner_cutting)
            assert (got.found, got.expanded, got.evaluated) == (want.found, want.expanded, want.evaluated)
            np.testing.assert_array_equal(got.path, want.path)


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_focal_paths_cost_at_most_w_times_optimal(rng, corner_cutting):
    """The bound: with re-opening, focal search's path costs at most w x the scipy Dijkstra optimum,
    whatever the heuristic that orders FOCAL (here an adversarial one: the cost-to-go plus large noise,
    so FOCAL's order is nearly random). w = 1 must give optimal paths."""
    worst = {}
    for env in ("forest", "single_bugtrap", "mazes"):
        for free in generate_maps(env, 2, seed=5, size=64):
            s, g = ((63, 0), (0, 63)) if env == "mazes" else ((0, 0), (63, 63))
            opt = ref.cost_to_go(free, g, corner_cutting)[s]
            if not (free[s] and np.isfinite(opt)):
                continue
            h = np.where(
                np.isfinite(ref.cost_to_go(free, g, corner_cutting)), ref.cost_to_go(free, g, corner_cutting), 0.0
            )
            h = h + rng.normal(0, 20, h.shape)
            for w in (1.0, 1.05, 1.3, 2.0):
                res = tkheur.plan(free, s, g, "focal", h, corner_cutting=corner_cutting, w=w)
                assert res.found and is_valid_path(free, res.path, s, g, corner_cutting)
                assert res.cost <= w * opt + 1e-9, (env, w, res.cost, opt)
                worst[w] = max(worst.get(w, 0.0), res.cost / opt)
    assert worst[1.0] == pytest.approx(1.0)
    assert worst[2.0] > 1.0  # the bound is used: the noisy h leads FOCAL off the optimal path


@pytest.mark.parametrize("w", [0.9, 0, float("inf"), float("nan"), "1.1"])
def test_focal_bound_is_checked(w):
    with pytest.raises(ValueError, match="w: focal search needs"):
        tkheur.plan(np.ones((4, 4), bool), (0, 0), (3, 3), "focal", "octile", w=w)


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_gauss_seidel_refinement_equals_reference_and_reaches_the_cost_to_go(rng, corner_cutting):
    """In-place TD sweeps in the four raster orders, against the loop reference; from an
    overestimate they reach scipy's exact cost-to-go in a few passes, far fewer than Jacobi needs."""
    from tkheur.grid.planning import refine_heuristic

    free = rng.random((23, 31)) > 0.3
    g = (20, 5)
    free[g] = True
    h0 = rng.uniform(-5, 60, free.shape)
    for k in (1, 2, 3, 6):
        want = ref.td_gauss_seidel(h0, free, g, k, corner_cutting)
        got = refine_heuristic(h0, free, g, k, corner_cutting, kind="gauss-seidel")
        fin = np.isfinite(want)
        np.testing.assert_array_equal(np.isfinite(got), fin)
        np.testing.assert_allclose(got[fin], want[fin], rtol=1e-5, atol=1e-4)
    exact = ref.cost_to_go(free, g, corner_cutting)
    reach = np.isfinite(exact)
    high = np.where(reach, 1e4, 0.0)  # an overestimate everywhere but the goal
    gs = refine_heuristic(high, free, g, 12, corner_cutting, kind="gauss-seidel")
    np.testing.assert_allclose(gs[reach], exact[reach], rtol=1e-5, atol=1e-3)
    jac = refine_heuristic(high, free, g, 12, corner_cutting, kind="jacobi")
    assert np.abs(jac[reach] - exact[reach]).max() > 1.0  # 12 Jacobi sweeps carry values 12 cells only
    with pytest.raises(ValueError, match="kind"):
        refine_heuristic(h0, free, g, 1, kind="red-black")


@pytest.mark.parametrize("mode", ["greedy", 7, True, 2.0])
def test_run_search_names_a_bad_mode(mode):
    """run_search takes the MODE_* numbers; a name or another value is a one-line error, not a kernel failure."""
    from tkheur.grid.planning import run_search

    with pytest.raises(ValueError) as e:
        run_search(np.ones((4, 4), bool), (0, 0), (3, 3), mode, "octile")
    assert str(e.value).startswith("mode: expected one of 0 (dijkstra)") and repr(mode) in str(e.value)


def test_kept_buffers_give_every_query_the_result_of_a_fresh_search(rng):
    """One SearchBuffers for many queries on maps of one size, the modes mixed: each result equals the
    heapq reference, and an earlier result is not changed by a later query."""
    from tkheur.grid.planning import SearchBuffers

    buffers = SearchBuffers(20 * 20)
    kept = []
    for trial in range(24):
        free = random_map(rng, 20, 20, float(rng.uniform(0, 0.4)))
        s, g = (int(rng.integers(20)), int(rng.integers(20))), (int(rng.integers(20)), int(rng.integers(20)))
        free[s] = free[g] = True
        h = _heuristic(rng, free, g, "noise", True)
        planner = ("greedy", "astar", "focal", "dijkstra")[trial % 4]
        if planner == "focal":
            h[s] = h[g] = 0.0
            got = run_search(free, s, g, PLANNERS["focal"], h, w=1.5, buffers=buffers)
            want = ref.focal_search(free, s, g, h, 1.5)
        else:
            got = run_search(free, s, g, PLANNERS[planner], h, buffers=buffers)
            want = ref.search(free, s, g, planner, h, True, True)
        assert (got.found, got.expanded, got.evaluated) == (want.found, want.expanded, want.evaluated)
        np.testing.assert_array_equal(got.path, want.path)
        kept.append((got.path.copy(), got))
    for path, res in kept:
        np.testing.assert_array_equal(res.path, path)  # no result aliases the buffers
    with pytest.raises(ValueError, match="buffers: kept for maps of 400 cells, this map has 25"):
        run_search(np.ones((5, 5), bool), (0, 0), (4, 4), PLANNERS["greedy"], "euclid", buffers=buffers)


def test_a_work_array_of_older_queries_needs_no_clearing(rng):
    """The kernel clears nothing: a kept work array full of older queries' records (any values, with
    stamps below the next query's) gives each search the reference's result, in every mode."""
    from kernels.search_io import CELL_SIZE, CELL_STATE, IO_STAMP, MAX_STAMP, STAMP_SHIFT
    from tkheur.grid.planning import SearchBuffers

    buffers = SearchBuffers(16 * 18)
    for trial in range(16):
        free = random_map(rng, 16, 18, 0.3)
        s, g = (int(rng.integers(16)), int(rng.integers(18))), (int(rng.integers(16)), int(rng.integers(18)))
        free[s] = free[g] = True
        h = _heuristic(rng, free, g, "noise", True)
        h[s] = h[g] = 0.0
        if trial:  # garbage everywhere, then old stamps in every cell's state
            work = buffers.array
            work[:] = rng.integers(-(2**62), 2**62, len(work))
            cells = work[32 : 32 + CELL_SIZE * free.size].reshape(free.size, CELL_SIZE)
            old = rng.integers(0, buffers.stamp + 1, free.size) << STAMP_SHIFT
            cells[:, CELL_STATE] = old | (rng.integers(0, 3, free.size) << 32) | rng.integers(0, 2**32, free.size)
            assert work[IO_STAMP] != buffers.stamp + 1
        if trial == 9:  # the stamps run out: the array is cleared and they start again
            buffers.stamp = MAX_STAMP - 1
        planner = ("greedy", "astar", "focal", "dijkstra")[trial % 4]
        got = run_search(free, s, g, PLANNERS[planner], h, w=1.5, buffers=buffers)
        want = (
            ref.focal_search(free, s, g, h, 1.5)
            if planner == "focal"
            else ref.search(free, s, g, planner, h, True, True)
        )
        assert (got.found, got.expanded, got.evaluated) == (want.found, want.expanded, want.evaluated)
        np.testing.assert_array_equal(got.path, want.path)


def test_the_header_holds_each_input_where_its_name_says():
    """SearchIO.pack writes each input at its IO_* index, the bound as a float64's bits, and the
    layout's offsets, which tile the work array without overlap."""
    from kernels import search_io as io

    layout = io.WorkLayout.of(35, 1024, 3, 7)
    work = np.full(layout.size, -5, np.int64)
    io.SearchIO((1, 2), (3, 4), io.MODE_ASTAR, True, 99, io.H_OCTILE, 1024, (5, 7)).pack(work, layout, 12, 1.75)
    want = {
        io.IO_SR: 1, io.IO_SC: 2, io.IO_GR: 3, io.IO_GC: 4, io.IO_MODE: io.MODE_ASTAR, io.IO_REOPEN: 1,
        io.IO_MAX_EXP: 99, io.IO_HKIND: io.H_OCTILE, io.IO_CAP: 1024, io.IO_STAMP: 12, io.IO_TRACE: 7,
        io.IO_AT_CELLS: io.IO_SIZE, io.IO_AT_CUR: io.IO_SIZE + 2 * 35, io.IO_AT_PATH: io.IO_SIZE + 3 * 35,
        io.IO_AT_HEAP: io.IO_SIZE + 5 * 35, io.IO_AT_TRACE: io.IO_SIZE + 5 * 35 + 6 * 1024, io.IO_FOUND: 0,
        io.IO_EXPANDED: 0, io.IO_ROWS: 5, io.IO_COLS: 7,
    }  # fmt: skip
    for k, v in want.items():
        assert work[k] == v, k
    assert work[io.IO_W : io.IO_W + 1].view(np.float64)[0] == 1.75
    assert layout.size == io.IO_SIZE + 5 * 35 + 6 * 1024 + 7 and (work[io.IO_SIZE :] == -5).all()
