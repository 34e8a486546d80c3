"""Training the heuristic CNN: BD, Sparse and Sparse+TD (section 2.2 of the paper).

Per step: sample maps -> targets (Taichi BD / A* paths) -> features on a randomly placed canvas ->
CNN -> masked squared error (+ the TD term) -> Adam. Every ``eval_every`` steps: the mean absolute
error against the BD cost-to-go on fixed validation maps (the paper's Fig. 3) and the learned-greedy
search cost there. Checkpoints are written atomically every ``ckpt_every`` steps, at the end, and on
SIGINT/SIGTERM. ``best.pt`` beside ``model.pt`` holds the eval weights of the validation with the
lowest learned-greedy search cost so far (no optimizer; ``python -m train.ship RUN/best.pt`` ships it).
"""
import copy
import csv
import io
import signal
import time
from dataclasses import asdict
from pathlib import Path
from typing import List, Optional

import numpy as np
import torch

from tkheur import recording, runtime
from tkheur.checkpoint import save_checkpoint
from tkheur.distributed import World, any_rank, rank_seed, torch_device_for
from tkheur.features import GOAL_SCALE, canvas_shape, features, random_offsets
from tkheur.generators import generate_maps
from tkheur.io import atomic_write_text
from tkheur.maps import data_dir, load_dataset, parse_envs
from tkheur.model import HeuristicNet, ModelConfig, count_parameters
from tkheur.planning import MODE_GREEDY, run_search
from tkheur.progress import format_seconds
from tkheur.targets import Batch, _goal_cells, corner_mask, make_targets, symmetry, td_targets
from tkheur.trainconfig import (AUGMENTS, EMA_BN, EXTEND, PRESETS, TrainConfig, check_config, config_from_dict, cpu_has_bf16,  # noqa: F401
                                extend_schedule, lr_at, make_adam, schedule_segment, torch_device, use_amp)
from tkheur.validation import ValSet, validate


class Trainer:
    """One training run: owns the model, optimiser, RNG, metrics and recording of ``cfg``."""

    def __init__(self, cfg: TrainConfig, rr=None, say=print, world: World = World()):
        check_config(cfg)
        self.world = world  # rank 0 of 1 without torchrun; see tkheur.distributed
        self.cfg, self.rr = cfg, rr if world.is_writer else None
        self.say = say if world.is_writer else (lambda *_: None)
        self.out = Path(cfg.out)
        self.device = torch_device_for(world, cfg.device) if world.distributed else torch_device(cfg.device)
        self.machine = {**runtime.machine_info(), "torch_device": str(self.device)}
        self.sessions = [self._session(0, cfg.steps)]  # one entry per invocation; --resume appends one
        self.schedule = [schedule_segment(0, cfg.steps, cfg.lr_schedule, cfg.lr)]  # lr segments; see lr_at
        self.best: Optional[dict] = None  # {"step", "val_search_cost"} of best.pt
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)  # the same initial weights on every rank
        self.rng = np.random.default_rng(rank_seed(cfg.seed, world))  # each rank draws its own maps and targets
        mcfg = ModelConfig(goal_residual=GOAL_SCALE / cfg.target_scale if cfg.residual else 0.0)
        self.model = HeuristicNet(mcfg).to(self.device).to(memory_format=torch.channels_last)
        if world.distributed and self.device.type == "cuda":  # BatchNorm statistics over the global batch
            self.model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(self.model)
        self.ema_model = copy.deepcopy(self.model).eval() if cfg.ema > 0 else None
        for p in (self.ema_model.parameters() if self.ema_model is not None else []):
            p.requires_grad_(False)
        self.amp = use_amp(cfg, self.device)
        self.opt = make_adam(self.model.parameters(), cfg)
        # the module the loss runs: DDP averages the gradients over the ranks (and broadcasts rank 0's
        # BatchNorm buffers at each forward); one process runs the model itself
        self.net = self.model
        if world.distributed:
            from torch.nn.parallel import DistributedDataParallel

            self.net = DistributedDataParallel(self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None)
        self.compiled = cfg.compile == "on" or (cfg.compile == "auto" and cfg.steps >= 1000)
        if self.compiled:  # the training forward only; validation and export use the module itself
            self.net = torch.compile(self.net)
        self.step = 0
        self.metrics: List[dict] = []
        self.stop_signal: Optional[int] = None
        if world.is_writer:
            self._remove_stale_temp_files()
        self.envs = parse_envs(cfg.env)
        self.pools, self.vals = self._load_data()  # {env: [maps]}, {env: ValSet}
        self.pool = self.pools[self.envs[0]] if len(self.envs) == 1 else None  # one env: its maps
        self.shape = self.pools[self.envs[0]][0].shape
        if cfg.augment == "d8" and self.shape[0] != self.shape[1]:
            raise ValueError(f"--augment: d8 needs square maps, the {cfg.env} maps are {self.shape[0]}x{self.shape[1]}")
        self.corners = corner_mask(self.shape, cfg.corner_box)
        self.canvas = canvas_shape(self.shape, cfg.canvas)
        self._bn_step = -1  # the step at which the EMA model's BatchNorm statistics were last re-estimated
        self.timing = {"targets": 0.0, "features": 0.0, "model": 0.0, "td": 0.0}

    # ---- data
    def _load_data(self):
        cfg = self.cfg
        root = data_dir(cfg.data_dir)
        pools, val_maps = {}, {}
        for env in self.envs:
            if root is not None:
                pool = load_dataset(root, env, "train")
                val = load_dataset(root, env, "validation", limit=cfg.val_maps)
                self.say(f"train: {len(pool)} maps of {root}/{env}/train; validation: first {len(val)} of {env}/validation")
            else:
                pool = generate_maps(env, cfg.generated_maps, seed=cfg.seed)
                val = generate_maps(env, cfg.val_maps, seed=cfg.seed + 10_007)
                self.say(f"train: no --data-dir or $TKHEUR_DATA: training on {len(pool)} generated {env} maps (seed {cfg.seed}); "
                         f"validation on {len(val)} other generated maps")
            shapes = {m.shape for m in pool + val}
            if len(shapes) != 1:
                raise ValueError(f"--data-dir: the {env} maps have different sizes {sorted(shapes)}; one size per run")
            pools[env], val_maps[env] = pool, val
        sizes = {env: pools[env][0].shape for env in self.envs}
        if len(set(sizes.values())) != 1:
            raise ValueError("--env: the environments' maps differ in size (" + ", ".join(f"{e} {h}x{w}" for e, (h, w) in sizes.items())
                             + "); a multi-environment run needs one map size")
        if not self.world.is_writer:  # validation runs on rank 0 alone
            return pools, {}
        return pools, {env: ValSet(val_maps[env], env, cfg) for env in self.envs}

    # ---- checkpoint
    def _remove_stale_temp_files(self) -> None:
        """Delete temp files that a killed run left mid-write (never the checkpoint itself)."""
        if self.out.is_dir():
            for f in self.out.glob(".*.tmp"):
                if f.name.startswith((".model.pt.", ".metrics.csv.", ".best.pt.")):
                    f.unlink(missing_ok=True)

    @property
    def eval_model(self) -> HeuristicNet:
        """The weights that are validated, checkpointed as ``model`` and evaluated: the EMA if on."""
        return self.ema_model if self.ema_model is not None else self.model

    @torch.no_grad()
    def update_ema(self) -> None:
        if self.ema_model is None:
            return
        d = self.cfg.ema
        for e, p in zip(self.ema_model.parameters(), self.model.parameters()):
            e.mul_(d).add_(p.detach(), alpha=1 - d)
        if self.cfg.ema_bn == "copy":
            for e, b in zip(self.ema_model.buffers(), self.model.buffers()):
                e.copy_(b)  # BatchNorm statistics follow the training model
        self._bn_step = -1

    def bn_inputs(self) -> List[torch.Tensor]:
        """Training-like inputs that re-estimate the EMA model's BatchNorm statistics at this step:
        maps, goals and placements drawn as in training, from an RNG of (seed, step) alone, so the
        training stream is untouched and a resumed run gets the same statistics."""
        cfg = self.cfg
        rng = np.random.default_rng([cfg.seed, self.step, 0xB17])
        out = []
        for _ in range(cfg.ema_bn_batches):
            free, goal_masks = self.draw_maps(rng)
            goals = np.empty((len(free), 2), np.int64)
            for b in range(len(free)):  # the goal candidates of training's own sampling
                cells = _goal_cells(free[b], None if goal_masks is None else goal_masks[b])
                cells = np.argwhere(free[b]) if cells is None else cells
                goals[b] = cells[rng.integers(len(cells))]
            offsets = random_offsets(rng, len(free), self.shape, self.canvas)
            out.append(torch.from_numpy(features(free, goals, offsets, self.canvas)))  # (B, 3, S, S)
        return out

    @torch.no_grad()
    def refresh_ema_bn(self) -> None:
        """Re-estimate the EMA model's BatchNorm statistics for its own weights (as
        ``torch.optim.swa_utils.update_bn`` does: a cumulative average over :meth:`bn_inputs`)."""
        if self.ema_model is None or self.cfg.ema_bn != "recompute" or self._bn_step == self.step:
            return
        bns = [m for m in self.ema_model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
        momenta = [m.momentum for m in bns]
        for m in bns:
            m.reset_running_stats()
            m.momentum = None  # cumulative moving average
        self.ema_model.train()
        for x in self.bn_inputs():
            xt = x.to(self.device).to(memory_format=torch.channels_last)
            with torch.autocast(device_type=self.device.type, dtype=torch.bfloat16, enabled=self.amp):
                self.ema_model(xt)
        for m, mom in zip(bns, momenta):
            m.momentum = mom
        self.ema_model.eval()
        self._bn_step = self.step

    def state(self) -> dict:
        self.refresh_ema_bn()
        extra = {"model_train": self.model.state_dict()} if self.ema_model is not None else {}
        return {
            "model": self.eval_model.state_dict(),
            **extra,
            "model_config": self.model.cfg.to_dict(),
            "optimizer": self.opt.state_dict(),
            "step": self.step,
            "rng": {"numpy": self.rng.bit_generator.state, "torch": torch.get_rng_state()},
            "config": {**asdict(self.cfg), "world_size": self.world.world_size},
            "metrics": self.metrics[-1] if self.metrics else {},
            "machine": self.machine,
            "sessions": self.sessions,
            "schedule": self.schedule,
            "best": self.best,
        }

    def save(self) -> Path:
        """Write the checkpoint and metrics.csv atomically (rank 0 alone; the others return the path)."""
        path = self.out / "model.pt"
        if not self.world.is_writer:
            return path
        save_checkpoint(path, self.state())
        self._write_csv()
        return path

    def keep_if_best(self, m: dict) -> bool:
        """Write ``best.pt`` (the eval weights just validated, no optimizer) when ``m``'s
        learned-greedy search cost is the lowest of the run; True if it was."""
        cost = m.get("val_search_cost", float("nan"))
        if not self.world.is_writer or not np.isfinite(cost) or (self.best is not None and cost >= self.best["val_search_cost"]):
            return False
        self.best = {"step": self.step, "val_search_cost": float(cost)}
        state = self.state()
        keep = {k: state[k] for k in ("model", "model_config", "step", "config", "metrics", "machine", "sessions", "schedule", "best")}
        save_checkpoint(self.out / "best.pt", {**keep, "metrics": m, "sessions": [dict(x) for x in self.sessions], "eval_only": True})
        return True

    def _session(self, start: int, end: int) -> dict:
        """One invocation's entry of ``sessions`` (its world size when several processes ran it)."""
        return {"from": start, "to": end, **({"world_size": self.world.world_size} if self.world.distributed else {})}

    def restore(self, ckpt: dict, extend: Optional[str] = None) -> None:
        """Continue ``ckpt``. Its learning-rate schedule continues as planned; a ``--steps`` past its
        end needs ``extend``: "hold" keeps the schedule's last lr for the extra steps, "restart" starts
        a new ``lr_schedule`` segment from the peak lr at the current step (a warm restart)."""
        self.model.load_state_dict(ckpt.get("model_train", ckpt["model"]))
        if self.ema_model is not None:
            self.ema_model.load_state_dict(ckpt["model"])
        self.opt.load_state_dict(ckpt["optimizer"])
        self.step = int(ckpt["step"])
        self._bn_step = self.step  # the checkpoint's statistics are this step's
        old = config_from_dict(ckpt["config"])
        self.best = ckpt.get("best") if old.val_maps == self.cfg.val_maps else None  # figures on another set do not compare
        planned = ckpt.get("schedule") or [schedule_segment(0, old.steps, old.lr_schedule, old.lr)]
        self.schedule = extend_schedule(planned, self.step, self.cfg.steps, extend, self.cfg)
        session = self._session(self.step, self.cfg.steps)
        if self.cfg.steps > planned[-1]["to"]:
            session["extend"] = extend
        before = ckpt.get("sessions") or [{"from": 0, "to": int(ckpt["config"]["steps"])}]
        self.sessions = [dict(x) for x in before] + [session]
        if self.world.distributed:  # fresh per-rank streams from (seed, rank, step), whatever the old world size
            self.rng = np.random.default_rng(rank_seed(self.cfg.seed, self.world, self.step))
        else:  # one process: the saved stream goes on (rank 0's after a multi-process sitting), exactly
            self.rng.bit_generator.state = ckpt["rng"]["numpy"]  # as an unbroken one-process run draws
        torch.set_rng_state(ckpt["rng"]["torch"])
        csv_path = self.out / "metrics.csv"
        if csv_path.exists():
            with open(csv_path, newline="") as f:
                self.metrics = [self._parse(r) for r in csv.DictReader(f) if int(r["step"]) <= self.step]

    @staticmethod
    def _parse(row: dict) -> dict:
        return {k: (int(v) if k == "step" else float(v)) for k, v in row.items()}

    def _write_csv(self) -> None:
        if not self.metrics:
            return
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(self.metrics[0].keys()))
        w.writeheader()
        w.writerows(self.metrics)
        atomic_write_text(self.out / "metrics.csv", buf.getvalue())

    # ---- one step
    def lr_at(self, step: int) -> float:
        """The learning rate of ``step`` under this run's schedule."""
        return lr_at(self.schedule, step)

    def draw_maps(self, rng: np.random.Generator):
        """``batch_size`` training maps, bool (B, H, W), turned by ``augment``, and the goal masks
        of ``corner_goals`` (B, H, W) bool, or None with the paper's uniform goals."""
        cfg = self.cfg
        if self.pool is not None:  # one environment (the stream of earlier runs, unchanged)
            idx = rng.choice(len(self.pool), cfg.batch_size, replace=len(self.pool) < cfg.batch_size)
            free = np.stack([self.pool[i] for i in idx])
        else:  # several: each map draws its environment uniformly, then one of its maps uniformly
            envs = rng.integers(len(self.envs), size=cfg.batch_size)
            free = np.stack([self.pools[self.envs[e]][rng.integers(len(self.pools[self.envs[e]]))] for e in envs])
        if cfg.augment == "d8":
            free = np.stack([symmetry(f, int(k)) for f, k in zip(free, rng.integers(8, size=len(free)))])
        goal_masks = None
        if cfg.corner_goals > 0:
            near = rng.random(len(free)) < cfg.corner_goals
            goal_masks = np.where(near[:, None, None], self.corners[None], True)
        return free, goal_masks

    def sample_batch(self):
        """Maps, targets and features of one step (numpy; no gradient anywhere here)."""
        cfg = self.cfg
        t0 = time.perf_counter()
        free, goal_masks = self.draw_maps(self.rng)
        batch = make_targets(cfg.target, free, self.rng, cfg.corner_cutting, cfg.sparse_paths, cfg.sparse_labels, goal_masks)
        t1 = time.perf_counter()
        offsets = random_offsets(self.rng, cfg.batch_size, self.shape, self.canvas)
        x = features(free, batch.goals, offsets, self.canvas)
        t2 = time.perf_counter()
        self.timing["targets"] += t1 - t0
        self.timing["features"] += t2 - t1
        return batch, offsets, x

    def crop(self, pred: torch.Tensor, offsets: np.ndarray) -> torch.Tensor:
        H, W = self.shape
        return torch.stack([pred[i, r : r + H, c : c + W] for i, (r, c) in enumerate(offsets)])  # (B, H, W)

    def loss(self, batch: Batch, offsets: np.ndarray, x: np.ndarray):
        cfg = self.cfg
        xt = torch.from_numpy(x).to(self.device).to(memory_format=torch.channels_last)  # (B, 3, S, S)
        with torch.autocast(device_type=self.device.type, dtype=torch.bfloat16, enabled=self.amp):
            out = self.net(xt)  # (B, S, S) float32 (the output layer is float32)
        pred = self.crop(out, offsets)  # (B, H, W), cost-to-go / target_scale
        tgt = torch.from_numpy(batch.target / cfg.target_scale).to(self.device)
        mask = torch.from_numpy(batch.mask).to(self.device)
        n = mask.sum().clamp(min=1)
        main = ((pred - tgt) ** 2 * mask).sum() / n  # eq. 4, normalised by the number of target cells
        td = torch.zeros((), device=self.device)
        if cfg.target == "sparse-td" and cfg.td_lambda > 0:
            t0 = time.perf_counter()
            h = pred.detach().to(torch.float32).cpu().numpy() * cfg.target_scale  # no gradient into h~
            h_td, m_td = td_targets(h, batch, cfg.td_steps, cfg.corner_cutting)
            self.timing["td"] += time.perf_counter() - t0
            h_td = torch.from_numpy(h_td / cfg.target_scale).to(self.device)
            m_td = torch.from_numpy(m_td).to(self.device)
            td = cfg.td_lambda * ((pred - h_td) ** 2 * m_td).sum() / n  # eq. 6, same normaliser
        return main, td, pred

    def train_step(self) -> dict:
        batch, offsets, x = self.sample_batch()
        for group in self.opt.param_groups:
            group["lr"] = self.lr_at(self.step)
        t0 = time.perf_counter()
        main, td, pred = self.loss(batch, offsets, x)
        loss = main + td
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.update_ema()
        self.timing["model"] += time.perf_counter() - t0
        self.step += 1
        out = {"loss": float(main.detach()), "loss_td": float(td.detach()), "lr": self.lr_at(self.step - 1)}
        if self.rr is not None:
            self.rr.set_time("step", sequence=self.step)
            self.rr.log("train/loss", self.rr.Scalars(out["loss"]))
            if self.cfg.target == "sparse-td":
                self.rr.log("train/loss_td", self.rr.Scalars(out["loss_td"]))
        self._last = (batch, offsets, pred.detach())
        return out

    # ---- validation (Fig. 3 of the paper) and learned-greedy search cost
    def validate(self) -> dict:
        """Validation of the eval weights (the EMA's, with their own BatchNorm statistics, when on)."""
        self.refresh_ema_bn()
        model = self.eval_model
        model.eval()
        try:
            return validate(model, self.vals, self.cfg, self.device)
        finally:
            self.model.train()

    def log_images(self) -> None:
        rr = self.rr
        if rr is None:
            return
        batch, offsets, pred = self._last
        H, W = self.shape
        recording.log_map(rr, batch.free[0])
        h = pred[0].float().cpu().numpy() * self.cfg.target_scale
        tgt = np.where(batch.mask[0], batch.target[0], np.nan)
        scale = recording.shared_range({"heuristic": h, "target": tgt}, batch.free[0])  # one colour scale for both
        recording.log_field(rr, "world/heuristic", h, value_range=scale)
        recording.log_field(rr, "world/target", tgt, colormap="turbo", value_range=scale)
        rr.log("world/mask", rr.AnnotationContext([(0, "no target", (0, 0, 0, 0)), (1, "target", (214, 39, 40))]), static=True)
        rr.log("world/mask", rr.SegmentationImage(batch.mask[0].astype(np.uint8)))
        if batch.paths:
            path, label = batch.paths[0], f"{self.cfg.target} path"
        else:  # bd searches no path per step; the recording shows the optimal greedy path on its target
            h = np.where(batch.mask[0], batch.target[0], np.inf).astype(np.float64)
            path = run_search(batch.free[0], tuple(batch.starts[0]), tuple(batch.goals[0]), MODE_GREEDY, h, True, self.cfg.corner_cutting).path
            label = "optimal path to the bd goal"
        recording.log_path(rr, "world/path/target", path, label, recording.METHOD_COLORS["target"])
        recording.log_endpoints(rr, batch.starts[0], batch.goals[0])

    # ---- the loop
    def install_signal_handlers(self):
        def handler(signum, frame):
            self.stop_signal = signum

        old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
        return old

    def run(self, stop_at: Optional[int] = None) -> int:
        """Train to ``cfg.steps``, or stop cleanly at ``stop_at`` (a sitting of a longer run: the
        schedule stays the planned one); return the exit code (0, or 128 + signal on SIGINT/SIGTERM).
        A sitting that ends early records its last step as ``stopped`` in its ``sessions`` entry."""
        cfg = self.cfg
        end = cfg.steps if stop_at is None else min(int(stop_at), cfg.steps)
        old = self.install_signal_handlers()
        try:
            self.say(f"model: HeuristicNet, {count_parameters(self.model):,} parameters, device {self.device}, "
                     f"{'bfloat16 autocast' if self.amp else 'float32'}{', torch.compile (the first step compiles)' if self.compiled else ''}")
            start_step = self.step
            t_start = time.perf_counter() - (self.metrics[-1]["elapsed_s"] if self.metrics else 0.0)  # cumulative over resumes
            recent = []
            while self.step < end:
                t0 = time.perf_counter()
                out = self.train_step()
                recent.append(time.perf_counter() - t0)
                recent = recent[-20:]
                done = self.step == end
                if (self.step % cfg.eval_every == 0 or done) and self.world.is_writer:  # the other ranks go on and
                    m = {"step": self.step, **out, **self.validate(), "elapsed_s": time.perf_counter() - t_start}
                    self.metrics.append(m)
                    self.keep_if_best(m)
                    if self.rr is not None:
                        self.rr.log("train/val_mae", self.rr.Scalars(m["val_mae"]))
                        self.rr.log("train/val_search_cost", self.rr.Scalars(m["val_search_cost"]))
                        self.log_images()
                    for env in (self.envs if len(self.envs) > 1 else [None]):
                        k = "" if env is None else f"_{env}"
                        self.say(f"step {self.step}: {'' if env is None else env + ' '}validation MAE {m['val_mae' + k]:.2f} cells, "
                                 f"learned-greedy search cost {m['val_search_cost' + k]:.0f} (optimal {m['val_optimal_cost' + k]:.0f}, "
                                 f"euclid {m['val_euclid_cost' + k]:.0f})")
                if self.step % cfg.log_every == 0 or done:
                    sps = len(recent) / sum(recent)
                    eta = (cfg.steps - self.step) / sps
                    total = sum(self.timing.values())
                    share = (self.timing["targets"] + self.timing["features"] + self.timing["td"]) / total if total else 0
                    self.say(f"step {self.step}/{cfg.steps} loss {out['loss']:.5f}" + (f" td {out['loss_td']:.5f}" if cfg.target == "sparse-td" else "")
                             + f" | {sps:.2f} steps/s | ETA {format_seconds(eta)} | targets+features {100 * share:.0f}% of step time")
                if self.step % cfg.ckpt_every == 0 or done:
                    self.save()
                if any_rank(self.world, self.stop_signal is not None):  # every rank stops at the same step
                    self.sessions[-1]["stopped"] = self.step
                    path = self.save()
                    signum = int(self.stop_signal or signal.SIGTERM)
                    self.say(f"train: stopped by signal {signum} at step {self.step}; checkpoint written to {path}")
                    return 128 + signum
            if self.step < cfg.steps:
                self.sessions[-1]["stopped"] = self.step
            path = self.save()
            n = max(self.step - start_step, 1)
            self.say(f"train: done, {self.step} steps; checkpoint {path}; per step: "
                     + ", ".join(f"{k} {1e3 * v / n:.0f} ms" for k, v in self.timing.items()))
            return 0
        finally:
            for s, h in old.items():
                signal.signal(s, h)
