"""Feature images for the CNN: obstacle map, distance from obstacles, distance from the goal.

map (bool (H, W)) + goal -> placed on a canvas -> (3, S, S) float32 features.

- **Canvas.** A map is placed on an S x S canvas (S = 224 for the 201x201 maps, as in the paper;
  for larger maps the next multiple of 8 at or above the map's size, of 16 for the ``fast``
  network). The padding holds obstacles: the outside of a map is blocked, so the padding reads as
  wall in every channel. Training places the map at a random offset (the paper's random
  translation); eval centres it (``centred_features``). The output is cropped back to the map.
- **Channel 0, obstacle map**: 1 on obstacles (and padding), 0 on free cells.
- **Channel 1, distance from obstacles**: the exact Euclidean distance to the nearest obstacle or
  padding cell, in cells, divided by ``DIST_SCALE`` and clipped at 1 (so it saturates 32 cells away).
- **Channel 2, distance from the goal**: Euclidean distance to the goal in cells divided by
  ``GOAL_SCALE`` (100 cells), unclipped; padding cells carry their distance too.

The CNN predicts the cost-to-go divided by ``target_scale`` (100 cells by default, the same unit as
channel 2), so targets are about 0-4 on 201x201 maps.
"""

import numpy as np

from tkheur.grid.fields import feature_channels

DIST_SCALE = 32.0
GOAL_SCALE = 100.0
TRAIN_CANVAS = 224


def canvas_shape(shape, minimum: int = TRAIN_CANVAS, multiple: int = 8):
    """(S_rows, S_cols) of the canvas of a map of ``shape``: each side at least ``minimum`` and a
    multiple of ``multiple`` (8: the paper's network halves the resolution three times; a network's
    own is ``tkheur.learning.model.size_multiple``). Non-square maps keep a non-square canvas."""
    return tuple(int(-(-max(int(s), minimum) // multiple) * multiple) for s in shape)


def center_offset(shape, canvas):
    """The eval placement: the top-left (row, col) that centres a map of ``shape`` on ``canvas``."""
    return (canvas[0] - shape[0]) // 2, (canvas[1] - shape[1]) // 2


def random_offsets(rng: np.random.Generator, n: int, shape, canvas) -> np.ndarray:
    """``n`` random top-left placements (the paper's random translation), int (n, 2)."""
    return np.stack([rng.integers(0, canvas[0] - shape[0] + 1, n), rng.integers(0, canvas[1] - shape[1] + 1, n)], 1)


def features(free_batch: np.ndarray, goals: np.ndarray, offsets: np.ndarray, canvas) -> np.ndarray:
    """Feature images of B maps: float32 (B, 3, S_r, S_c).

    free_batch: bool (B, H, W); goals: int (B, 2) in map cells; offsets: int (B, 2) top-left of each
    map on the canvas; canvas: (S_r, S_c).
    """
    B, H, W = free_batch.shape
    Sr, Sc = canvas
    placed = np.zeros((B, Sr, Sc), bool)
    for i in range(B):
        r0, c0 = offsets[i]
        placed[i, r0 : r0 + H, c0 : c0 + W] = free_batch[i]
    # one launch for all three channels (kernels.distance.features_kernel); the padding is obstacle
    return feature_channels(placed, np.asarray(goals) + np.asarray(offsets), DIST_SCALE, GOAL_SCALE)


def centred_features(free_batch: np.ndarray, goals, canvas):
    """Feature images of B maps of one size placed as evaluation places a map, centred on
    ``canvas``: (float32 (B, 3, S_r, S_c), int (B, 2) offsets to crop a prediction back at).

    free_batch: bool (B, H, W); goals: (B, 2) in map cells; canvas: (S_r, S_c)."""
    B, H, W = free_batch.shape
    offsets = np.array([center_offset((H, W), canvas)] * B)  # (B, 2)
    return features(free_batch, np.asarray(goals, np.int64).reshape(B, 2), offsets, canvas), offsets


def centred_features_of_one_map(free: np.ndarray, goals, canvas):
    """:func:`centred_features` of one map (bool (H, W)) and B goals: the obstacle channels are computed
    once and shared, only the goal channel is per goal; the same values as B copies of the map.
    (float32 (B, 3, S_r, S_c), int (B, 2) offsets)."""
    goals = np.asarray(goals, np.int64).reshape(-1, 2)
    B = len(goals)
    x1, off = centred_features(free[None], goals[:1], canvas)  # (1, 3, S_r, S_c)
    x = np.repeat(x1, B, axis=0)  # (B, 3, S_r, S_c)
    r = np.arange(canvas[0], dtype=np.float32)
    c = np.arange(canvas[1], dtype=np.float32)
    inv = np.float32(1.0) / np.float32(GOAL_SCALE)  # as the kernel: f32 sqrt of an exact sum, times 1 / scale
    for b, (gr, gc) in enumerate(goals + off[0]):
        dr2, dc2 = (r - np.float32(gr)) ** 2, (c - np.float32(gc)) ** 2
        np.multiply(np.sqrt(dr2[:, None] + dc2[None, :]), inv, out=x[b, 2])
    return x, np.repeat(off, B, axis=0)


def crop(canvas_images, offsets: np.ndarray, shape):
    """Cut (B, H, W) maps out of (B, S_r, S_c) canvas images at ``offsets``: numpy arrays or torch
    tensors (the training loss crops its prediction, with its gradient), of the same kind out."""
    H, W = shape
    pieces = [canvas_images[i, r0 : r0 + H, c0 : c0 + W] for i, (r0, c0) in enumerate(offsets)]
    if isinstance(canvas_images, np.ndarray):
        return np.stack(pieces)
    import torch

    return torch.stack(pieces)
