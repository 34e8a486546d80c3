"""The learned heuristic at eval time: map -> features -> CNN -> heuristic map (in cells)."""
import time
from typing import NamedTuple

import numpy as np
import torch

from tkheur.checkpoint import build_model, load_checkpoint
from tkheur.features import canvas_shape, center_offset, features
from tkheur.maps import parse_envs


class Timing(NamedTuple):
    """Milliseconds spent on the features and on the CNN for one map."""

    features_ms: float
    cnn_ms: float


class LearnedHeuristic:
    """A trained model, rebuilt from its checkpoint alone, as a heuristic provider.

    ``h, timing = provider(free, start, goal)`` gives a float64 (H, W) heuristic in cells. Maps of
    any size work: the canvas is the map padded (with obstacles) to a multiple of 8, at least 224.
    """

    def __init__(self, path, device: str = "cpu"):
        self.path = str(path)
        ckpt = load_checkpoint(path)
        self.config = dict(ckpt["config"])
        self.step = int(ckpt["step"])
        self.metrics = dict(ckpt.get("metrics") or {})
        self.device = torch.device(device)
        self.model = build_model(ckpt, path).to(self.device).to(memory_format=torch.channels_last)
        self.scale = float(self.config.get("target_scale", 100.0))
        self.canvas_min = int(self.config.get("canvas", 224))
        self.target = str(self.config.get("target", "sparse"))
        self.env = str(self.config.get("env", ""))
        try:  # the environments it was trained on (several for a multi-environment model)
            self.envs = parse_envs(self.env)
        except ValueError:
            self.envs = []

    @torch.inference_mode()
    def __call__(self, free: np.ndarray, start, goal):
        t0 = time.perf_counter()
        canvas = canvas_shape(free.shape, self.canvas_min)
        off = np.array([center_offset(free.shape, canvas)])
        x = features(free[None], np.array([goal]), off, canvas)
        t1 = time.perf_counter()
        xt = torch.from_numpy(x).to(self.device).to(memory_format=torch.channels_last)
        y = self.model(xt)[0]  # (S_r, S_c)
        r0, c0 = off[0]
        h = y[r0 : r0 + free.shape[0], c0 : c0 + free.shape[1]].to(torch.float64).cpu().numpy() * self.scale
        t2 = time.perf_counter()
        return np.ascontiguousarray(h), Timing((t1 - t0) * 1e3, (t2 - t1) * 1e3)
