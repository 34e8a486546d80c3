"""Validation of a training run (the paper's Fig. 3): the mean absolute error against the BD
cost-to-go on fixed validation maps, under the protocol's query, and the learned-greedy search cost
there, beside optimal-greedy's and euclid-greedy's on the same maps."""

import contextlib
import math
import time
from typing import Dict, List, Optional

import numpy as np
import torch

from tkheur.grid.fields import cost_to_go_batch
from tkheur.grid.maps import default_query
from tkheur.grid.planning import MODE_GREEDY, run_search
from tkheur.learning.config import TrainConfig, canvas_multiple
from tkheur.learning.features import canvas_shape, centred_features
from tkheur.learning.model import HeuristicNet


def monitor_search(m: np.ndarray, query, h, cfg: TrainConfig, trace=None):
    """Greedy search (Algorithm 1) on ``m`` from ``query`` = (start, goal) with heuristic ``h``,
    stopped at ``cfg.monitor_cap`` expansions (0: none): the search of every monitoring figure.

    The cap bounds the time one validation takes when a young model leads greedy search around a
    trap; the stopped map counts the cap. Shipping and eval search without a cap, so where maps hit
    it (``val_capped``) the monitoring mean reads low. ``trace``: an int32 array that receives the
    first ``len(trace)`` expanded cells as flat indices (:func:`tkheur.grid.planning.run_search`)."""
    s, g = query
    cap = cfg.monitor_cap or None
    return run_search(m, s, g, MODE_GREEDY, h, corner_cutting=cfg.corner_cutting, max_expansions=cap, trace=trace)


class ValSet:
    """Fixed validation maps with the protocol's query, their BD fields and the Euclid baseline."""

    def __init__(self, maps: List[np.ndarray], env: str, cfg: TrainConfig):
        self.maps = [m for m in maps]
        self.queries = [default_query(env, m.shape) for m in self.maps]
        goals = np.array([q[1] for q in self.queries])
        self.ctg = cost_to_go_batch(np.stack(self.maps), goals, cfg.corner_cutting)
        self.ok = [bool(m[q[0]] and np.isfinite(c[q[0]])) for m, q, c in zip(self.maps, self.queries, self.ctg)]
        shape = self.maps[0].shape
        self.canvas = canvas_shape(shape, cfg.canvas, canvas_multiple(cfg))
        self.x, self.offsets = centred_features(np.stack(self.maps), goals, self.canvas)  # (N, 3, S_r, S_c), (N, 2)
        self.optimal_cost = mean_cost(self.searches([c.astype(np.float64) for c in self.ctg], cfg))
        self.euclid_cost = mean_cost(self.searches(["euclid"] * len(self.maps), cfg))

    def searches(self, heuristics, cfg: TrainConfig) -> list:
        """:func:`monitor_search` of every reachable query (``ok``), one heuristic per map."""
        return [monitor_search(m, q, h, cfg) for m, q, h, ok in zip(self.maps, self.queries, heuristics, self.ok) if ok]


def mean_cost(results) -> float:
    """Mean expansions of search results (nan for none)."""
    return float(np.mean([r.expanded for r in results])) if results else math.nan


@torch.inference_mode()
def predict(
    model: torch.nn.Module, x: np.ndarray, offsets: np.ndarray, shape, cfg: TrainConfig, device: torch.device
) -> List[np.ndarray]:
    """Heuristics of ``model`` (in eval mode) from feature images ``x`` (N, 3, S_r, S_c), cropped at
    ``offsets`` (N, 2) to maps of ``shape``: N float64 (H, W) arrays in cells, 8 maps per call."""
    H, W = shape
    preds = []
    for i in range(0, len(x), 8):
        xt = torch.from_numpy(x[i : i + 8]).to(device).to(memory_format=torch.channels_last)
        y = model(xt).float().cpu().numpy() * cfg.target_scale  # (b, S_r, S_c)
        for j in range(y.shape[0]):
            r0, c0 = offsets[i + j]
            preds.append(y[j, r0 : r0 + H, c0 : c0 + W].astype(np.float64))
    return preds


@torch.inference_mode()
def validate_env(model: torch.nn.Module, val: ValSet, cfg: TrainConfig, device: torch.device) -> dict:
    """MAE against BD and learned-greedy search cost of ``model`` (in eval mode) on one env's maps."""
    preds = predict(model, val.x, val.offsets, val.maps[0].shape, cfg, device)
    maes = [
        float(np.abs(h[fin] - ctg[fin]).mean()) for h, ctg in zip(preds, val.ctg) if (fin := np.isfinite(ctg)).any()
    ]
    results = val.searches(preds, cfg)
    return {
        "val_mae": float(np.mean(maes)) if maes else math.nan,
        "val_search_cost": mean_cost(results),
        "val_search_ratio": mean_cost(results) / val.optimal_cost,  # what ``pick: ratio`` minimises
        "val_optimal_cost": val.optimal_cost,
        "val_euclid_cost": val.euclid_cost,
        "val_capped": sum(
            not r.found for r in results
        ),  # searches stopped at cfg.monitor_cap (every monitored query is reachable)
    }


def validate(model: torch.nn.Module, vals: Dict[str, ValSet], cfg: TrainConfig, device: torch.device) -> dict:
    """:func:`validate_env` for each env; one env gives its own keys, several give the means over
    envs under the same keys (``val_capped``: the sum; ``val_search_ratio``: the mean of the envs'
    ratios) and each env's figures as ``<key>_<env>``."""
    per_env = {env: validate_env(model, val, cfg, device) for env, val in vals.items()}
    if len(per_env) == 1:
        return next(iter(per_env.values()))
    out = {k: float(np.nanmean([v[k] for v in per_env.values()])) for k in next(iter(per_env.values()))}
    out["val_capped"] = sum(v["val_capped"] for v in per_env.values())  # a count: summed, not averaged
    for env, v in per_env.items():
        out.update({f"{k}_{env}": x for k, x in v.items()})
    return out


__all__ = ["ValSet", "monitor_search", "predict", "validate", "validate_env"]


class EvalWeights:
    """The validated side of :class:`tkheur.learning.training.Trainer`: the eval weights (the EMA's,
    with their own BatchNorm statistics, when on), their validation and the hard maps' scoring."""

    @property
    def ema_model(self) -> Optional[HeuristicNet]:
        """The EMA model, or None without ``--ema``."""
        return self.ema.model if self.ema is not None else None

    @property
    def eval_model(self) -> HeuristicNet:
        """The weights that are validated, checkpointed as ``model`` and evaluated: the EMA if on."""
        return self.ema_model if self.ema_model is not None else self.model

    def update_ema(self) -> None:
        if self.ema is not None:
            self.ema.update(self.model)

    def bn_inputs(self) -> List[torch.Tensor]:
        """Training-like inputs that re-estimate the EMA model's BatchNorm statistics at this step,
        from an RNG of (seed, step) alone (:meth:`tkheur.learning.data.TrainingData.bn_batches`)."""
        return self.data.bn_batches(np.random.default_rng([self.cfg.seed, self.step, 0xB17]), self.cfg.ema_bn_batches)

    def refresh_ema_bn(self) -> None:
        """Re-estimate the EMA model's BatchNorm statistics for its own weights at this step (on
        :meth:`bn_inputs`), with ``--ema-bn recompute``."""
        if self.ema is not None:
            self.ema.refresh_bn(self.step, self.bn_inputs, self.device, self.amp)

    @contextlib.contextmanager
    def eval_weights(self):
        """The eval weights (the EMA's, with their own BatchNorm statistics, when on) in eval mode;
        the raw model is back in train mode afterwards."""
        self.refresh_ema_bn()
        model = self.eval_model
        model.eval()
        try:
            yield model
        finally:
            self.model.train()

    def validate(self) -> dict:
        """Validation of the eval weights."""
        with self.eval_weights() as model:
            return validate(model, self.vals, self.cfg, self.device)

    def rescore_hard_maps(self) -> dict:
        """Score the train maps with the eval weights and install the new hard pool (--hard-maps)."""
        t0 = time.perf_counter()
        with self.eval_weights() as model:
            pool = self.hardmaps.score(model, self.device)
        self.data.hard, self.data.visited = pool.indices, pool.visited
        self.timing["hard"] += time.perf_counter() - t0
        fin = pool.scores[np.isfinite(pool.scores)]
        row = {"hard_cut": pool.cut, "train_ratio_mean": float(fin.mean()) if len(fin) else float("nan")}
        self.say(
            f"step {self.step}: hard maps: {len(pool.indices)} of {len(fin)} train maps at {pool.cut:.2f}x "
            "optimal-greedy "
            f"or more (mean over all {row['train_ratio_mean']:.2f}x), scored in {time.perf_counter() - t0:.1f} s"
        )
        return row
