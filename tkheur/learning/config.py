"""The training run's configuration: one dataclass, its checks, presets, and the pieces that follow
from it alone (device, mixed precision, the optimiser, the learning-rate schedule).

Saved in every checkpoint (``config``), so that eval and ``--resume`` rebuild a run from it.
"""

import math
import shlex
from dataclasses import dataclass, fields
from typing import List, Optional

import torch

from tkheur.core import runtime
from tkheur.core.errors import FieldError
from tkheur.grid.maps import parse_envs
from tkheur.learning.model import GOAL_INPUTS, SIZES, size_multiple, sized_config
from tkheur.learning.targets import DENSE_TARGETS, SPARSE_LABELS, TARGETS


@dataclass
class TrainConfig:
    """Everything a training run depends on; saved in every checkpoint."""

    env: str = "forest"
    """Environment type: one of the 8 of the dataset, a comma list of them, or all (one model for
    several; each map of a batch draws its environment uniformly, then a map of it uniformly). The
    generated families (random, rooms, maze, game, street; tkheur.grid.families) may join the list,
    and general names the 8 and the 5 together: a model of any map."""
    target: str = "bd"
    """Training target: bd (dense backward Dijkstra), sparse (A* paths), sparse-td (sparse + TD) or cf
    (BD's labels learned as a correction factor over the straight line, cf = goal distance / cost-to-go
    in (0, 1], by the cf head: a target that does not grow with the map)."""
    steps: int = 1500
    """Optimiser steps (the default fits the CPU budget; --preset paper runs 10,000)."""
    batch_size: int = 32
    """Maps per step."""
    lr: float = 0.002
    """Adam learning rate (the paper uses 0.01; 0.002 with the cosine decay learns faster on CPU budgets)."""
    beta1: float = 0.9
    """Adam beta1."""
    beta2: float = 0.999
    """Adam beta2."""
    lr_schedule: str = "cosine"
    """constant (the paper) or cosine (decay to 1% of lr over the run)."""
    warmup: int = 0
    """Steps of a linear learning-rate warmup at the start of the run (0 = off, the paper): step t
    below it trains at (t + 1) / warmup of the schedule's lr, which spares a fine-tune (--init) the
    full-size first updates of Adam's fresh moments. The schedule itself is unchanged (the cosine
    spans the whole run)."""
    seed: int = 0
    """Seed of the map sampling, the targets, the placements and the weights."""
    device: str = "auto"
    """Torch device for the CNN: auto, cpu or cuda (the Taichi kernels run on the CPU)."""
    out: str = "runs/forest"
    """Folder for model.pt, metrics.csv and the default recording."""
    data_dir: Optional[str] = None
    """Dataset folder (<env>/train/<n>.png); None means $TKHEUR_DATA, and without it generated maps."""
    generated_maps: int = 800
    """Size of the generated training pool when there is no dataset."""
    canvas: int = 224
    """Input side: maps are placed at random on this canvas (padding = obstacles)."""
    target_scale: float = 100.0
    """The CNN predicts cost-to-go / target_scale (cells)."""
    goal_feature: str = "linear"
    """How the encoder sees the goal-distance channel: linear (distance / 100 cells, as given) or
    bounded (d / (1 + d), in [0, 1) on a map of any size)."""
    residual: bool = True
    """Add the goal-distance feature to the CNN's output (it learns the detour over the straight line)."""
    sparse_paths: int = 1
    """A* searches per map for sparse targets, all to the map's one goal (the paper's 1)."""
    sparse_labels: str = "path"
    """Cells a sparse A* search labels: path (its path, the paper) or closed (run backward from the
    goal, every vertex it closed: exact cost-to-go, still no whole-map search)."""
    loss: str = "mse"
    """Per-cell loss on the targets: mse (the paper's eq. 4), l1, or huber (squared within
    huber_delta cells of the target, linear beyond: a few large errors, e.g. behind a trap's wall,
    weigh less against the many small ones)."""
    huber_delta: float = 2.0
    """Cells at which the huber loss turns from squared to linear."""
    grad_loss: float = 0.0
    """Weight of a loss term on neighbour differences (0 = off, the paper): the squared error of
    pred(v) - pred(u) against target(v) - target(u) over the 8-neighbour pairs whose cells both carry
    a target, normalised like eq. 4. Greedy search follows how h orders neighbours, not its level."""
    td_steps: int = 3
    """TD sweeps for sparse-td (the paper's 3)."""
    td_lambda: float = 0.001
    """Weight of the TD term (the paper's 0.001)."""
    eval_every: int = 100
    """Validation MAE and search cost every this many steps (and at the end)."""
    ckpt_every: int = 100
    """Checkpoint every this many steps (and at the end)."""
    log_every: int = 10
    """Progress line every this many steps."""
    val_maps: int = 20
    """Fixed monitoring maps: the first ones of the selection split (or of the validation split without
    it), or generated."""
    selection: bool = True
    """Hold out the selection split (the last tenth of each env's train maps, train/720-799.png) from
    training and monitor on it, so best.pt is picked on maps no run trains on and the validation split
    stays for the report; false: train on all the train maps and monitor on validation (runs before
    the split)."""
    pick: str = "ratio"
    """What best.pt is picked on: ratio, learned-greedy's search cost over optimal-greedy's on the
    monitored maps, averaged over the run's sources (envs and families) so that each weighs the same;
    cost, the mean of their search costs, where the costliest source dominates (runs before this field).
    One source gives the same pick either way."""
    monitor_cap: int = 200_000
    """Expansions at which a monitoring search (validation, and the scoring of --hard-maps) stops and
    counts this many; 0 = no cap. A capped map reads low, so where maps hit it (val_capped) best.pt
    cannot tell them apart; 0 lets it see a trap env's heavy tail. It may change on --resume."""
    corner_cutting: bool = True
    """Edge rule of the grid (see the protocol)."""
    threads: int = 0
    """Torch CPU threads; 0 means all cores."""
    ema: float = 0.0
    """Decay of the exponential moving average of the weights that validation, checkpoints and eval
    use (0 = off: use the raw weights). It smooths the step-to-step swings of greedy search cost."""
    ema_bn: str = "recompute"
    """BatchNorm statistics of the EMA model: recompute (re-estimated for the EMA weights on
    ema_bn_batches training-like batches before each validation and checkpoint) or copy (the raw
    model's, which belong to other weights)."""
    ema_bn_batches: int = 4
    """Batches of batch_size maps that re-estimate the EMA model's BatchNorm statistics."""
    augment: str = "none"
    """none (the paper) or d8: each training map is turned by a random one of the grid's 8 symmetries
    (flips and transposes keep 8-connected costs); square maps only."""
    corner_goals: float = 0.0
    """Share of training maps whose goal is drawn near a map corner, where eval puts it (0 = the
    paper's uniform goals over free cells)."""
    corner_box: int = 20
    """Side in cells of the square at each corner that corner_goals draws from."""
    hard_maps: float = 0.0
    """Share of each batch drawn from the train maps on which the eval model's greedy search is
    worst (0 = off, the paper: every map uniformly). Every hard_every steps the eval model runs the
    protocol's query on every train map, and the hard_top share with the highest ratio of
    learned-greedy's search cost to optimal-greedy's becomes the pool these maps come from. One
    environment, one process."""
    hard_every: int = 200
    """Steps between the scorings of the train maps for hard_maps (the first at this step)."""
    hard_top: float = 0.25
    """Share of the train maps, the highest search-cost ratios, that hard_maps draws from."""
    hard_starts: bool = False
    """With hard_maps: each hard map of a batch takes the protocol's goal. With sparse targets its
    A* paths also start from cells that the eval model's greedy search closed on it at the last
    scoring, the states the learned search visits (as SaIL trains on them); with bd targets its
    dense labels are the cost-to-go to that goal. The other maps draw as before."""
    visit_weight: float = 0.0
    """With hard_starts: extra loss weight on the cells that the eval model's greedy search closed
    on each hard map at the last scoring (0 = off, the paper's plain mean): each such labelled cell
    counts 1 + visit_weight times in eq. 4's sum (the normaliser stays the labelled-cell count).
    The states the learned search visits, the pockets it floods, weigh more (as SaIL trains on
    them); with bd targets they are all labelled."""
    model_size: str = "paper"
    """The network's size: paper (the paper's channels, 1.1 GFLOP at 224x224), small (half the
    channels of every layer, 0.28 GFLOP) or fast (4 x 4 blocks folded into channels, two modules each
    way, 0.17 GFLOP); the two students train best with a teacher (``tkheur.learning.model.SIZES``)."""
    teacher: str = ""
    """Checkpoint whose heuristic map is a dense target beside the usual labels ('' = off): a
    distillation. Every free cell of each map counts, with weight teacher_weight; its units follow
    the teacher's own target_scale."""
    teacher_weight: float = 1.0
    """With teacher: the weight of its term (mean squared error over the free cells, in target units)."""
    init: str = ""
    """Checkpoint whose eval weights start the run ('' = random weights, the paper): a warm start,
    fine-tuning a run's model.pt or best.pt, or a shipped model, e.g. a Sparse model under the
    Sparse+TD loss. Its architecture must match this run's (--residual, --target-scale); the
    optimiser, the schedule and the step count start fresh. With hard_maps the train maps are
    scored once before the first step, as the weights are already trained."""
    curriculum: int = 0
    """Steps of a distance curriculum (0 = off, the paper): at step t below it, the labels reach
    r(t) = D * (curriculum_start + (1 - curriculum_start) * t / curriculum) cells from the goal in
    straight-line distance, D the map's diagonal. Sparse targets draw every A* start within r(t)
    of the goal; BD targets keep only the labels within r(t)."""
    curriculum_start: float = 0.1
    """Share of the map's diagonal that curriculum's reach starts from."""
    amp: str = "auto"
    """bfloat16 autocast for the CNN's forward/backward: on, off, or auto (on where the CPU has
    AVX512-BF16/AMX, or on CUDA). The heuristic output layer stays float32."""
    compile: str = "auto"
    """torch.compile the CNN for the training step: on, off, or auto (on for runs of 1,000 steps or more,
    where its 30-45 s of compilation pays back; measured 1.36x on the step, python -m train.bench --step-options)."""
    preset: str = "default"
    """default (CPU budget) or paper (10,000 steps of batch 32, constant lr)."""


EMA_BN = ("recompute", "copy")
AUGMENTS = ("none", "d8")
LOSSES = ("mse", "l1", "huber")
EXTEND = ("restart", "hold", "anneal")
PICKS = {"ratio": "val_search_ratio", "cost": "val_search_cost"}
"""``pick``'s values and the metric of each that ``best.pt`` minimises."""
MONITOR_FIELDS = ("val_maps", "monitor_cap", "pick")
"""The fields of the monitor (what validation measures; monitor_cap also bounds the --hard-maps
scoring, and so which maps the pool holds): ``--resume`` may change them, and ``best.pt`` then
restarts on the new monitor."""

CADENCE_FIELDS = ("eval_every", "ckpt_every", "log_every")
"""How often a run validates, checkpoints and reports: ``--resume`` may change them too (say, denser
validation late in a long run, where the learning rate is low). They leave the training stream
alone (validation draws from its own RNG), so ``best.pt`` keeps its figures."""

RESUMABLE_FIELDS = MONITOR_FIELDS + CADENCE_FIELDS
"""The config fields a ``--resume`` may set; the sitting's ``sessions`` entry records each change."""

PRESETS = {
    "default": {},
    "paper": {"steps": 10000, "batch_size": 32, "lr": 0.01, "lr_schedule": "constant", "residual": False, "amp": "off"},
}


POSITIVE_INTS = ("steps", "batch_size", "sparse_paths", "eval_every", "ckpt_every", "log_every", "val_maps")
POSITIVE_INTS += ("generated_maps", "ema_bn_batches", "hard_every", "corner_box")
"""Fields that must be integers >= 1."""
SHARES = {
    "corner_goals": (0.0, True),
    "hard_maps": (0.0, True),
    "hard_top": (0.0, False),
    "curriculum_start": (0.0, False),
}
"""Fields that must be a share in [0, 1] (True: 0 allowed) or (0, 1]."""


def choices() -> dict:
    """{field: (the noun of its error, the values it accepts)} for the fields that take one of a set."""
    auto = ("auto", "on", "off")
    return {
        "target": ("target", TARGETS), "lr_schedule": ("schedule", ("constant", "cosine")),
        "device": ("device", runtime.DEVICES), "preset": ("preset", PRESETS), "loss": ("loss", LOSSES),
        "sparse_labels": ("value", SPARSE_LABELS), "amp": ("value", auto), "compile": ("value", auto),
        "ema_bn": ("value", EMA_BN), "augment": ("value", AUGMENTS), "model_size": ("size", tuple(SIZES)),
        "goal_feature": ("value", GOAL_INPUTS), "pick": ("value", PICKS),
    }  # fmt: skip


def canvas_multiple(cfg: TrainConfig) -> int:
    """The multiple that a run's canvases have as sides: that of its model size (``size_multiple``)."""
    return size_multiple(sized_config(cfg.model_size))


def check_config(cfg: TrainConfig) -> None:
    """Raise FieldError naming the first bad field: values out of range, then options that need others."""
    parse_envs(cfg.env, families=True)  # the one-line env error
    for name, (noun, allowed) in choices().items():
        if getattr(cfg, name) not in allowed:
            raise FieldError(name, f"unknown {noun} {getattr(cfg, name)!r}; choose from {', '.join(allowed)}")
    for name in POSITIVE_INTS:
        v = getattr(cfg, name)
        if not isinstance(v, int) or v < 1:
            raise FieldError(name, f"must be a positive integer, got {v!r}")
    for name, (low, closed) in SHARES.items():
        v = getattr(cfg, name)
        if not ((low <= v if closed else low < v) and v <= 1.0):
            raise FieldError(name, f"must be a share in {'[' if closed else '('}0, 1], got {v}")
    _check_numbers(cfg)
    _check_needs(cfg)


def _check_numbers(cfg: TrainConfig) -> None:
    """The numeric fields that are no count, choice or share."""
    if not (cfg.lr > 0 and math.isfinite(cfg.lr)):
        raise FieldError("lr", f"must be a positive number, got {cfg.lr}")
    if not isinstance(cfg.warmup, int) or not (0 <= cfg.warmup < cfg.steps):
        raise FieldError("warmup", f"must be an integer in [0, steps) (0 = off), got {cfg.warmup!r}", "steps")
    if cfg.canvas < 8 or cfg.canvas % 8:
        raise FieldError("canvas", f"must be a positive multiple of 8, got {cfg.canvas}")
    if not (0.0 <= cfg.ema < 1.0):
        raise FieldError("ema", f"must be in [0, 1), got {cfg.ema}")
    if not (cfg.huber_delta > 0 and math.isfinite(cfg.huber_delta)):
        raise FieldError("huber_delta", f"must be a positive number of cells, got {cfg.huber_delta}")
    for name in ("grad_loss", "visit_weight", "teacher_weight"):
        v = getattr(cfg, name)
        if not (math.isfinite(v) and v >= 0):
            raise FieldError(name, f"must be a finite weight >= 0 (0 = off), got {v}")
    if cfg.td_steps < 0 or cfg.td_lambda < 0:
        why = f"td_steps and td_lambda must be >= 0, got {cfg.td_steps} and {cfg.td_lambda}"
        raise FieldError("td_steps", why, "td_steps", "td_lambda")
    for name, off in (("curriculum", "off"), ("monitor_cap", "no cap")):
        v = getattr(cfg, name)
        if not isinstance(v, int) or v < 0:
            raise FieldError(name, f"must be an integer >= 0 (0 = {off}), got {v!r}")


def _check_needs(cfg: TrainConfig) -> None:
    """The options that need another one, or rule one out."""
    if cfg.hard_starts and cfg.hard_maps <= 0:
        raise FieldError("hard_starts", "needs hard_maps (the hard maps are where its starts come from)", "hard_maps")
    if cfg.visit_weight > 0 and not cfg.hard_starts:
        why = "needs hard_starts true (the hard maps' searches are the visited cells)"
        raise FieldError("visit_weight", why, "hard_starts")
    if cfg.hard_maps > 0 and len(parse_envs(cfg.env, families=True)) > 1:
        raise FieldError("hard_maps", f"needs one environment, got env {cfg.env}", "env")
    if cfg.target == "cf" and (cfg.teacher or cfg.grad_loss > 0):
        raise FieldError(
            "target", "cf learns a correction factor; teacher and grad_loss are for cost targets", "teacher"
        )
    if cfg.curriculum > 0 and cfg.sparse_labels != "path" and cfg.target not in DENSE_TARGETS:
        why = f"draws the starts of path labels; sparse_labels is {cfg.sparse_labels}"
        raise FieldError("curriculum", why, "sparse_labels")


def make_adam(params, cfg: "TrainConfig") -> torch.optim.Optimizer:
    """Adam with the config's lr and betas; the fused kernel where this torch has it (the same update,
    1.08x faster on the step here), else the default."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=cfg.lr, betas=(cfg.beta1, cfg.beta2), fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=cfg.lr, betas=(cfg.beta1, cfg.beta2))


def cpu_has_bf16() -> bool:
    """True if this CPU advertises native bfloat16 arithmetic (AVX512-BF16 or AMX)."""
    flags = runtime.cpuinfo_field("flags").split()
    return "avx512_bf16" in flags or "amx_bf16" in flags


def use_amp(cfg: TrainConfig, device: torch.device) -> bool:
    if cfg.amp == "auto":
        return device.type == "cuda" or cpu_has_bf16()
    return cfg.amp == "on"


LEGACY = {"selection": False, "pick": "cost"}
"""What a field meant in a config saved before it existed, where that is not its default."""


def config_from_dict(d: dict) -> TrainConfig:
    """The config of a saved dict (a checkpoint's); a field it lacks takes its :data:`LEGACY` value,
    else its default."""
    known = {f.name for f in fields(TrainConfig)}
    return TrainConfig(**{**LEGACY, **{k: v for k, v in d.items() if k in known}})


def torch_device(device: str) -> torch.device:
    if device == "cuda" and not torch.cuda.is_available():
        raise FieldError("device", "'cuda' was asked for but torch sees no CUDA device on this machine")
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def schedule_segment(start: int, end: int, kind: str, lr: float, warmup: int = 0) -> dict:
    """One segment of a run's learning-rate schedule: steps [start, end), constant or cosine from
    ``lr``, its first ``warmup`` steps scaled linearly up to it (the key only when there is one)."""
    seg = {"from": int(start), "to": int(end), "kind": kind, "lr": float(lr)}
    return {**seg, "warmup": int(warmup)} if warmup > 0 else seg


def lr_at(schedule: List[dict], step: int) -> float:
    """The learning rate of ``step``: from the last segment of ``schedule`` that starts at or before it
    (constant, or a cosine from the segment's lr down to 1% of it over the segment)."""
    seg = next((g for g in reversed(schedule) if g["from"] <= step), schedule[0])
    k = max(step - seg["from"], 0)  # steps into the segment
    ramp = min((k + 1) / seg["warmup"], 1.0) if seg.get("warmup") else 1.0
    if seg["kind"] == "constant":
        return seg["lr"] * ramp
    t = min(k / max(seg["to"] - seg["from"], 1), 1.0)
    return seg["lr"] * ramp * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * t)))


def extend_schedule(
    schedule: List[dict], step: int, steps: int, extend: Optional[str], cfg: "TrainConfig"
) -> List[dict]:
    """The schedule of a run resumed at ``step`` towards ``steps``: unchanged when ``steps`` is within
    it; past its end, "hold" keeps its last lr and "restart" starts a new ``cfg.lr_schedule`` segment
    from ``cfg.lr`` at ``step``. "anneal" (before or past the end) replaces the rest of the schedule
    with a cosine from the lr in force at ``step`` down to 1% of it at ``steps``: a long run ended
    early. Anything else past the end is a ValueError (never a silent restart)."""
    schedule = [dict(x) for x in schedule]
    end = schedule[-1]["to"]
    if extend == "anneal":  # a cosine from the lr in force at ``step`` to ``steps``, before or past ``end``
        if steps <= step:
            raise FieldError("steps", f"anneal needs a steps after the run's step {step}, got {steps}", "steps")
        return [seg for seg in schedule if seg["from"] < step] + [
            schedule_segment(step, steps, "cosine", lr_at(schedule, step))
        ]
    if steps <= end:
        return schedule
    if extend is None:
        raise FieldError(
            "steps",
            f"{steps} runs past the end of the run's learning-rate schedule "
            f"(step {end}); pass extend_schedule hold (keep its last lr) or restart (a new "
            f"{cfg.lr_schedule} segment from lr {cfg.lr:g})",
            "extend_schedule",
        )
    if extend == "hold":
        return schedule + [schedule_segment(end, steps, "constant", lr_at(schedule, end))]
    if extend == "restart":  # earlier segments keep their shape; the new one takes over at ``step``
        return [seg for seg in schedule if seg["from"] < step] + [
            schedule_segment(step, steps, cfg.lr_schedule, cfg.lr)
        ]
    raise FieldError("extend_schedule", f"expected {' or '.join(EXTEND)}, got {extend!r}")


def session_stops(sessions):
    """``sessions`` with each sitting's stop made explicit: a sitting killed before it could record
    ``stopped`` (a lost session, a crash) stopped where the next sitting began, at its last checkpoint."""
    if not sessions:
        return sessions
    out = [dict(x) for x in sessions]
    for s, nxt in zip(out, out[1:]):
        if s.get("stopped") is None and nxt["from"] < s["to"]:
            s["stopped"] = nxt["from"]
    return out


def train_command(config: dict, sessions=None) -> str:
    """The ``python -m train`` command line that reproduces ``config`` (non-default flags only).

    With ``sessions`` (a checkpoint's list of ``{"from", "to"}`` steps, one per invocation), a run
    that was resumed reads as its first command followed by its ``--resume`` commands. A resume that
    changed the monitor or a cadence records the field (``val_maps``, ``monitor_cap``, ``eval_every``,
    ...) and its earlier value (``val_maps_before``, ...): the first command gets the value it ran
    with, and that resume its flag.
    """
    defaults = TrainConfig()
    first = {**LEGACY, **config}
    sessions = session_stops(sessions)
    if sessions and len(sessions) > 1:
        first["steps"] = sessions[0]["to"]
        for k in RESUMABLE_FIELDS:
            changed = [x for x in sessions[1:] if k + "_before" in x]
            if changed:
                first[k] = changed[0][k + "_before"]
    first_stop = f" --stop-at {sessions[0]['stopped']}" if sessions and sessions[0].get("stopped") is not None else ""
    args = ["python", "-m", "train"]
    for f in fields(TrainConfig):
        if f.name in ("data_dir", "preset") or f.name not in first:
            continue
        v = first[f.name]
        if v == getattr(defaults, f.name) and f.name not in ("env", "target", "steps", "out"):
            continue
        flag = "--" + f.name.replace("_", "-")
        args += [flag, str(v).lower() if isinstance(v, bool) else str(v)]
    cmds = [" ".join(shlex.quote(a) for a in args) + first_stop]
    for prev, s in zip(sessions or [], (sessions or [])[1:]):
        more = f" --steps {s['to']}" if s["to"] != prev["to"] else ""
        more += f" --extend-schedule {s['extend']}" if s.get("extend") else ""
        for k in RESUMABLE_FIELDS:
            more += f" --{k.replace('_', '-')} {s[k]}" if k + "_before" in s else ""
        more += f" --stop-at {s['stopped']}" if s.get("stopped") is not None else ""
        cmds.append(f"python -m train --resume{more} --out {shlex.quote(str(config.get('out')))}")
    return " && ".join(cmds)
