"""rerun recordings: one layout for every recording.

Entity paths: ``world/...`` for the 2D scene (``world/map`` occupancy, ``world/heuristic``,
``world/target``, ``world/mask``, ``world/path/<method>``, ``world/start``, ``world/goal``,
``world/expanded/<method>``), ``train/...`` and ``eval/...`` for scalars. The 2D scene uses image
coordinates: x = column, y = row. Timelines: ``step`` (training), ``map`` (eval).

Nothing here draws inside an algorithm: callers pass arrays that the pipeline already produced.
"""
import argparse

import numpy as np

FREE, OBSTACLE = 0, 1
METHOD_COLORS = {
    "optimal-greedy": (46, 160, 67),
    "euclid-greedy": (31, 119, 180),
    "euclid-astar": (148, 103, 189),
    "learned-greedy": (255, 127, 14),
    "target": (214, 39, 40),
}


def add_args(parser: argparse.ArgumentParser) -> None:
    """rerun's own flags (--headless, --connect, --serve, --save, ...)."""
    import rerun as rr

    rr.script_add_args(parser)


def wants_recording(args) -> bool:
    """True if the user passed one of rerun's output flags."""
    return bool(getattr(args, "save", None) or getattr(args, "connect", False) or getattr(args, "serve", False)
                or getattr(args, "stdout", False) or getattr(args, "headless", False))


def setup(args, application_id: str, default_save=None, blueprint=None):
    """Start the recording for ``args``; with no rerun flag, save to ``default_save`` if given.

    Returns the ``rerun`` module, or None when recording is off (``RERUN=off`` or nothing asked).
    """
    import os

    import rerun as rr

    if os.environ.get("RERUN", "").lower() in ("off", "0", "false", "no"):
        return None
    if not wants_recording(args):
        if default_save is None:
            return None
        args.save = str(default_save)
    rr.script_setup(args, application_id, default_blueprint=blueprint)
    return rr


def teardown(args, rr) -> None:
    if rr is not None:
        rr.script_teardown(args)


def train_blueprint():
    """Map, heuristic and target side by side above the training curves."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(name="map and path", origin="world", contents=["world/map", "world/path/**", "world/start", "world/goal"]),
                rrb.Spatial2DView(name="predicted heuristic", origin="world", contents=["world/heuristic", "world/path/**"]),
                rrb.Spatial2DView(name="target and mask", origin="world", contents=["world/target", "world/mask"]),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="loss", origin="train/loss"),
                rrb.TimeSeriesView(name="validation MAE (cells)", origin="train/val_mae"),
            ),
        ),
        collapse_panels=True,
    )


def log_map(rr, free: np.ndarray, path: str = "world/map") -> None:
    """The occupancy map as a segmentation image with a free/obstacle annotation context."""
    rr.log(path, rr.AnnotationContext([(FREE, "free", (255, 255, 255)), (OBSTACLE, "obstacle", (40, 40, 40))]), static=True)
    rr.log(path, rr.SegmentationImage(np.where(free, FREE, OBSTACLE).astype(np.uint8)))


def log_field(rr, path: str, values: np.ndarray, colormap: str = "viridis") -> None:
    """A cost-to-go or heuristic map as a colormapped depth image (inf shown as 0)."""
    v = np.where(np.isfinite(values), values, 0.0).astype(np.float32)
    rr.log(path, rr.DepthImage(v, colormap=colormap, meter=1.0))


def log_path(rr, path: str, cells: np.ndarray, label: str, color) -> None:
    """A path of (row, col) cells as a line strip in image coordinates (x = col, y = row)."""
    if len(cells) == 0:
        rr.log(path, rr.Clear(recursive=False))
        return
    xy = np.asarray(cells, np.float32)[:, ::-1] + 0.5
    rr.log(path, rr.LineStrips2D([xy], colors=[color], labels=[label], radii=0.6))


def log_endpoints(rr, start, goal) -> None:
    rr.log("world/start", rr.Points2D([[start[1] + 0.5, start[0] + 0.5]], colors=[(0, 200, 0)], radii=2.5, labels=["start"]))
    rr.log("world/goal", rr.Points2D([[goal[1] + 0.5, goal[0] + 0.5]], colors=[(220, 0, 0)], radii=2.5, labels=["goal"]))
