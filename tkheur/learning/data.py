"""A training run's maps: the train pools and validation sets of its environments, and the draw of
each step's maps (with the ``--augment`` symmetries, the ``--corner-goals`` masks and the
``--hard-starts`` queries)."""

from typing import Dict, List, NamedTuple, Optional

import numpy as np
import torch

from tkheur.core.errors import FieldError
from tkheur.core.progress import LOG
from tkheur.grid.families import generate_family_maps
from tkheur.grid.generators import REF, generate_maps
from tkheur.grid.maps import FAMILIES, data_dir, dataset_files, default_query, load_map, parse_envs
from tkheur.learning.config import TrainConfig, canvas_multiple
from tkheur.learning.features import canvas_shape, centred_features, features, random_offsets
from tkheur.learning.hardmaps import draw_indices, hard_count
from tkheur.learning.monitor import ValSet
from tkheur.learning.targets import DENSE_TARGETS, _goal_cells, corner_mask, symmetry


class Draw(NamedTuple):
    """One step's maps, bool (B, H, W), and where each map's goal and path starts may lie: bool
    (B, H, W) masks, or None for uniform over the free cells."""

    free: np.ndarray
    goal_masks: Optional[np.ndarray]
    start_masks: Optional[np.ndarray]
    visit_masks: Optional[np.ndarray] = None
    """With ``visit_weight``: bool (B, H, W), the cells the eval model's search closed on each hard
    map at the last scoring (none on the other maps), the cells whose labels weigh more."""


class TrainingData:
    """The maps of ``cfg.env`` (one env or several, one map size): ``pools`` {env: [maps]} of the
    train split (or generated maps), ``vals`` {env: ValSet} (on the writer rank only), ``shape`` (H, W),
    the CNN's ``canvas``, and with ``--hard-maps`` the current ``hard`` pool (None before its first scoring)."""

    def __init__(self, cfg: TrainConfig, say=LOG.info, with_validation: bool = True):
        self.cfg = cfg
        self.envs: List[str] = parse_envs(cfg.env, families=True)
        self.pools, self.vals = self._load(say, with_validation)
        self.pool = self.pools[self.envs[0]] if len(self.envs) == 1 else None  # one env: its maps
        self.shape = self.pools[self.envs[0]][0].shape
        if cfg.augment == "d8" and self.shape[0] != self.shape[1]:
            raise FieldError("augment", f"d8 needs square maps, the {cfg.env} maps are {self.shape[0]}x{self.shape[1]}")
        self.corners = corner_mask(self.shape, cfg.corner_box)
        self.canvas = canvas_shape(self.shape, cfg.canvas, canvas_multiple(cfg))
        self.hard: Optional[np.ndarray] = None  # --hard-maps: indices into pool of the hard maps
        self.visited: Optional[np.ndarray] = None  # --hard-starts: bool (len(hard), H, W), what each closed

    def _load(self, say, with_validation: bool):
        cfg = self.cfg
        root = data_dir(cfg.data_dir)
        pools: Dict[str, list] = {}
        val_maps: Dict[str, list] = {}
        for env in self.envs:
            if root is not None and env not in FAMILIES:
                pool, val = self._real_maps(root, env, say)
            else:  # a generated family, or an env without the dataset
                gen = generate_family_maps if env in FAMILIES else generate_maps
                shape = (REF, REF) if env in FAMILIES else REF  # the dataset's size
                pool = gen(env, cfg.generated_maps, cfg.seed, shape)
                val = gen(env, cfg.val_maps, cfg.seed + (20_011 if cfg.selection else 10_007), shape)
                say(
                    f"train: training on {len(pool)} generated {env} maps (seed "
                    f"{cfg.seed}); monitoring on {len(val)} other generated maps"
                )
            shapes = {m.shape for m in pool + val}
            if len(shapes) != 1:
                raise FieldError("data_dir", f"the {env} maps have different sizes {sorted(shapes)}; one size per run")
            pools[env], val_maps[env] = pool, val
        sizes = {env: pools[env][0].shape for env in self.envs}
        if len(set(sizes.values())) != 1:
            raise FieldError(
                "env",
                "the environments' maps differ in size ("
                + ", ".join(f"{e} {h}x{w}" for e, (h, w) in sizes.items())
                + "); a multi-environment run needs one map size",
            )
        if not with_validation:  # validation runs on rank 0 alone
            return pools, {}
        return pools, {env: ValSet(val_maps[env], env, cfg) for env in self.envs}

    def _real_maps(self, root, env: str, say):
        """(train pool, monitoring maps) of ``env`` from the dataset: with ``selection``, the train maps
        less the selection split, monitored on the selection split; without, all of them, monitored on
        the validation split."""
        cfg = self.cfg
        train, monitor = ("train-fit", "selection") if cfg.selection else ("train", "validation")
        pool = [load_map(f) for f in dataset_files(root, env, train)]
        val = [load_map(f) for f in dataset_files(root, env, monitor)[: cfg.val_maps]]
        say(f"train: {len(pool)} maps of {root}/{env}/train ({train}); monitoring: first {len(val)} of {env} {monitor}")
        return pool, val

    def draw_maps(self, rng: np.random.Generator) -> Draw:
        """``batch_size`` training maps turned by ``augment``, with the goal masks of
        ``corner_goals`` (None with the paper's uniform goals) and, with ``hard_starts``, the hard
        maps' queries: the protocol's goal and, for sparse targets, the cells their last scored
        search closed as starts (masks turned with their map; BD targets take the goal alone), and with
        ``visit_weight`` those cells as ``visit_masks``."""
        cfg = self.cfg
        idx = None
        if self.pool is not None:  # one environment (without a hard pool: the stream of earlier runs, unchanged)
            idx = draw_indices(rng, len(self.pool), cfg.batch_size, cfg.hard_maps, self.hard)
            free = np.stack([self.pool[i] for i in idx])
        else:  # several: each map draws its environment uniformly, then one of its maps uniformly
            envs = rng.integers(len(self.envs), size=cfg.batch_size)
            free = np.stack([self.pools[self.envs[e]][rng.integers(len(self.pools[self.envs[e]]))] for e in envs])
        ks = rng.integers(8, size=len(free)) if cfg.augment == "d8" else None
        goal_masks = start_masks = visit_masks = None
        if cfg.corner_goals > 0:  # the corner squares are the same under every turn
            near = rng.random(len(free)) < cfg.corner_goals
            goal_masks = np.where(near[:, None, None], self.corners[None], True)
        if cfg.hard_starts and self.hard is not None and len(self.hard):
            n_hard = hard_count(cfg.hard_maps, cfg.batch_size)  # draw_indices put the hard maps first
            goal_masks = np.ones(free.shape, bool) if goal_masks is None else goal_masks.copy()
            goal = default_query(self.envs[0], self.shape)[1]
            for b in range(n_hard):
                goal_masks[b] = False
                goal_masks[b][goal] = True
            if self.visited is not None:  # the cells each search closed (tkheur.learning.hardmaps.keep_visited)
                row = {int(m): j for j, m in enumerate(self.hard)}
                seen = np.zeros(free.shape, bool)
                for b in range(n_hard):
                    seen[b] = self.visited[row[int(idx[b])]]
                # sparse: the hard maps' paths start there, the other maps' anywhere
                if cfg.target not in DENSE_TARGETS:
                    start_masks = seen.copy()
                    start_masks[n_hard:] = True
                if cfg.visit_weight > 0:
                    visit_masks = seen
        if ks is not None:
            turn = lambda a: None if a is None else np.stack([symmetry(x, int(k)) for x, k in zip(a, ks)])  # noqa: E731
            free, goal_masks, start_masks, visit_masks = (
                turn(free),
                turn(goal_masks),
                turn(start_masks),
                turn(visit_masks),
            )
        return Draw(free, goal_masks, start_masks, visit_masks)

    def bn_batches(self, rng: np.random.Generator, n: int) -> List[torch.Tensor]:
        """``n`` feature batches (B, 3, S, S) drawn as training draws them (maps, goals among
        training's own goal candidates, placements) from ``rng``: the EMA's BatchNorm inputs."""
        out = []
        for _ in range(n):
            d = self.draw_maps(rng)
            free, goal_masks = d.free, d.goal_masks
            goals = np.empty((len(free), 2), np.int64)
            for b in range(len(free)):  # the goal candidates of training's own sampling
                cells = _goal_cells(free[b], None if goal_masks is None else goal_masks[b])
                cells = np.argwhere(free[b]) if cells is None else cells
                goals[b] = cells[rng.integers(len(cells))]
            offsets = random_offsets(rng, len(free), self.shape, self.canvas)
            out.append(torch.from_numpy(features(free, goals, offsets, self.canvas)))  # (B, 3, S, S)
        return out

    def protocol_batches(self, rng: np.random.Generator, n: int) -> List[torch.Tensor]:
        """``n`` feature batches (B, 3, S, S) of train maps as evaluation presents a map: the
        protocol's goal (:func:`tkheur.evaluation.protocol.default_query`), the centred placement, no turn.
        The maps are drawn from ``rng`` uniformly over every env's train maps, without repeats
        while there are enough of them. Train maps only: the validation maps stay unseen."""
        pairs = [(env, i) for env in self.envs for i in range(len(self.pools[env]))]
        B = self.cfg.batch_size
        pick = rng.choice(len(pairs), size=n * B, replace=n * B > len(pairs))
        out = []
        for k in range(n):
            sel = [pairs[j] for j in pick[k * B : (k + 1) * B]]
            free = np.stack([self.pools[env][i] for env, i in sel])  # (B, H, W)
            goals = np.array([default_query(env, self.shape)[1] for env, _ in sel])  # (B, 2)
            out.append(torch.from_numpy(centred_features(free, goals, self.canvas)[0]))  # (B, 3, S, S)
        return out


__all__ = ["Draw", "TrainingData"]
