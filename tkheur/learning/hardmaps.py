"""``--hard-maps``: a share of each batch drawn from the train maps the model still searches badly.

The trap environments have heavy tails: a tenth of the validation maps holds most of the
expansions, and uniform sampling shows the network those maps as rarely as the easy ones. With
``--hard-maps F``, every ``--hard-every`` steps the eval model (the EMA's, when on) plans the
protocol's query on every train map, greedy search with its heuristic; each map's score is that
search cost over optimal-greedy's on the same map (computed once, from the BD field). The
``--hard-top`` share of maps with the highest scores becomes the hard pool, and F of every batch
is drawn uniformly from it (the rest uniformly from all maps, as without the option). Only train
maps are scored: validation stays what selects checkpoints. With ``--hard-starts`` the scoring also
keeps the cells each hard map's search closed (``HardPool.visited``), and the hard maps of a batch
take the protocol's goal with their A* paths started from those cells (``tkheur.learning.data``).

train map + protocol query -> features -> model -> heuristic -> greedy search -> score -> hard pool
"""

import math
from typing import List, NamedTuple, Optional

import numpy as np
import torch

from tkheur.grid.fields import cost_to_go_batch
from tkheur.grid.maps import default_query
from tkheur.grid.planning import MODE_GREEDY, run_search
from tkheur.learning.config import TrainConfig, canvas_multiple
from tkheur.learning.features import canvas_shape, centred_features
from tkheur.learning.monitor import monitor_search, predict
from tkheur.learning.targets import DENSE_TARGETS

CHUNK = 32
"""Train maps per feature / BD batch while scoring (bounds the memory: 32 feature images at a time)."""


class HardPool(NamedTuple):
    """One scoring of the train maps."""

    indices: np.ndarray
    """Indices into the train pool of the hard maps, hardest first."""
    scores: np.ndarray
    """Every train map's learned-greedy / optimal-greedy search-cost ratio (nan: unreachable query)."""
    visited: Optional[np.ndarray] = None
    """Where :func:`keep_visited`: bool (len(indices), H, W), the cells the search closed on each
    hard map (in the order of ``indices``); else None."""

    @property
    def cut(self) -> float:
        """The lowest score in the hard pool."""
        return float(self.scores[self.indices[-1]]) if len(self.indices) else math.nan


def hard_indices(scores: np.ndarray, top: float) -> np.ndarray:
    """The ``top`` share (at least one) of the maps with finite ``scores``, highest first; ties keep
    the lower index first."""
    scores = np.asarray(scores, np.float64)
    valid = np.flatnonzero(np.isfinite(scores))
    if len(valid) == 0:
        return valid
    k = max(1, int(math.ceil(top * len(valid))))
    order = valid[np.argsort(-scores[valid], kind="stable")]
    return order[:k]


class HardMaps:
    """The train maps of one environment with the protocol's query and optimal-greedy's search cost
    on each, scored against a model by :meth:`score`."""

    def __init__(self, maps: List[np.ndarray], env: str, cfg: TrainConfig):
        self.maps, self.cfg = maps, cfg
        self.queries = [default_query(env, m.shape) for m in maps]
        self.shape = maps[0].shape
        self.canvas = canvas_shape(self.shape, cfg.canvas, canvas_multiple(cfg))
        self.optimal = np.full(len(maps), np.nan)  # optimal-greedy's search cost; nan: unreachable query
        for i in range(0, len(maps), CHUNK):
            part = np.stack(maps[i : i + CHUNK])
            goals = np.array([q[1] for q in self.queries[i : i + CHUNK]])
            ctg = cost_to_go_batch(part, goals, cfg.corner_cutting)
            for j, (m, (s, g), c) in enumerate(zip(part, self.queries[i : i + CHUNK], ctg)):
                if m[s] and np.isfinite(c[s]):
                    res = run_search(m, s, g, MODE_GREEDY, c.astype(np.float64), corner_cutting=cfg.corner_cutting)
                    self.optimal[i + j] = max(res.expanded, 1)

    def score(self, model: torch.nn.Module, device: torch.device) -> HardPool:
        """Every map's learned-greedy search cost under ``model`` (in eval mode; searches stop at
        ``cfg.monitor_cap`` expansions) over optimal-greedy's, and the hard pool of ``cfg.hard_top``."""
        cfg = self.cfg
        scores = np.full(len(self.maps), np.nan)
        seen = {}  # --hard-starts: map index -> the cells its search closed
        for i in range(0, len(self.maps), CHUNK):
            part = np.stack(self.maps[i : i + CHUNK])
            goals = np.array([q[1] for q in self.queries[i : i + CHUNK]])
            x, offsets = centred_features(part, goals, self.canvas)  # (b, 3, S_r, S_c), (b, 2)
            for j, h in enumerate(predict(model, x, offsets, self.shape, cfg, device)):
                k = i + j
                if not np.isfinite(self.optimal[k]):
                    continue
                if keep_visited(cfg):
                    seen[k], expanded = visited_cells(self.maps[k], self.queries[k], h, cfg)
                else:
                    expanded = monitor_search(self.maps[k], self.queries[k], h, cfg).expanded
                scores[k] = expanded / self.optimal[k]
        indices = hard_indices(scores, cfg.hard_top)
        visited = np.stack([seen[k] for k in indices]) if seen and len(indices) else None
        return HardPool(indices, scores, visited)


def keep_visited(cfg: TrainConfig) -> bool:
    """Whether a scoring keeps the cells each search closed: with ``hard_starts``, for sparse
    targets (their starts) or a ``visit_weight`` (its weighted cells); BD alone takes the goal."""
    return cfg.hard_starts and (cfg.target not in DENSE_TARGETS or cfg.visit_weight > 0)


def visited_cells(m: np.ndarray, query, h, cfg: TrainConfig):
    """The monitoring search of :func:`tkheur.learning.monitor.monitor_search` with its expansion order:
    (bool (H, W) of the cells it closed, its search cost)."""
    limit = cfg.monitor_cap or 2 * m.size  # uncapped: the buffer grows below if the search re-expands more
    while True:
        trace = np.empty(limit, np.int32)
        res = monitor_search(m, query, h, cfg, trace=trace)
        if res.expanded <= limit:
            break
        limit = res.expanded
    out = np.zeros(m.size, bool)
    out[trace[: res.expanded]] = True
    return out.reshape(m.shape), res.expanded


def draw_indices(
    rng: np.random.Generator, n_pool: int, batch_size: int, share: float, hard: Optional[np.ndarray]
) -> np.ndarray:
    """``batch_size`` map indices: without a hard pool (or with ``share`` 0), uniform over ``n_pool``
    maps, the draw of a run without ``--hard-maps``; with one, the first ``round(share *
    batch_size)`` uniformly from ``hard`` and the rest uniformly from all maps."""
    if hard is None or share <= 0 or len(hard) == 0:
        return rng.choice(n_pool, batch_size, replace=n_pool < batch_size)
    n_hard = hard_count(share, batch_size)
    rest = batch_size - n_hard
    picked = rng.choice(hard, n_hard, replace=True) if n_hard else np.empty(0, np.int64)
    others = rng.choice(n_pool, rest, replace=n_pool < rest) if rest else np.empty(0, np.int64)
    return np.concatenate([picked, others]).astype(np.int64)


def hard_count(share: float, batch_size: int) -> int:
    """How many of a batch's maps :func:`draw_indices` draws from the hard pool (the first ones)."""
    return int(round(share * batch_size))


__all__ = [
    "CHUNK",
    "HardMaps",
    "HardPool",
    "draw_indices",
    "hard_count",
    "hard_indices",
    "keep_visited",
    "visited_cells",
]
