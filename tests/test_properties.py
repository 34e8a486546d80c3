"""Property tests on random grids up to 64x64, any density, any start and goal.

Run more examples locally with ``pytest --hypothesis-profile thorough``.
"""

import math

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import tkheur
from tkheur.grid import reference as ref
from tkheur.grid.planning import PLANNERS as PLANNERS_BY_NAME
from tkheur.grid.planning import heuristic_map, run_search

PLANNERS = [
    ("astar", "euclid"),
    ("astar", "octile"),
    ("dijkstra", "zero"),
    ("greedy", "euclid"),
    ("greedy", "optimal"),
    ("greedy", "octile"),
]


@st.composite
def grids(draw, max_side=64):
    h = draw(st.integers(1, max_side))
    w = draw(st.integers(1, max_side))
    density = draw(st.floats(0.0, 0.9))
    seed = draw(st.integers(0, 2**32 - 1))
    free = np.random.default_rng(seed).random((h, w)) >= density
    s = (draw(st.integers(0, h - 1)), draw(st.integers(0, w - 1)))
    g = (draw(st.integers(0, h - 1)), draw(st.integers(0, w - 1)))
    free[s] = True
    free[g] = True
    return free, s, g


SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])


@settings(**SETTINGS)
@given(grids(), st.booleans())
def test_planners_agree_with_cost_to_go(case, corner_cutting):
    free, s, g = case
    ctg = tkheur.cost_to_go(free, g, corner_cutting)
    reachable = math.isfinite(float(ctg[s]))
    for planner, h in PLANNERS:
        res = tkheur.plan(free, s, g, planner, h, corner_cutting=corner_cutting)
        assert res.found == reachable
        if not res.found:
            assert math.isinf(res.cost) and len(res.path) == 0
            if planner == "greedy":
                assert res.expanded == 0  # plan() answers unreachable re-opening searches from components
            continue
        assert tkheur.is_valid_path(free, res.path, s, g, corner_cutting)
        assert res.expanded >= len(res.path)
        assert abs(res.cost - tkheur.path_cost(res.path)) < 1e-9
        if planner in ("astar", "dijkstra"):
            assert abs(res.cost - float(ctg[s])) < 1e-3
        else:
            assert res.cost >= float(ctg[s]) - 1e-3


@settings(**SETTINGS)
@given(grids(max_side=24), st.sampled_from(PLANNERS), st.booleans(), st.booleans())
def test_compiled_search_equals_reference(case, ph, reopen, corner_cutting):
    free, s, g = case
    planner, hname = ph
    h = heuristic_map(free, g, hname, corner_cutting)
    got = run_search(
        free, s, g, PLANNERS_BY_NAME[planner], h, reopen=reopen, corner_cutting=corner_cutting
    )  # the kernel itself
    want = ref.search(free, s, g, planner, h, reopen, corner_cutting)
    assert (got.found, got.expanded, got.evaluated) == (want.found, want.expanded, want.evaluated)
    np.testing.assert_array_equal(got.path, want.path)


@settings(**SETTINGS)
@given(grids(), st.booleans())
def test_kernels_equal_references(case, corner_cutting):
    free, s, g = case
    want = ref.cost_to_go(free, g, corner_cutting)
    got = tkheur.cost_to_go(free, g, corner_cutting)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    fin = np.isfinite(want)
    np.testing.assert_allclose(got[fin], want[fin], atol=1e-3)
    if not free.all():
        np.testing.assert_allclose(tkheur.obstacle_distance(free), ref.obstacle_distance(free), rtol=1e-6, atol=1e-6)


@settings(**SETTINGS)
@given(grids(max_side=16), st.integers(0, 3), st.booleans(), st.integers(0, 2**32 - 1))
def test_td_sweep_equals_reference(case, steps, corner_cutting, seed):
    free, s, g = case
    h = np.random.default_rng(seed).uniform(-10, 50, free.shape).astype(np.float32)
    got = tkheur.td_sweep(h, free, np.array([g]), steps, corner_cutting)
    want = ref.td_sweep(h, free, g, steps, corner_cutting)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], rtol=1e-5, atol=1e-4)


@settings(**SETTINGS)
@given(grids(), st.sampled_from(PLANNERS))
def test_no_corner_cutting_never_cuts_a_corner(case, ph):
    free, s, g = case
    planner, h = ph
    res = tkheur.plan(free, s, g, planner, h, corner_cutting=False)
    assume(res.found)
    p = res.path
    d = np.diff(p, axis=0)
    diag = (d[:, 0] != 0) & (d[:, 1] != 0)
    a, dd = p[:-1][diag], d[diag]
    assert free[a[:, 0] + dd[:, 0], a[:, 1]].all() and free[a[:, 0], a[:, 1] + dd[:, 1]].all()
