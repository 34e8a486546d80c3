"""The ``python -m train`` command (``train/__main__.py`` is a thin wrapper over this)."""

import argparse
import os
import signal
import sys
from dataclasses import asdict, fields
from pathlib import Path

from eval import cli
from eval.cli import UsageError, field_docs
from tkheur.core import recording, runtime
from tkheur.core.files import absolute, check_writable
from tkheur.learning import distributed
from tkheur.learning.checkpoint import load_checkpoint
from tkheur.learning.config import EXTEND, PRESETS, RESUMABLE_FIELDS, TrainConfig, check_config, config_from_dict
from tkheur.learning.training import Trainer


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m train", description="Train the heuristic CNN (BD, Sparse or Sparse+TD)."
    )
    docs = field_docs(TrainConfig)
    for f in fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.type in (bool, "bool"):
            p.add_argument(
                flag, dest=f.name, type=_parse_bool, default=None, metavar="true|false", help=docs.get(f.name, "")
            )
        elif f.name in ("data_dir", "init"):
            p.add_argument(flag, dest=f.name, default=None, help=docs.get(f.name, ""))
        else:
            typ = {"int": int, "float": float, "str": str}.get(
                f.type if isinstance(f.type, str) else f.type.__name__, str
            )
            p.add_argument(
                flag, dest=f.name, type=typ, default=None, help=f"{docs.get(f.name, '')} (default {f.default})"
            )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from OUT/model.pt (its config and its learning-rate "
        "schedule exactly; a --steps past the schedule's end also needs --extend-schedule)",
    )
    p.add_argument(
        "--stop-at",
        type=int,
        default=None,
        metavar="STEP",
        help="stop cleanly at this step (one sitting of a longer run; the schedule stays planned "
        "for --steps; resume later with --resume)",
    )
    p.add_argument(
        "--extend-schedule",
        choices=EXTEND,
        default=None,
        help="with --resume and a --steps past the schedule's end: hold (keep its last lr) or restart "
        "(a new --lr-schedule segment from the peak lr, a warm restart); anneal, with any "
        "--steps after the current step: a cosine from the current lr down to 1%% of it at "
        "--steps (a long run ended early, or run on)",
    )
    p.add_argument(
        "--method",
        choices=METHODS,
        default="cnn",
        help="cnn (default: the paper's CNN, with the flags above) or sail (SaIL's imitation-learned "
        "heuristic by DAgger: python -m train --method sail --help lists its own flags)",
    )
    cli.add_args(p)
    return p


METHODS = ("cnn", "sail")


def _parse_bool(text: str) -> bool:
    t = text.lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def make_config(args) -> TrainConfig:
    given = {f.name: getattr(args, f.name) for f in fields(TrainConfig) if getattr(args, f.name) is not None}
    preset = given.get("preset", "default")
    if preset not in PRESETS:
        raise UsageError(f"--preset: unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    values = {**PRESETS[preset], **given}
    if values.get("data_dir"):
        values["data_dir"] = absolute(values["data_dir"])  # relative to the folder it was typed in
    if "out" not in values:
        values["out"] = f"runs/{str(values.get('env', 'forest')).replace(',', '+')}"
    cfg = TrainConfig(**values)
    check_config(cfg)
    return cfg


def run_until_signal(trainer, stop_at=None) -> int:
    """``trainer.run(stop_at)`` with SIGINT and SIGTERM asking it to stop cleanly: it finishes its step,
    writes its checkpoint and returns 128 + the signal. The old handlers come back afterwards."""

    def handler(signum, frame):
        trainer.request_stop(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return trainer.run(stop_at=stop_at)
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def exit_process(code: int) -> None:
    """Leave a rank process of a distributed run with ``code``, skipping the interpreter's finalization
    (its exit-time destructors of library threads are where a rank could abort after its work was
    done); for one process, an ordinary ``sys.exit``. Call it last, after the world's shutdown."""
    try:
        is_distributed = distributed.world_from_env().distributed
    except ValueError:  # torchrun's variables were bad; main has said so
        is_distributed = False
    if not is_distributed:
        sys.exit(code)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def method_of(argv):
    """(the ``--method`` of ``argv``, the other arguments): the method picks the parser of the rest."""
    rest, method, i = [], "cnn", 0
    while i < len(argv):
        a = argv[i]
        if a == "--method" and i + 1 < len(argv):
            method, i = argv[i + 1], i + 2
            continue
        if a.startswith("--method="):
            method = a.split("=", 1)[1]
        else:
            rest.append(a)
        i += 1
    if method not in METHODS:
        raise UsageError(f"--method: unknown method {method!r}; choose from {', '.join(METHODS)}")
    return method, rest


def main(argv=None) -> int:
    method, rest = method_of(sys.argv[1:] if argv is None else list(argv))
    if method == "sail":
        from train.sail import main as sail_main

        return sail_main(rest)
    parser = build_parser()
    args = parser.parse_args(rest)
    cfg = make_config(args)
    ckpt = None
    if args.resume:
        path = Path(cfg.out) / "model.pt"
        if not path.exists():
            raise UsageError(f"--resume: no checkpoint at {path}")
        if args.init is not None:
            raise UsageError("--init: not with --resume (a resume continues the run's own weights)")
        ckpt = load_checkpoint(path)
        if ckpt.get("shipped") or ckpt.get("eval_only"):
            raise UsageError(
                f"--resume: {path} is a shipped model (weights only, no optimizer state); it cannot resume"
            )
        saved = config_from_dict(ckpt["config"])
        if args.steps is not None:
            saved.steps = args.steps
        for name in RESUMABLE_FIELDS:  # a new monitor (best.pt restarts on it) or cadence from here on
            if getattr(args, name) is not None:
                setattr(saved, name, getattr(args, name))
        saved.out = cfg.out
        cfg = saved
        check_config(cfg)
    elif args.extend_schedule is not None:
        raise UsageError("--extend-schedule: only with --resume")
    world = distributed.world_from_env()  # torchrun's RANK / WORLD_SIZE; one process without it
    device = distributed.torch_device_for(world, cfg.device)  # the one-line --device errors, before any work
    if world.is_writer:
        check_writable(Path(cfg.out) / "model.pt", "--out")
    runtime.init("cpu")  # BD sweeps and A* are serial per map; the CPU runs them best. --device is torch's.
    world = distributed.init(world, device)
    rec = trainer = None
    clean = False  # every rank got to the end (no error): shutdown waits for the others
    try:
        if world.is_writer:
            print("config:", file=sys.stderr)
            for k, v in asdict(cfg).items():
                print(f"  {k} = {v!r}", file=sys.stderr)
            if world.distributed:
                print(
                    f"  world_size = {world.world_size} ({world.backend}; global batch "
                    f"{world.world_size * cfg.batch_size})",
                    file=sys.stderr,
                )
        say = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
        trainer = Trainer(cfg, say=say, world=world, load_init=ckpt is None)  # a resume's weights are its own
        if world.is_writer:  # after the data: the views frame on the map size
            rec = cli.setup(
                args,
                "tkheur_train",
                default_save=Path(cfg.out) / "train.rrd",
                blueprint=recording.train_blueprint(trainer.shape),
            )
            trainer.rr = rec.rr if rec is not None else None
            if rec is not None and rec.save:
                print(f"train: recording to {rec.save}", file=sys.stderr)
        if ckpt is not None:
            trainer.restore(ckpt, extend=args.extend_schedule)
            say(f"train: resumed from step {trainer.step}")
        if args.stop_at is not None and args.stop_at <= trainer.step:
            raise UsageError(f"--stop-at: {args.stop_at} is not after the run's step {trainer.step}")
        code = run_until_signal(trainer, args.stop_at)
        clean = True
        return code
    finally:
        cli.teardown(rec)
        trainer = None  # its DDP wrapper holds the process group: shutdown frees both
        distributed.shutdown(world, clean=clean)
