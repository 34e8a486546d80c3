"""python -m eval.reexpansions: distinct closed vertices against an independent Algorithm 1."""

import heapq
import math

import numpy as np
import pytest

from eval.reexpansions import Reexpansions, count_reexpansions, distinct_vertices, format_report
from kernels.common import COSTS, OFFSETS
from tests.helpers import run_module
from tkheur.evaluation.protocol import METHODS
from tkheur.grid.generators import generate_maps
from tkheur.grid.maps import default_query
from tkheur.grid.planning import euclid_heuristic
from tkheur.learning.heuristic import Timing


def _run(args, cwd):
    return run_module("eval.reexpansions", args, cwd, RERUN=None, timeout=600)


def greedy_closings(free, start, goal, h):
    """Greedy Algorithm 1 (re-opening, ties by push order, corner cutting) written out here: the
    number of closings and the set of vertices ever closed."""
    H, W = free.shape
    g, closed, ever = {start: 0.0}, set(), set()
    heap, pushes, closings = [(h[start], 0, start)], 1, 0
    while heap:
        _, _, v = heapq.heappop(heap)
        if v in closed:
            continue
        closed.add(v)
        ever.add(v)
        closings += 1
        if v == goal:
            break
        for (dr, dc), cost in zip(OFFSETS, COSTS):  # the kernels' neighbour order: it breaks ties in push order
            u = (v[0] + dr, v[1] + dc)
            if not (0 <= u[0] < H and 0 <= u[1] < W) or not free[u]:
                continue
            ng = g[v] + cost
            if ng < g.get(u, math.inf):
                g[u] = ng
                heapq.heappush(heap, (h[u], pushes, u))
                pushes += 1
                closed.discard(u)
    return closings, ever


def test_distinct_vertices_counts_cells_once():
    order = np.array([[0, 0], [0, 1], [0, 0], [5, 3], [0, 1], [3, 5]])
    assert distinct_vertices(order) == 4  # (5, 3) and (3, 5) are different cells
    assert distinct_vertices(np.zeros((0, 2), int)) == 0


def test_counts_match_an_independent_search():
    """The Euclidean heuristic on trap maps re-expands; every map's closings and distinct vertices
    agree with the search written out in this test."""
    env = "single_bugtrap"
    maps = generate_maps(env, 3, seed=4)
    names = [f"m{i}" for i in range(len(maps))]
    fixed = {}

    def provider(free, start, goal):
        h = euclid_heuristic(free.shape, goal)
        fixed[id(free)] = h
        return h, Timing(0.0, 0.0)

    rows = count_reexpansions(env, maps, names, METHODS["learned-greedy"], {"learned": provider}, progress=False)
    assert [r.map for r in rows] == names
    reexpanded = 0
    for free, row in zip(maps, rows):
        s, g = default_query(env, free.shape)
        closings, ever = greedy_closings(free, s, g, fixed[id(free)])
        assert row.found
        assert (row.expanded, row.distinct) == (closings, len(ever))
        reexpanded += row.expanded > row.distinct
    assert reexpanded >= 1  # the check saw re-expansions, not only searches that close each cell once


def test_report_figures():
    rows = [
        Reexpansions("a", True, 100, 10, 100),
        Reexpansions("b", True, 20, 20, 20),
        Reexpansions("c", False, 50, 30, 40),
    ]
    text = format_report(rows, top=1)
    lines = text.splitlines()
    assert lines[2] == "| a | 100 | 10 | 90.0% |"
    assert len([ln for ln in lines if ln.startswith("| ") and ln[2] in "abc"]) == 1
    total, distinct = 170, 60
    assert f"mean search cost {total / 3:,.1f}, mean distinct vertices {distinct / 3:,.1f}" in text
    assert f"re-expansions are {100 * (1 - distinct / total):.1f}% of all closings" in text
    assert f"hold {100 * 100 / total:.1f}% of them" in text
    assert "not found (capped by --max-expansions): c" in text
    assert "(at least)" in format_report(rows, top=3)  # c traced 40 of its 50 closings


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--env", "nowhere"], "--env: unknown environment 'nowhere'"),
        (["--env", "forest", "--method", "fast"], "--method: unknown method 'fast'"),
        (["--env", "forest", "--top", "0"], "--top: must be >= 1, got 0"),
        (["--env", "forest", "--model", "no/such.pt", "--method", "learned-greedy"], "--model: "),
    ],
)
def test_bad_input_one_line(tmp_path, argv, needle):
    p = _run(argv, tmp_path)
    assert p.returncode == 2, p.stderr
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in p.stderr, p.stderr


def test_runs_on_generated_maps(tmp_path):
    """The command end to end, without a dataset: euclid-greedy on 2 generated maps."""
    p = _run(["--env", "single_bugtrap", "--method", "euclid-greedy", "--generated", "2", "--quiet"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert "| map | search cost | distinct vertices | re-expansions |" in p.stdout
    assert "2 maps: mean search cost" in p.stdout
