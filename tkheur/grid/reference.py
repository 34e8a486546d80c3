"""Plain-Python / numpy / scipy references for every kernel, used by the tests.

They are slow and simple on purpose: each mirrors one compiled kernel line for line where it can.
"""

import heapq
import math

import numpy as np

from kernels.common import COSTS, OFFSETS
from tkheur.grid.planning import SearchResult, path_cost
from tkheur.grid.planning import successors as _successors


def _close(closed: set, v, expanded: int, goal, max_expansions):
    """Close ``v``: (expansions so far, "found" at the goal, "capped" at ``max_expansions``, else None)."""
    closed.add(v)
    expanded += 1
    if v == tuple(goal):
        return expanded, "found"
    if max_expansions is not None and expanded >= max_expansions:
        return expanded, "capped"
    return expanded, None


def _improving(free, v, g: dict, h, reopen: bool, closed: set, corner_cutting: bool):
    """(u, new g, h(u)) for each successor of ``v`` whose cost-so-far improves, with a finite h,
    and (without ``reopen``) not closed: the vertices Algorithm 1 pushes."""
    for u, cost in _successors(free, v, corner_cutting):
        ng = g[v] + cost
        hu = float(h[u])
        if ng < g.get(u, math.inf) and hu < 1e30 and (reopen or u not in closed):
            yield u, ng, hu


def _walk_back(parent, start, goal, expanded, pushes) -> SearchResult:
    """The found path from the parents, start first, as a SearchResult."""
    path = [tuple(goal)]
    while path[-1] != tuple(start):
        path.append(parent[path[-1]])
    p = np.array(path[::-1], np.int64)
    return SearchResult(True, p, path_cost(p), expanded, pushes)


def search(free, start, goal, mode: str, h, reopen=True, corner_cutting=True, max_expansions=None) -> SearchResult:
    """Algorithm 1 with heapq; ``mode`` is "dijkstra", "astar" or "greedy"; ``h`` a (H, W) array."""
    free = np.asarray(free, bool)
    g = {tuple(start): 0.0}
    parent = {}
    closed = set()
    hs = float(h[start])
    heap = [(0.0 if mode == "dijkstra" else hs, 0, tuple(start))]
    pushes, expanded, found = 1, 0, False
    while heap:
        _, _, v = heapq.heappop(heap)
        if v in closed:
            continue
        expanded, stop = _close(closed, v, expanded, goal, max_expansions)
        if stop is not None:
            found = stop == "found"
            break
        for u, ng, hu in _improving(free, v, g, h, reopen, closed, corner_cutting):
            g[u], parent[u] = ng, v
            key = {"dijkstra": ng, "astar": ng + hu, "greedy": hu}[mode]
            heapq.heappush(heap, (key, pushes, u))
            pushes += 1
            closed.discard(u)
    if not found:
        return SearchResult(False, np.zeros((0, 2), np.int64), math.inf, expanded, pushes)
    return _walk_back(parent, start, goal, expanded, pushes)


def focal_search(free, start, goal, h, w, reopen=True, corner_cutting=True, max_expansions=None) -> SearchResult:
    """Focal search with heapq and lazy deletion, step for step as ``kernels.focal``.

    OPEN by f = g + octile, FOCAL (f <= w * f_min) by ``h``; an entry is live iff its vertex is open
    and the entry is the vertex's latest push. A vertex re-opened after its closing stays out of
    FOCAL and is expanded when it holds f_min.
    """
    free = np.asarray(free, bool)
    start, goal = tuple(start), tuple(goal)

    def octile(v):
        dr, dc = abs(float(v[0] - goal[0])), abs(float(v[1] - goal[1]))
        return max(dr, dc) + (math.sqrt(2.0) - 1.0) * min(dr, dc)

    g = {start: 0.0}
    parent = {}
    latest = {start: 0}
    closed, reopened = set(), set()
    open_f, pend, focal = [(octile(start), 0, start)], [], [(float(h[start]), 0, start)]
    pushes, expanded, found = 1, 0, False

    def live(entry):
        return entry[2] not in closed and latest[entry[2]] == entry[1]

    while True:
        while open_f and not live(open_f[0]):
            heapq.heappop(open_f)
        if not open_f:
            break
        bound = w * open_f[0][0]
        v = None
        if open_f[0][2] in reopened:
            v = heapq.heappop(open_f)[2]
        while v is None and pend and pend[0][0] <= bound:
            e = heapq.heappop(pend)
            if live(e):
                heapq.heappush(focal, (float(h[e[2]]), e[1], e[2]))
        while v is None and focal:
            e = heapq.heappop(focal)
            if live(e):
                v = e[2]
                break
        if v is None:
            break
        reopened.discard(v)
        expanded, stop = _close(closed, v, expanded, goal, max_expansions)
        if stop is not None:
            found = stop == "found"
            break
        for u, ng, hu in _improving(free, v, g, h, reopen, closed, corner_cutting):
            g[u], parent[u], latest[u] = ng, v, pushes
            f = ng + octile(u)
            heapq.heappush(open_f, (f, pushes, u))
            if u in closed or u in reopened:
                closed.discard(u)
                reopened.add(u)
            elif f <= bound:
                heapq.heappush(focal, (hu, pushes, u))
            else:
                heapq.heappush(pend, (f, pushes, u))
            pushes += 1
    if not found:
        return SearchResult(False, np.zeros((0, 2), np.int64), math.inf, expanded, pushes)
    return _walk_back(parent, start, goal, expanded, pushes)


def grid_graph(free, corner_cutting=True):
    """The protocol's 8-connected grid as a scipy CSR matrix over flattened cells."""
    from scipy.sparse import csr_matrix

    free = np.asarray(free, bool)
    H, W = free.shape
    idx = np.arange(H * W).reshape(H, W)
    rows, cols, vals = [], [], []
    for (dr, dc), cost in zip(OFFSETS, COSTS):
        r0, r1 = max(0, -dr), H - max(0, dr)
        c0, c1 = max(0, -dc), W - max(0, dc)
        a = free[r0:r1, c0:c1]
        b = free[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        ok = a & b
        if not corner_cutting and dr != 0 and dc != 0:
            ok &= free[r0 + dr : r1 + dr, c0:c1] & free[r0:r1, c0 + dc : c1 + dc]
        rows.append(idx[r0:r1, c0:c1][ok])
        cols.append(idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc][ok])
        vals.append(np.full(int(ok.sum()), cost))
    n = H * W
    return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))


def cost_to_go(free, goal, corner_cutting=True) -> np.ndarray:
    """scipy Dijkstra from the goal over :func:`grid_graph`: float64 (H, W), inf where unreachable."""
    from scipy.sparse.csgraph import dijkstra

    free = np.asarray(free, bool)
    H, W = free.shape
    if not free[goal]:
        return np.full((H, W), np.inf)
    d = dijkstra(grid_graph(free, corner_cutting), directed=True, indices=goal[0] * W + goal[1])
    d = d.reshape(H, W)
    d[~free] = np.inf
    return d


def obstacle_distance(free) -> np.ndarray:
    """scipy's exact EDT of the free cells: distance of each cell to the nearest obstacle."""
    from scipy.ndimage import distance_transform_edt

    return distance_transform_edt(np.asarray(free, bool))


def _td_start(h, free, goal):
    """The TD sweeps' starting field: ``h`` as float64, inf on blocked cells, 0 at a free goal."""
    cur = np.array(h, np.float64)
    cur[~free] = np.inf
    cur[goal] = 0.0 if free[goal] else np.inf
    return cur


def _bellman(free, cur, r, c, corner_cutting) -> float:
    """Eq. 5 at cell (r, c): the min over valid successors of edge cost + ``cur`` (inf with none)."""
    return min((cost + cur[u] for u, cost in _successors(free, (r, c), corner_cutting)), default=np.inf)


def td_sweep(h, free, goal, steps, corner_cutting=True) -> np.ndarray:
    """numpy loop version of ``tkheur.grid.fields.td_sweep`` for one map."""
    free = np.asarray(free, bool)
    H, W = free.shape
    cur = _td_start(h, free, goal)
    for _ in range(steps):
        nxt = np.full((H, W), np.inf)
        for r in range(H):
            for c in range(W):
                if not free[r, c]:
                    continue
                nxt[r, c] = 0.0 if (r, c) == tuple(goal) else _bellman(free, cur, r, c, corner_cutting)
        cur = nxt
    return cur


def td_gauss_seidel(h, free, goal, passes, corner_cutting=True) -> np.ndarray:
    """Loop version of ``td_sweep(..., kind="gauss-seidel")`` for one map: in place, pass p in
    raster order p % 4 (rows down/up, columns right/left)."""
    free = np.asarray(free, bool)
    H, W = free.shape
    cur = _td_start(h, free, goal)
    for p in range(passes):
        rows = range(H) if p % 4 < 2 else range(H - 1, -1, -1)
        for r in rows:
            for c in range(W) if p % 2 == 0 else range(W - 1, -1, -1):
                if not free[r, c] or (r, c) == tuple(goal):
                    continue
                cur[r, c] = _bellman(free, cur, r, c, corner_cutting)
    return cur
