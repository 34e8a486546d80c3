"""Training the heuristic CNN: BD, Sparse and Sparse+TD (section 2.2 of the paper).

Per step: sample maps -> targets (Taichi BD / A* paths) -> features on a randomly placed canvas ->
CNN -> masked squared error (+ the TD term) -> Adam. Every ``eval_every`` steps: the mean absolute
error against the BD cost-to-go on fixed validation maps (the paper's Fig. 3) and the learned-greedy
search cost there. Checkpoints are written atomically every ``ckpt_every`` steps, at the end, and on
SIGINT/SIGTERM. ``best.pt`` beside ``model.pt`` holds the eval weights of the validation with the
lowest learned-greedy search cost so far (no optimizer; ``python -m train.ship RUN/best.pt`` ships it).
"""

import math
import signal
import time
from pathlib import Path
from typing import List, Optional

import numpy as np
import torch

from tkheur.core import recording, runtime
from tkheur.core.errors import FieldError
from tkheur.core.progress import LOG, format_seconds
from tkheur.grid.planning import MODE_GREEDY, run_search
from tkheur.learning.checkpoint import CheckpointError, build_model, load_checkpoint_digest
from tkheur.learning.config import TrainConfig, check_config, lr_at, make_adam, schedule_segment, torch_device, use_amp
from tkheur.learning.data import TrainingData
from tkheur.learning.distributed import World, any_rank, rank_seed, torch_device_for
from tkheur.learning.ema import EMA
from tkheur.learning.features import GOAL_SCALE, crop, features, random_offsets
from tkheur.learning.hardmaps import HardMaps
from tkheur.learning.model import HeuristicNet, count_parameters, gflops, inference_form, sized_config
from tkheur.learning.monitor import EvalWeights
from tkheur.learning.runstate import RunState, remove_stale_temp_files
from tkheur.learning.targets import Batch, make_targets, td_targets

NEIGHBOURS = ((0, 1), (1, 0), (1, 1), (1, -1))
"""Half of the 8-neighbourhood: every neighbour pair once."""


def cell_loss(d: torch.Tensor, kind: str, delta: float) -> torch.Tensor:
    """The per-cell loss of errors ``d`` (prediction - target, in target units): ``mse`` d^2 (eq. 4),
    ``l1`` |d|, or ``huber`` d^2 / 2 for |d| <= delta and delta (|d| - delta / 2) beyond."""
    if kind == "mse":
        return d * d
    if kind == "l1":
        return d.abs()
    if kind == "huber":
        a = d.abs()
        return torch.where(a <= delta, 0.5 * d * d, delta * (a - 0.5 * delta))
    raise FieldError("loss", f"unknown loss {kind!r}")


def neighbour_loss(pred: torch.Tensor, tgt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Sum over the 8-neighbour pairs (u, v) with both cells labelled of ((pred(v) - pred(u)) -
    (tgt(v) - tgt(u)))^2; pred, tgt, mask (B, H, W). The caller normalises (``--grad-loss``)."""
    H, W = pred.shape[-2:]
    total = pred.new_zeros(())
    for dr, dc in NEIGHBOURS:
        c0, c1 = max(0, -dc), W - max(0, dc)  # columns of u whose v = u + (dr, dc) is inside
        u = (slice(None), slice(0, H - dr), slice(c0, c1))
        v = (slice(None), slice(dr, H), slice(c0 + dc, c1 + dc))
        both = mask[u] * mask[v]
        diff = torch.where(both > 0, (pred[v] - pred[u]) - (tgt[v] - tgt[u]), torch.zeros_like(pred[u]))
        total = total + (diff**2 * both).sum()
    return total


def cf_loss(pred: torch.Tensor, tgt: torch.Tensor, weight: torch.Tensor, goal: torch.Tensor, cfg: TrainConfig):
    """Eq. 4's sum over the labelled cells in correction-factor units, for the cf target: the error of
    cf = goal distance / h against goal distance / cost-to-go (both in (0, 1]). ``pred``, ``tgt``,
    ``weight``: (B, H, W) in target units (weight 0 off the labels); ``goal``: (B, H, W) the goal-distance
    feature. The goal cell (cost-to-go 0) carries no factor and is left out."""
    d = goal.float() * (GOAL_SCALE / cfg.target_scale)  # (B, H, W), goal distance in target units
    on = (weight > 0) & (tgt > 0)
    want = torch.where(on, d / tgt.clamp_min(1e-6), torch.zeros_like(d))  # (B, H, W), in (0, 1]
    got = d / pred.clamp_min(1e-6)  # the head's cf: h = d / cf
    return (cell_loss(got - want, cfg.loss, cfg.huber_delta / cfg.target_scale) * weight * on).sum()


def model_config(cfg: TrainConfig):
    """The network a run of ``cfg`` trains: its size, the goal residual (or the cf head's units) and
    the goal channel's form."""
    res = GOAL_SCALE / cfg.target_scale
    if cfg.target == "cf":
        return sized_config(cfg.model_size, goal_residual=res, head="cf", goal_input=cfg.goal_feature)
    return sized_config(cfg.model_size, goal_residual=res if cfg.residual else 0.0, goal_input=cfg.goal_feature)


def warm_start(model: HeuristicNet, path) -> dict:
    """Load the eval weights of the checkpoint at ``path`` (a run's model.pt or best.pt, or a shipped
    model) into ``model`` (``--init``); return where they came from: path, sha256, step, env, target
    and the command that trained them (the model card's chain).
    CheckpointError (one line) for a missing or unreadable file or another architecture."""
    try:
        ckpt, sha256 = load_checkpoint_digest(path)
        donor = build_model(ckpt, path)  # its weights against its own architecture (float16 cast to float32)
    except CheckpointError as e:
        raise CheckpointError(f"{e}", "init") from None
    theirs, ours = donor.cfg.to_dict(), model.cfg.to_dict()
    if theirs != ours:
        diff = sorted(k for k in ours if theirs[k] != ours[k])
        raise CheckpointError(
            f"{path} has another architecture than this run builds (differs in {', '.join(diff)}; "
            f"match its residual and target_scale)",
            "init",
            "residual",
            "target_scale",
        )
    model.load_state_dict(donor.state_dict())  # copies into the model's own tensors (its channels_last layout stays)
    from tkheur.learning.config import train_command

    cfg = ckpt["config"]
    return {
        "path": str(path),
        "sha256": sha256,
        "step": int(ckpt["step"]),
        "env": cfg.get("env"),
        "target": cfg.get("target"),
        "command": train_command(cfg, ckpt.get("sessions")),
    }


class Trainer(RunState, EvalWeights):
    """One training run: owns the model, optimiser, RNG, metrics and recording of ``cfg``.

    The run's pieces live in their own modules: the maps (``tkheur.learning.data``), the EMA
    (``tkheur.learning.ema``), the checkpoint's state and its restore (:class:`RunState`), the eval
    weights and their validation (:class:`EvalWeights`) and the schedule (``tkheur.learning.config``).
    What stays here is the setup, the step, the loss and the loop.
    """

    def __init__(self, cfg: TrainConfig, rr=None, say=LOG.info, world: World = World(), load_init: bool = True):
        """``load_init=False`` skips ``cfg.init`` (a resume, whose weights come from :meth:`restore`)."""
        check_config(cfg)
        self.world = world  # rank 0 of 1 without torchrun; see tkheur.learning.distributed
        self.cfg, self.rr = cfg, rr if world.is_writer else None
        self.say = say if world.is_writer else (lambda *_: None)
        self.out = Path(cfg.out)
        self.device = torch_device_for(world, cfg.device) if world.distributed else torch_device(cfg.device)
        self.machine = {**runtime.machine_info(), "torch_device": str(self.device)}
        self.sessions = [self._session(0, cfg.steps)]  # one entry per invocation; --resume appends one
        self.schedule = [schedule_segment(0, cfg.steps, cfg.lr_schedule, cfg.lr, cfg.warmup)]  # lr segments; see lr_at
        self.best: Optional[dict] = None  # {"step", "val_search_cost", "val_search_ratio"} of best.pt
        self.best_ckpt: Optional[dict] = None  # best.pt's content, carried in model.pt (RunState.restore_best)
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)  # the same initial weights on every rank
        self.rng = np.random.default_rng(rank_seed(cfg.seed, world))  # each rank draws its own maps and targets
        mcfg = model_config(cfg)
        self.model = HeuristicNet(mcfg).to(self.device).to(memory_format=torch.channels_last)
        self.init: Optional[dict] = None  # --init: where the starting weights came from (saved, for the card)
        if cfg.init and load_init:
            self.init = warm_start(self.model, cfg.init)
            self.say(
                f"init: weights of {cfg.init} (step {self.init['step']}, {self.init['env']} {self.init['target']}, "
                f"sha256 {self.init['sha256'][:12]})"
            )
        self.teacher = load_teacher(cfg, self.device) if cfg.teacher else None  # (module, cells per output unit)
        if self.teacher is not None:
            self.say(f"teacher: {cfg.teacher}, its heuristic map a dense target of weight {cfg.teacher_weight}")
        if world.distributed and self.device.type == "cuda":  # BatchNorm statistics over the global batch
            self.model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(self.model)
        self.ema = EMA(self.model, cfg.ema, cfg.ema_bn) if cfg.ema > 0 else None
        self.amp = use_amp(cfg, self.device)
        self.opt = make_adam(self.model.parameters(), cfg)
        self.net, self.compiled = training_module(self.model, cfg, world, self.device)
        self.step = 0
        self.metrics: List[dict] = []
        self.stop_signal: Optional[int] = None
        if world.is_writer:
            remove_stale_temp_files(self.out)
        self.data = TrainingData(cfg, self.say, with_validation=world.is_writer)
        for name in ("envs", "pools", "vals", "shape", "canvas"):  # the run's maps, as the data drew them
            setattr(self, name, getattr(self.data, name))
        self.timing = {"targets": 0.0, "features": 0.0, "model": 0.0, "td": 0.0}
        self.hardmaps: Optional[HardMaps] = None  # --hard-maps: the train maps' scoring (tkheur.learning.hardmaps)
        self.hard_row: dict = {}  # the last scoring's figures, for the next metrics row
        if cfg.hard_maps > 0:
            self.timing["hard"] = 0.0
            self.hardmaps = start_hard_maps(self.data, cfg, world, self.say)

    # ---- one step
    def lr_at(self, step: int) -> float:
        """The learning rate of ``step`` under this run's schedule."""
        return lr_at(self.schedule, step)

    def reach_at(self, step: int):
        """The curriculum's reach in cells at ``step`` (None: off, or past its end)."""
        cfg = self.cfg
        if cfg.curriculum <= 0 or step >= cfg.curriculum:
            return None
        return math.hypot(*self.shape) * (cfg.curriculum_start + (1.0 - cfg.curriculum_start) * step / cfg.curriculum)

    def draw_maps(self, rng: np.random.Generator):
        """One step's maps, goal, start and visit masks (:meth:`tkheur.learning.data.TrainingData.draw_maps`)."""
        return self.data.draw_maps(rng)

    def sample_batch(self):
        """Maps, targets and features of one step (numpy; no gradient anywhere here)."""
        cfg = self.cfg
        t0 = time.perf_counter()
        free, goal_masks, start_masks, visit_masks = self.draw_maps(self.rng)
        batch = make_targets(
            cfg.target, free, self.rng, cfg.corner_cutting, paths=cfg.sparse_paths, labels=cfg.sparse_labels,
            goal_masks=goal_masks, start_masks=start_masks, reach=self.reach_at(self.step),
        )  # fmt: skip
        if visit_masks is not None:  # --visit-weight: the cells the learned search closed weigh more
            batch = batch._replace(weight=(1.0 + cfg.visit_weight * visit_masks).astype(np.float32))
        t1 = time.perf_counter()
        offsets = random_offsets(self.rng, cfg.batch_size, self.shape, self.canvas)
        x = features(free, batch.goals, offsets, self.canvas)
        t2 = time.perf_counter()
        self.timing["targets"] += t1 - t0
        self.timing["features"] += t2 - t1
        return batch, offsets, x

    def loss(self, batch: Batch, offsets: np.ndarray, x: np.ndarray):
        cfg = self.cfg
        xt = torch.from_numpy(x).to(self.device).to(memory_format=torch.channels_last)  # (B, 3, S, S)
        with torch.autocast(device_type=self.device.type, dtype=torch.bfloat16, enabled=self.amp):
            out = self.net(xt)  # (B, S, S) float32 (the output layer is float32)
        pred = crop(out, offsets, self.shape)  # (B, H, W), cost-to-go / target_scale
        tgt = torch.from_numpy(batch.target / cfg.target_scale).to(self.device)
        mask = torch.from_numpy(batch.mask).to(self.device)
        n = mask.sum().clamp(min=1)
        weight = mask if batch.weight is None else mask * torch.from_numpy(batch.weight).to(self.device)  # (B, H, W)
        if cfg.target == "cf":
            main = cf_loss(pred, tgt, weight, crop(xt[:, 2], offsets, self.shape), cfg) / n
        else:  # eq. 4 (mse), / target cells
            main = (cell_loss(pred - tgt, cfg.loss, cfg.huber_delta / cfg.target_scale) * weight).sum() / n
        if cfg.grad_loss > 0:
            main = main + cfg.grad_loss * neighbour_loss(pred, tgt, mask) / n
        if self.teacher is not None:
            main = main + cfg.teacher_weight * self.teacher_loss(xt, offsets, pred, batch.free)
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

    def teacher_loss(self, xt: torch.Tensor, offsets: np.ndarray, pred: torch.Tensor, free: np.ndarray) -> torch.Tensor:
        """Mean squared error between ``pred`` (B, H, W) and the teacher's heuristic map on the same
        features ``xt`` (B, 3, S, S), over the free cells ``free`` (B, H, W), in target units."""
        net, cells_per_unit = self.teacher
        with torch.no_grad(), torch.autocast(device_type=self.device.type, dtype=torch.bfloat16, enabled=self.amp):
            t = crop(net(xt), offsets, self.shape).float()  # (B, H, W), teacher's units
        t = t * (cells_per_unit / self.cfg.target_scale)  # (B, H, W), this run's units
        m = torch.from_numpy(free).to(self.device).float()  # (B, H, W)
        return ((pred - t) ** 2 * m).sum() / m.sum().clamp(min=1)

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

    # ---- the loop
    def request_stop(self, signum: int = int(signal.SIGTERM)) -> None:
        """Ask the loop to stop after the current step, write its checkpoint and return ``128 + signum``
        (what a signal handler of the entry point calls; safe to call from one)."""
        self.stop_signal = int(signum)

    def run(self, stop_at: Optional[int] = None) -> int:
        """Train to ``cfg.steps``, or stop cleanly at ``stop_at`` (a sitting of a longer run: the
        schedule stays the planned one); return the exit code (0, or 128 + signal after :meth:`request_stop`).
        A sitting that ends early records its last step as ``stopped`` in its ``sessions`` entry."""
        cfg = self.cfg
        end = cfg.steps if stop_at is None else min(int(stop_at), cfg.steps)
        precision = "bfloat16 autocast" if self.amp else "float32"
        compiled = ", torch.compile (the first step compiles)" if self.compiled else ""
        self.say(
            f"model: HeuristicNet ({cfg.model_size}), {count_parameters(self.model):,} parameters, "
            f"{gflops(self.model, *self.canvas):.2f} GFLOP at {self.canvas[0]}x{self.canvas[1]}, device {self.device}, "
            f"{precision}{compiled}"
        )
        start_step = self.step
        if self.step == 0 and self.init is not None and self.hardmaps is not None:  # trained weights: score now
            self.hard_row = self.rescore_hard_maps()
        t_start = time.perf_counter() - (self.metrics[-1]["elapsed_s"] if self.metrics else 0.0)  # over resumes
        recent = []
        while self.step < end:
            t0 = time.perf_counter()
            out = self.train_step()
            recent = (recent + [time.perf_counter() - t0])[-20:]
            done = self.step == end
            if self.hardmaps is not None and self.step % cfg.hard_every == 0 and self.step < cfg.steps:
                self.hard_row = self.rescore_hard_maps()  # (none after the last step)
            if (self.step % cfg.eval_every == 0 or done) and self.world.is_writer:  # the other ranks go on
                self.validate_and_report(out, time.perf_counter() - t_start)
            if self.step % cfg.log_every == 0 or done:
                self.say(progress_line(self.step, cfg, out, recent, self.timing))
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
        per_step = ", ".join(f"{k} {1e3 * v / max(self.step - start_step, 1):.0f} ms" for k, v in self.timing.items())
        self.say(f"train: done, {self.step} steps; checkpoint {path}; per step: {per_step}")
        return 0

    def validate_and_report(self, out: dict, elapsed_s: float) -> dict:
        """Validate this step's eval weights, keep ``best.pt`` if they are the best so far, and log the
        metrics row (``metrics.csv``, the recording, the progress lines); return the row."""
        m = {"step": self.step, **out, **self.validate(), **self.hard_row, "elapsed_s": elapsed_s}
        self.metrics.append(m)
        self.keep_if_best(m)
        if self.rr is not None:
            self.rr.log("train/val_mae", self.rr.Scalars(m["val_mae"]))
            self.rr.log("train/val_search_cost", self.rr.Scalars(m["val_search_cost"]))
            log_training_images(self.rr, self._last, self.cfg)
        for line in validation_lines(m, self.step, self.envs, self.cfg.monitor_cap):
            self.say(line)
        return m


def load_teacher(cfg: TrainConfig, device: torch.device):
    """(the eval-mode network of checkpoint ``cfg.teacher``, cells per unit of its output) for a
    distillation; CheckpointError (field ``teacher``) for a missing or unreadable file."""
    try:
        ckpt = load_checkpoint_digest(cfg.teacher)[0]
        net = build_model(ckpt, cfg.teacher)
    except CheckpointError as e:
        raise CheckpointError(f"{e}", "teacher") from None
    scale = float(ckpt["config"].get("target_scale", 100.0))
    net = inference_form(net).to(device).to(memory_format=torch.channels_last)
    for p in net.parameters():
        p.requires_grad_(False)
    return net, scale


def training_module(model: HeuristicNet, cfg: TrainConfig, world: World, device: torch.device):
    """(the module the loss runs, whether it is compiled): DDP over the ranks (it averages the
    gradients and broadcasts rank 0's BatchNorm buffers at each forward), or the model itself in one
    process; ``torch.compile`` of it for long runs (the training forward only: validation and export
    use the model)."""
    net = model
    if world.distributed:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    compiled = cfg.compile == "on" or (cfg.compile == "auto" and cfg.steps >= 1000)
    return (torch.compile(net) if compiled else net), compiled


def start_hard_maps(data: TrainingData, cfg: TrainConfig, world: World, say) -> HardMaps:
    """The train maps' scoring of ``--hard-maps`` (one process only), after optimal-greedy on each."""
    if world.distributed:
        raise FieldError("hard_maps", "runs in one process (the scoring of the train maps is not shared between ranks)")
    t0 = time.perf_counter()
    hardmaps = HardMaps(data.pool, data.envs[0], cfg)
    say(
        f"hard maps: optimal-greedy on {len(data.pool)} train maps in {time.perf_counter() - t0:.1f} s; "
        f"{100 * cfg.hard_maps:.0f}% of each batch from the hardest {100 * cfg.hard_top:.0f}% every "
        f"{cfg.hard_every} steps"
    )
    return hardmaps


def validation_lines(m: dict, step: int, envs, monitor_cap: int) -> List[str]:
    """The progress lines of one validation row ``m``: one per env of a multi-environment run."""
    lines = []
    for env in envs if len(envs) > 1 else [None]:
        k, name = ("", "") if env is None else (f"_{env}", env + " ")
        capped = int(m.get("val_capped" + k, 0))
        note = f"; {capped} search{'' if capped == 1 else 'es'} stopped at {monitor_cap:,} expansions, so it reads low"
        lines.append(
            f"step {step}: {name}validation MAE {m['val_mae' + k]:.2f} cells, learned-greedy search cost "
            f"{m['val_search_cost' + k]:.0f} (optimal {m['val_optimal_cost' + k]:.0f}, euclid "
            f"{m['val_euclid_cost' + k]:.0f})" + (note if capped else "")
        )
    return lines


def progress_line(step: int, cfg: TrainConfig, out: dict, recent: List[float], timing: dict) -> str:
    """The progress line of a step: loss, steps per second over ``recent`` steps, ETA, target share."""
    sps = len(recent) / sum(recent)
    total = sum(timing.values())
    share = (timing["targets"] + timing["features"] + timing["td"]) / total if total else 0
    td = f" td {out['loss_td']:.5f}" if cfg.target == "sparse-td" else ""
    return (
        f"step {step}/{cfg.steps} loss {out['loss']:.5f}{td} | {sps:.2f} steps/s | "
        f"ETA {format_seconds((cfg.steps - step) / sps)} | targets+features {100 * share:.0f}% of step time"
    )


def log_training_images(rr, last, cfg: TrainConfig) -> None:
    """The recording's view of the last step's first map: its heuristic, target and a path on it."""
    batch, offsets, pred = last
    h = pred[0].float().cpu().numpy() * cfg.target_scale
    if batch.paths:
        path, label = batch.paths[0], f"{cfg.target} path"
    else:  # bd searches no path per step; the recording shows the optimal greedy path on its target
        h = np.where(batch.mask[0], batch.target[0], np.inf).astype(np.float64)
        start, goal = tuple(batch.starts[0]), tuple(batch.goals[0])
        path = run_search(batch.free[0], start, goal, MODE_GREEDY, h, corner_cutting=cfg.corner_cutting).path
        label = "optimal path to the bd goal"
    recording.log_training_map(
        rr, batch.free[0], h, batch.target[0], batch.mask[0], path, label, batch.starts[0], batch.goals[0]
    )
