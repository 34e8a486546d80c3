"""tkheur: fully convolutional search heuristic learning for rapid grid path planners.

Public API::

    tkheur.load_map(path) -> bool (H, W), True = free
    tkheur.cost_to_go(free, goal, corner_cutting=True) -> float32 (H, W), inf where unreachable
    tkheur.plan(free, start, goal, planner=..., heuristic=..., reopen=True,
                corner_cutting=True, max_expansions=None) -> SearchResult
"""

import kernels  # noqa: F401  (sets Taichi's banner off before taichi is imported)
from tkheur.core.runtime import init
from tkheur.grid.fields import cost_to_go, cost_to_go_batch, goal_distance, obstacle_distance, td_sweep
from tkheur.grid.maps import ENVS, load_dataset, load_map, read_movingai_map, read_movingai_scen
from tkheur.grid.planning import SearchResult, is_valid_path, path_cost, plan

__version__ = "0.1.0"

__all__ = [
    "ENVS",
    "SearchResult",
    "cost_to_go",
    "cost_to_go_batch",
    "goal_distance",
    "init",
    "is_valid_path",
    "load_dataset",
    "load_map",
    "obstacle_distance",
    "path_cost",
    "plan",
    "read_movingai_map",
    "read_movingai_scen",
    "td_sweep",
]
