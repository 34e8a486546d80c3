"""rerun recordings: one layout for every recording.

Entity paths: ``world/...`` for the 2D scene (``world/map`` occupancy, ``world/heuristic[/learned|
/optimal]``, ``world/target``, ``world/mask``, ``world/path/<method>``, ``world/start``,
``world/goal``, ``world/expanded/<method>``, ``world/search/<method>`` for animations),
``train/...`` and ``eval/...`` for scalars. The 2D scene uses image coordinates: x = column,
y = row. Timelines: ``step`` (training), ``map`` (eval, one per evaluated map), ``search_step``
(animated searches, one range per animated map).

Nothing here draws inside an algorithm: callers pass arrays that the pipeline already produced.
"""

import numpy as np

FREE, OBSTACLE = 0, 1
OKABE_ITO = {  # a palette that stays distinct under the common colour-vision deficiencies
    "orange": (230, 159, 0),
    "sky blue": (86, 180, 233),
    "bluish green": (0, 158, 115),
    "yellow": (240, 228, 66),
    "blue": (0, 114, 178),
    "vermillion": (213, 94, 0),
    "reddish purple": (204, 121, 167),
    "grey": (153, 153, 153),
}
METHOD_COLORS = {
    # one colour per method, the same in every view and curve; learned variants get their own
    "optimal-greedy": OKABE_ITO["bluish green"],
    "euclid-greedy": OKABE_ITO["blue"],
    "euclid-greedy-noreopen": OKABE_ITO["sky blue"],
    "euclid-astar": OKABE_ITO["reddish purple"],
    "octile-astar": OKABE_ITO["yellow"],
    "dijkstra": OKABE_ITO["grey"],
    "learned-greedy": OKABE_ITO["vermillion"],
    "learned-sparse-greedy": OKABE_ITO["vermillion"],  # learned-greedy is the sparse model (Table 2)
    "learned-bd-greedy": OKABE_ITO["orange"],
    "learned-sparse-td-greedy": (120, 60, 160),  # dark violet: apart from reddish purple in lightness
    "learned-td-greedy": (0, 90, 60),  # dark green: the learned heuristic refined by TD sweeps
    "euclid-td-greedy": (0, 50, 110),  # dark blue: its euclid control
    "learned-wastar": (140, 50, 0),  # dark vermillion: weighted A* on the learned heuristic
    "learned-focal": (160, 100, 0),  # dark orange: focal search led by the learned heuristic
    "sail-greedy": (200, 40, 120),  # magenta: SaIL, the learned competitor
    "target": (110, 110, 110),
}


def _bounds(shape):
    """Visual bounds of a 2D view framed on a (H, W) map (image coordinates), or None."""
    import rerun.blueprint as rrb

    if shape is None:
        return None
    H, W = int(shape[0]), int(shape[1])
    return rrb.VisualBounds2D(x_range=[-0.5, W + 0.5], y_range=[-0.5, H + 0.5])


def view_2d(name: str, contents, bounds):
    """A 2D view of the ``world`` entities ``contents``, framed on ``bounds`` (the whole map)."""
    import rerun.blueprint as rrb

    return rrb.Spatial2DView(name=name, origin="world", visual_bounds=bounds, contents=contents)


def train_blueprint(shape=None):
    """Map, heuristic and target side by side above the training curves; 2D views framed on a
    (H, W) map when ``shape`` is given."""
    import rerun.blueprint as rrb

    vb = _bounds(shape)
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                view_2d("map and path", ["world/map", "world/path/**", "world/start", "world/goal"], vb),
                view_2d("predicted heuristic", ["world/heuristic", "world/obstacles", "world/path/**"], vb),
                view_2d("target and mask", ["world/target", "world/obstacles", "world/mask"], vb),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="loss", origin="train/loss"),
                rrb.TimeSeriesView(name="validation MAE (cells)", origin="train/val_mae"),
            ),
        ),
        collapse_panels=True,
    )


def log_annotation(rr) -> None:
    """The free/obstacle annotation contexts (once): ``world`` draws free cells white, and
    ``world/obstacles`` (the mask laid over heuristic views) leaves free cells transparent."""
    rr.log(
        "world",
        rr.AnnotationContext([(FREE, "free", (255, 255, 255)), (OBSTACLE, "obstacle", (40, 40, 40))]),
        static=True,
    )
    rr.log(
        "world/obstacles",
        rr.AnnotationContext([(FREE, "free", (0, 0, 0, 0)), (OBSTACLE, "obstacle", (40, 40, 40, 255))]),
        static=True,
    )


def log_map(rr, free: np.ndarray, path: str = "world/map") -> None:
    """The occupancy map as a segmentation image (classes from :func:`log_annotation`), and the same
    obstacles as ``world/obstacles``, drawn over the heuristic views so that their colour range shows
    only cost-to-go."""
    classes = np.where(free, FREE, OBSTACLE).astype(np.uint8)
    rr.log(path, rr.SegmentationImage(classes))
    if path == "world/map":
        rr.log("world/obstacles", rr.SegmentationImage(classes, opacity=1.0, draw_order=5.0))


def log_field(rr, path: str, values: np.ndarray, colormap: str = "viridis", value_range=None) -> None:
    """A cost-to-go or heuristic map as a colormapped depth image (inf and NaN shown as 0; obstacles
    are covered by ``world/obstacles``). ``value_range`` (lo, hi) fixes the colour scale, so that
    several fields share one.

    Stored as float16 (half the size; about 0.1-cell resolution at 200 cells), enough to look at.
    """
    v = np.where(np.isfinite(values), values, 0.0).astype(np.float16)
    rng = None if value_range is None else [float(value_range[0]), float(value_range[1])]
    rr.log(path, rr.DepthImage(v, colormap=colormap, meter=1.0, depth_range=rng, draw_order=0.0))


def log_path(rr, path: str, cells: np.ndarray, label: str, color) -> None:
    """A path of (row, col) cells as a line strip in image coordinates (x = col, y = row). Its label
    shows on hover only, so it covers no part of the map."""
    if len(cells) == 0:
        rr.log(path, rr.Clear(recursive=False))
        return
    xy = np.asarray(cells, np.float32)[:, ::-1] + 0.5
    rr.log(path, rr.LineStrips2D([xy], colors=[color], labels=[label], show_labels=False, radii=0.6, draw_order=10.0))


def log_endpoints(rr, start, goal) -> None:
    # labels on hover only: at a map's corner they would be cut by the view's edge
    rr.log(
        "world/start",
        rr.Points2D(
            [[start[1] + 0.5, start[0] + 0.5]], colors=[(0, 200, 0)], radii=2.5, labels=["start"], show_labels=False
        ),
    )
    rr.log(
        "world/goal",
        rr.Points2D(
            [[goal[1] + 0.5, goal[0] + 0.5]], colors=[(220, 0, 0)], radii=2.5, labels=["goal"], show_labels=False
        ),
    )


def map_axis(n_maps=None):
    """The x axis of the per-map curves: the ``map`` timeline from the first recorded map to the last,
    0 to ``n_maps - 1`` (0 to 1 for one map, so the range is never empty)."""
    import rerun.blueprint as rrb

    if n_maps is None:
        return None
    end = max(int(n_maps) - 1, 1)
    return rrb.TimeAxis(
        view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seq=0), end=rrb.TimeRangeBoundary.absolute(seq=end)
        )
    )


def eval_blueprint(shape=None, n_maps=None):
    """The map with every path, the heuristics, and the per-map search costs; 2D views framed on a
    (H, W) map when ``shape`` is given, the curves' axis on ``n_maps`` maps when it is."""
    import rerun.blueprint as rrb

    vb = _bounds(shape)
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                view_2d(
                    "map, paths, expanded",
                    ["world/map", "world/expanded/**", "world/path/**", "world/start", "world/goal"],
                    vb,
                ),
                view_2d("learned heuristic", ["world/heuristic/learned", "world/obstacles", "world/path/**"], vb),
                view_2d("optimal heuristic (BD)", ["world/heuristic/optimal", "world/obstacles", "world/path/**"], vb),
                view_2d("search, step by step", ["world/map", "world/search/**", "world/start", "world/goal"], vb),
            ),
            rrb.TimeSeriesView(name="search cost per map", origin="eval", axis_x=map_axis(n_maps)),
        ),
        collapse_panels=True,
    )


def shared_range(heuristics: dict, free: np.ndarray):
    """One colour scale (lo, hi) for every heuristic of a map: 0 to the largest finite value of the
    optimal field on free cells (or of any field when there is no optimal one)."""
    ref = heuristics.get("optimal")
    fields = [ref] if ref is not None else list(heuristics.values())
    hi = 0.0
    for h in fields:
        v = np.asarray(h, np.float64)[free]
        v = v[np.isfinite(v)]
        if v.size:
            hi = max(hi, float(v.max()))
    return (0.0, hi if hi > 0 else 1.0)


def method_color(name: str):
    return METHOD_COLORS.get(name, (127, 127, 127))


def log_cells(rr, path: str, cells: np.ndarray, color, radius: float = 0.5) -> None:
    """A set of (row, col) cells as points (x = col, y = row), or a clear when empty."""
    if len(cells) == 0:
        rr.log(path, rr.Clear(recursive=False))
        return
    rr.log(path, rr.Points2D(np.asarray(cells, np.float32)[:, ::-1] + 0.5, colors=[color], radii=radius))


def log_training_map(rr, free, heuristic, target, mask, path, label: str, start, goal) -> None:
    """A training step's first map: the map, the predicted heuristic and the target (one colour
    scale for both, cells without a target blank), the target mask, and the path behind the target."""
    log_map(rr, free)
    tgt = np.where(mask, target, np.nan)
    scale = shared_range({"heuristic": heuristic, "target": tgt}, free)
    log_field(rr, "world/heuristic", heuristic, value_range=scale)
    log_field(rr, "world/target", tgt, colormap="turbo", value_range=scale)
    rr.log(
        "world/mask", rr.AnnotationContext([(0, "no target", (0, 0, 0, 0)), (1, "target", (214, 39, 40))]), static=True
    )
    rr.log("world/mask", rr.SegmentationImage(np.asarray(mask).astype(np.uint8)))
    log_path(rr, "world/path/target", path, label, METHOD_COLORS["target"])
    log_endpoints(rr, start, goal)


def log_eval_map(
    rr,
    index: int,
    env: str,
    name: str,
    free,
    start,
    goal,
    heuristics: dict,
    results: dict,
    expanded: dict,
    style_series: bool = True,
) -> None:
    """Everything about one evaluated map at ``map`` = index; ``style_series`` also logs each
    method's curve colour and name (once per env is enough).

    heuristics: {"learned" | "optimal": (H, W) array}; results: {method: SearchResult};
    expanded: {method: (K, 2) unique expanded cells}.
    """
    rr.set_time("map", sequence=index)
    log_map(rr, free)
    scale = shared_range(heuristics, free)
    for key, h in heuristics.items():
        log_field(rr, f"world/heuristic/{key}", h, value_range=scale)
    log_endpoints(rr, start, goal)
    for method, res in results.items():
        label = f"{method}: {res.expanded} expanded" + ("" if res.found else " (not found)")
        log_path(rr, f"world/path/{method}", res.path, label, method_color(method))
        log_cells(rr, f"world/expanded/{method}", expanded.get(method, np.zeros((0, 2))), method_color(method), 0.35)
        series = f"eval/{env}/{method}/search_cost"
        if style_series:  # the curve in the method's colour
            rr.log(series, rr.SeriesLines(colors=[method_color(method)], names=[method], widths=[2.0]), static=True)
        rr.log(series, rr.Scalars(float(res.expanded)))
    rr.log("eval/map_name", rr.TextLog(f"{env}/{name}"))


def log_search_animation(rr, first_step: int, method: str, order: np.ndarray, frames: int = 60) -> int:
    """Expanded vertices over the ``search_step`` timeline, from ``first_step``; returns the next free step.

    ``order`` is the (K, 2) expansion order; it is shown cumulatively in ``frames`` frames.
    """
    K = len(order)
    if K == 0:
        return first_step
    cuts = np.unique(np.linspace(1, K, num=min(frames, K)).astype(int))
    for i, k in enumerate(cuts):
        rr.set_time("search_step", sequence=first_step + i)
        log_cells(rr, f"world/search/{method}", np.unique(order[:k], axis=0), method_color(method), 0.4)
    return first_step + len(cuts)
