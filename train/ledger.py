"""The ledger of training runs: ``python -m train.ledger [--root checkpoints] [--extract]``.

A finished run keeps no weights in the repo. Its folder under ``checkpoints/`` keeps ``metrics.csv``
(one row per validation) and ``run.json`` (its config, sessions, schedule, steps, best pick and
machine, read from its checkpoint once by ``--extract``). This command writes ``LEDGER.md`` from
them: one row per run with the command chain that reproduces it, its steps, its selection figure
(the lowest validation search cost and its step), its wall time and the commit that last changed it.
Runs that continue across sittings (a resumable ``model.pt`` beside them) are listed in
``checkpoints/README.md``.
"""

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

from eval.cli import run_cli
from tkheur.core.files import atomic_write_json, atomic_write_text
from tkheur.core.progress import format_seconds
from tkheur.learning.checkpoint import load_checkpoint
from tkheur.learning.config import train_command
from tkheur.learning.runstate import read_metrics

RUN_KEYS = ("config", "sessions", "schedule", "step", "best", "init", "machine")
"""What ``run.json`` keeps of a run's checkpoint."""


def extract_run(folder: Path) -> Path:
    """Write ``folder``/run.json from its ``model.pt`` (the run's last checkpoint)."""
    ckpt = load_checkpoint(folder / "model.pt")
    record = {k: ckpt.get(k) for k in RUN_KEYS}
    record["step"] = int(record["step"])
    path = folder / "run.json"
    atomic_write_json(path, record)
    return path


def last_commit(path: Path) -> str:
    """The short hash of the last commit that changed ``path`` ('-' outside a git checkout or before
    its first commit)."""
    path = path.resolve()
    p = subprocess.run(
        ["git", "log", "-1", "--format=%h", "--", str(path)], cwd=path.parent, capture_output=True, text=True
    )
    return p.stdout.strip() or "-"


def sail_row(folder: Path, run: dict) -> str:
    """The ledger row of a SaIL run: its rounds, its pick (fewest selection expansions @ round), its
    wall time (the rounds' sum) and its command."""
    import csv

    from tkheur.zoo.sailship import sail_command

    with open(folder / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    picks = [(float(r["selection_expansions"]), int(r["round"])) for r in rows]
    pick = f"{min(picks)[0]:.1f} @ round {min(picks)[1]}" if picks else "-"
    wall = format_seconds(sum(float(r["seconds"]) for r in rows)) if rows else "-"
    cfg = run["config"]
    return (
        f"| {folder.name} | {cfg.get('env')} | sail | {run['step']} rounds | {pick} | {wall} "
        f"| {last_commit(folder / 'metrics.csv')} | `{sail_command(cfg, folder)}` |"
    )


def ledger_row(folder: Path) -> str:
    """One Markdown row of the ledger for the run in ``folder``."""
    run = json.loads((folder / "run.json").read_text())
    if run["config"].get("method") == "sail":
        return sail_row(folder, run)
    rows = read_metrics(folder / "metrics.csv", upto=math.inf)
    costs = [(float(r["val_search_cost"]), int(r["step"])) for r in rows if r.get("val_search_cost") not in (None, "")]
    costs = [c for c in costs if math.isfinite(c[0])]
    pick = f"{min(costs)[0]:.1f} @ {min(costs)[1]}" if costs else "-"
    wall = format_seconds(float(rows[-1]["elapsed_s"])) if rows and rows[-1].get("elapsed_s") else "-"
    cfg = run["config"]
    command = train_command(cfg, run.get("sessions")).replace("|", "\\|")
    init = f" (from `{run['init']['path']}`)" if run.get("init") else ""
    return (
        f"| {folder.name} | {cfg.get('env')} | {cfg.get('target')} | {run['step']} | {pick} | {wall} "
        f"| {last_commit(folder / 'metrics.csv')} | `{command}`{init} |"
    )


def write_ledger(root: Path) -> Path:
    """``root``/LEDGER.md from every run folder under ``root`` that has a ``run.json``."""
    folders = sorted(p.parent for p in root.glob("*/run.json"))
    lines = [
        "# Ledger of training runs",
        "",
        "One row per run under `checkpoints/`, written by `python -m train.ledger` from each run's `run.json` and",
        "`metrics.csv`. Selection: the lowest validation search cost the run's monitor read, and its step (what",
        "`best.pt` held). Wall time: the run's own, over its sittings. Command: the chain that reproduces it",
        "(with `TKHEUR_DATA` set); a run started from other weights names them.",
        "",
        "| run | env | target | steps | selection (search cost @ step) | wall time | commit | command |",
        "|---|---|---|---|---|---|---|---|",
        *(ledger_row(f) for f in folders),
        "",
    ]
    path = root / "LEDGER.md"
    atomic_write_text(path, "\n".join(lines))
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m train.ledger", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--root", default="checkpoints", help="folder of the run folders (default checkpoints)")
    p.add_argument("--extract", action="store_true", help="first write each run's run.json from its model.pt")
    args = p.parse_args(argv)
    root = Path(args.root)
    if not root.is_dir():
        raise ValueError(f"--root: {root} is not a folder")
    if args.extract:
        for model in sorted(root.glob("*/model.pt")):
            extract_run(model.parent)
    missing = [f.name for f in sorted(root.iterdir()) if f.is_dir() and not (f / "run.json").exists()]
    if missing:
        raise ValueError(
            f"--root: {len(missing)} run folder(s) without run.json ({', '.join(missing[:3])}...); "
            "run with --extract while their model.pt is there"
        )
    print(f"ledger written to {write_ledger(root)}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, "train.ledger"))
