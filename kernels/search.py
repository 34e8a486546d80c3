"""The search of Algorithm 1 of the paper, compiled: a binary-heap best-first search on the grid.

One kernel serves dijkstra (score g), astar (g + h) and greedy (h). The heap is an implicit binary
heap over three parallel arrays (score, push order, vertex); ties in score pop the earliest push.
Stale entries stay in the heap and are skipped when popped closed (lazy deletion), exactly as
Algorithm 1 reads.

Statistics written to ``stats`` (int64): [found, expanded, evaluated, path_len, heap_overflow, capped].
"""
import functools

import taichi as ti

from kernels.common import BIG, COSTS, OFFSETS, GridConfig

STAT_FOUND, STAT_EXPANDED, STAT_EVALUATED, STAT_PATH_LEN, STAT_OVERFLOW, STAT_CAPPED = range(6)
MODE_DIJKSTRA, MODE_ASTAR, MODE_GREEDY = 0, 1, 2


@functools.lru_cache(maxsize=None)
def search_kernel(cfg: GridConfig):
    """Return search(free, h, query, params, g, parent, closed, heap_key, heap_ord, heap_v, path, stats).

    free u8 (H,W); h f64 (H,W) (inf = dead cell, never pushed); query i32 (4,) = start r, c, goal r, c;
    params i64 (3,) = mode, reopen, max_expansions (<= 0: no cap). Work arrays: g f64 (H*W),
    parent i32 (H*W), closed u8 (H*W), heap_key f64 (cap), heap_ord i32 (cap), heap_v i32 (cap).
    Outputs: path i32 (H*W, 2) goal-first, stats i64 (6,).
    """
    corner_cutting = cfg.corner_cutting

    @ti.kernel
    def search(
        free: ti.types.ndarray(dtype=ti.u8, ndim=2),
        h: ti.types.ndarray(dtype=ti.f64, ndim=2),
        query: ti.types.ndarray(dtype=ti.i32, ndim=1),
        params: ti.types.ndarray(dtype=ti.i64, ndim=1),
        g: ti.types.ndarray(dtype=ti.f64, ndim=1),
        parent: ti.types.ndarray(dtype=ti.i32, ndim=1),
        closed: ti.types.ndarray(dtype=ti.u8, ndim=1),
        heap_key: ti.types.ndarray(dtype=ti.f64, ndim=1),
        heap_ord: ti.types.ndarray(dtype=ti.i32, ndim=1),
        heap_v: ti.types.ndarray(dtype=ti.i32, ndim=1),
        path: ti.types.ndarray(dtype=ti.i32, ndim=2),
        stats: ti.types.ndarray(dtype=ti.i64, ndim=1),
    ):
        H, W = free.shape[0], free.shape[1]
        for i in range(H * W):  # parallel reset of the work arrays
            g[i] = BIG
            parent[i] = -1
            closed[i] = ti.u8(0)
        for _ in range(1):  # the search itself, serial
            cap = heap_key.shape[0]
            mode, reopen, max_exp = params[0], params[1], params[2]
            sr, sc, gr, gc = query[0], query[1], query[2], query[3]
            start = sr * W + sc
            goal = gr * W + gc
            size = 0
            pushes = 0
            expanded = ti.i64(0)
            found = 0
            overflow = 0
            capped = 0
            g[start] = 0.0
            key0 = h[sr, sc]
            if mode == MODE_DIJKSTRA:
                key0 = 0.0
            heap_key[0] = key0
            heap_ord[0] = 0
            heap_v[0] = start
            size = 1
            pushes = 1
            while size > 0:
                # ---- pop the root
                v = heap_v[0]
                size -= 1
                if size > 0:
                    # move the last entry to the root and sift it down
                    k_key, k_ord, k_v = heap_key[size], heap_ord[size], heap_v[size]
                    i = 0
                    while True:
                        child = 2 * i + 1
                        if child >= size:
                            break
                        if child + 1 < size:
                            if heap_key[child + 1] < heap_key[child] or (
                                heap_key[child + 1] == heap_key[child] and heap_ord[child + 1] < heap_ord[child]
                            ):
                                child += 1
                        if heap_key[child] < k_key or (heap_key[child] == k_key and heap_ord[child] < k_ord):
                            heap_key[i], heap_ord[i], heap_v[i] = heap_key[child], heap_ord[child], heap_v[child]
                            i = child
                        else:
                            break
                    heap_key[i], heap_ord[i], heap_v[i] = k_key, k_ord, k_v
                if closed[v] != 0:
                    continue
                closed[v] = ti.u8(1)
                expanded += 1
                if v == goal:
                    found = 1
                    break
                if max_exp > 0 and expanded >= max_exp:
                    capped = 1
                    break
                r = v // W
                c = v - r * W
                gv = g[v]
                for n in ti.static(range(8)):
                    dr, dc = ti.static(OFFSETS[n][0], OFFSETS[n][1])
                    nr, nc = r + dr, c + dc
                    valid = 0
                    if 0 <= nr < H and 0 <= nc < W:
                        if free[nr, nc] != 0:
                            valid = 1
                            if ti.static(not corner_cutting and dr != 0 and dc != 0):
                                if free[r + dr, c] == 0 or free[r, c + dc] == 0:
                                    valid = 0
                    if valid == 1:
                        u = nr * W + nc
                        ng = gv + ti.f64(ti.static(COSTS[n]))
                        hu = h[nr, nc]
                        if ng < g[u] and hu < BIG and (reopen != 0 or closed[u] == 0) and overflow == 0:
                            g[u] = ng
                            parent[u] = v
                            key = hu
                            if mode == MODE_DIJKSTRA:
                                key = ng
                            elif mode == MODE_ASTAR:
                                key = ng + hu
                            if size >= cap:
                                overflow = 1
                            else:
                                # push and sift up
                                j = size
                                size += 1
                                while j > 0:
                                    p = (j - 1) // 2
                                    if key < heap_key[p] or (key == heap_key[p] and pushes < heap_ord[p]):
                                        heap_key[j], heap_ord[j], heap_v[j] = heap_key[p], heap_ord[p], heap_v[p]
                                        j = p
                                    else:
                                        break
                                heap_key[j], heap_ord[j], heap_v[j] = key, pushes, u
                                pushes += 1
                                closed[u] = ti.u8(0)
                if overflow != 0:
                    break
            n_path = 0
            if found == 1:
                x = goal
                while x >= 0:
                    xr = x // W
                    path[n_path, 0] = xr
                    path[n_path, 1] = x - xr * W
                    n_path += 1
                    x = parent[x]
            stats[0] = found
            stats[1] = expanded
            stats[2] = pushes
            stats[3] = n_path
            stats[4] = overflow
            stats[5] = capped

    return search
