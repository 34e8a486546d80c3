"""The ledger of training runs (``python -m train.ledger``) and the weight kept in the repo."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from tkheur.learning.config import TrainConfig, train_command

REPO = Path(__file__).resolve().parents[1]


def _run_folder(root: Path, name: str, costs, steps=600) -> Path:
    folder = root / name
    folder.mkdir(parents=True)
    cfg = {**TrainConfig(env="forest", target="sparse", steps=steps, out=f"checkpoints/{name}").__dict__}
    sessions = [{"from": 0, "to": 300, "stopped": 300}, {"from": 300, "to": steps}]
    run = {
        "config": cfg,
        "sessions": sessions,
        "schedule": None,
        "step": steps,
        "best": None,
        "init": None,
        "machine": {},
    }
    (folder / "run.json").write_text(json.dumps(run))
    with open(folder / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, ["step", "val_search_cost", "elapsed_s"])
        w.writeheader()
        for i, c in enumerate(costs):
            w.writerow({"step": 100 * (i + 1), "val_search_cost": c, "elapsed_s": 60.0 * (i + 1)})
    return folder


def test_ledger_rows_give_the_command_chain_the_pick_and_the_wall_time(tmp_path):
    costs = [900.5, 412.25, 530.0, 415.0]
    _run_folder(tmp_path, "forest-sparse-x", costs)
    _run_folder(tmp_path, "forest-sparse-y", [700.0])
    p = subprocess.run(
        [sys.executable, "-m", "train.ledger", "--root", str(tmp_path)], cwd=REPO, capture_output=True, text=True
    )
    assert p.returncode == 0, p.stderr
    text = (tmp_path / "LEDGER.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| forest-sparse-")]
    assert [r.split(" | ")[0] for r in rows] == ["| forest-sparse-x", "| forest-sparse-y"]
    x = rows[0].split(" | ")
    best = min(costs)
    assert x[4] == f"{best:.1f} @ {100 * (costs.index(best) + 1)}"  # the lowest search cost and its step
    assert x[5] == f"{len(costs)}m00s"  # the last row's elapsed_s
    chain = json.loads((tmp_path / "forest-sparse-x" / "run.json").read_text())
    assert "--resume" in x[7] and train_command(chain["config"], chain["sessions"]) in x[7]


def test_a_folder_without_its_record_is_a_one_line_error(tmp_path):
    (tmp_path / "half-run").mkdir()
    p = subprocess.run(
        [sys.executable, "-m", "train.ledger", "--root", str(tmp_path)], cwd=REPO, capture_output=True, text=True
    )
    assert p.returncode == 2 and "half-run" in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def _tracked(pattern: str):
    p = subprocess.run(["git", "ls-files", pattern], cwd=REPO, capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip("not a git checkout")
    return [line for line in p.stdout.splitlines() if line]


def test_every_committed_run_has_its_record_and_a_ledger_row():
    ledger = (REPO / "checkpoints" / "LEDGER.md").read_text()
    runs = sorted({Path(f).parts[1] for f in _tracked("checkpoints/*/*")})
    assert runs, "no run folders tracked"
    for run in runs:
        assert (REPO / "checkpoints" / run / "run.json").exists(), run
        assert f"| {run} |" in ledger, f"{run} has no ledger row"


def test_weights_live_only_in_models_and_at_most_five_resumable_runs():
    stray = [f for f in _tracked("*.pt") if not f.startswith(("models/", "checkpoints/"))]
    assert stray == [], f"weights outside models/ and checkpoints/: {stray}"
    readme = (REPO / "checkpoints" / "README.md").read_text()
    table = readme.split("## Resumable runs", 1)[1]
    listed = [line.split("|")[1].strip() for line in table.splitlines() if line.startswith("| ") and "---" not in line][
        1:
    ]
    assert len(listed) <= 5
    for run in listed:
        assert (REPO / "checkpoints" / run / "model.pt").exists(), f"listed resumable run {run} has no model.pt"


def test_a_sitting_killed_without_its_stop_stops_where_the_next_began():
    """A sitting that died before recording ``stopped`` must not read as one that trained its whole
    schedule: the next sitting's first step is where the last checkpoint, and so the stop, was."""
    cfg = TrainConfig(env="forest", target="bd", steps=3000, out="checkpoints/x").__dict__
    sessions = [{"from": 0, "to": 3000}, {"from": 1631, "to": 3000, "stopped": 2400}, {"from": 2400, "to": 3000}]
    chain = train_command(cfg, sessions).split(" && ")
    assert chain[0].endswith("--stop-at 1631") and "--steps 3000" in chain[0]
    assert chain[1].endswith("--stop-at 2400 --out checkpoints/x") and "--resume" in chain[1]
    assert chain[2] == "python -m train --resume --out checkpoints/x"  # the last sitting ran to the end
    assert sessions[0] == {"from": 0, "to": 3000}  # the record itself is left as it was
