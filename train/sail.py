"""``python -m train --method sail --env ENV``: SaIL by DAgger (``tkheur.learning.sail``), its own flags."""

import argparse
import sys
from dataclasses import asdict, fields
from pathlib import Path

from eval.cli import UsageError, field_docs
from tkheur.core import runtime
from tkheur.core.files import absolute, check_writable
from tkheur.learning.sail import SailConfig, check_sail_config, run_dagger


def build_parser() -> argparse.ArgumentParser:
    """One flag per :class:`SailConfig` field, its docstring as the help; ``--resume``."""
    p = argparse.ArgumentParser(
        prog="python -m train --method sail",
        description="Train SaIL's heuristic (Bhardwaj et al. 2017) by DAgger rounds under this project's protocol.",
    )
    docs = field_docs(SailConfig)
    for f in fields(SailConfig):
        typ = {"int": int, "float": float}.get(
            f.type if isinstance(f.type, str) else getattr(f.type, "__name__", ""), str
        )
        p.add_argument(
            "--" + f.name.replace("_", "-"), dest=f.name, type=typ, default=None,
            help=f"{docs.get(f.name, '')} (default {f.default})",
        )  # fmt: skip
    p.add_argument("--resume", action="store_true", help="go on from OUT/model.pt after its last finished round")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    given = {f.name: getattr(args, f.name) for f in fields(SailConfig) if getattr(args, f.name) is not None}
    if given.get("data_dir"):
        given["data_dir"] = absolute(given["data_dir"])
    given.setdefault("out", f"runs/{given.get('env', 'forest')}-sail")
    resume = None
    if args.resume:
        from tkheur.learning.checkpoint import load_checkpoint

        path = Path(given["out"]) / "model.pt"
        if not path.exists():
            raise UsageError(f"--resume: no checkpoint at {path}")
        resume = load_checkpoint(path)
        if resume["config"].get("method") != "sail":
            raise UsageError(f"--resume: {path} is not a SaIL run")
        saved = {k: v for k, v in resume["config"].items() if k in {f.name for f in fields(SailConfig)}}
        given = {**saved, **({"rounds": given["rounds"]} if "rounds" in given else {}), "out": given["out"]}
    cfg = SailConfig(**given)
    check_sail_config(cfg)
    check_writable(Path(cfg.out) / "model.pt", "--out")
    runtime.init("cpu")
    print("config:", file=sys.stderr)
    for k, v in asdict(cfg).items():
        print(f"  {k} = {v!r}", file=sys.stderr)
    say = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    best = run_dagger(cfg, say, resume)
    say(
        f"sail: done; best round {best['round']} ({best['selection_expansions']:,.0f} expansions on the selection "
        f"maps), {Path(cfg.out) / 'best.pt'}"
    )
    return 0
