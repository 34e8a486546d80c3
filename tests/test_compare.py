"""``python -m train.compare``: curves side by side, and the checkpoint pick on another column."""

import csv
import statistics

import pytest

from eval.cli import UsageError
from train.compare import main


def write_run(folder, rows):
    folder.mkdir()
    with open(folder / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["step", "val_search_cost", "train_ratio_mean"])
        w.writeheader()
        for r in rows:
            w.writerow(r)
    return folder


def rows_of(vals, ratios):
    return [
        {"step": 100 * (i + 1), "val_search_cost": v, "train_ratio_mean": "" if t is None else t}
        for i, (v, t) in enumerate(zip(vals, ratios))
    ]


def test_pick_by_reads_column_at_the_other_columns_lowest(tmp_path, capsys):
    vals = [500.0, 310.0, 420.0, 330.0, 390.0]
    ratios = [3.0, None, 1.4, 1.2, 1.9]  # step 200 has no scoring: the pick cannot land on it
    run = write_run(tmp_path / "a", rows_of(vals, ratios))
    assert main([str(run), "--pick-by", "train_ratio_mean"]) == 0
    out = capsys.readouterr().out
    scored = [(t, 100 * (i + 1), v) for i, (v, t) in enumerate(zip(vals, ratios)) if t is not None]
    t, step, v = min(scored)
    assert f"best {min(vals):,.1f} at step {100 * (vals.index(min(vals)) + 1)}" in out
    assert f"median {statistics.median(vals):,.1f}" in out
    assert f"picked by lowest train_ratio_mean ({t:,.3g}, {len(scored)} steps): {v:,.1f} at step {step}" in out


def test_pick_by_on_common_steps_and_up_to(tmp_path, capsys):
    a = write_run(tmp_path / "a", rows_of([9.0, 8.0, 7.0, 6.0], [4.0, 3.0, 2.0, 1.0]))
    b = write_run(tmp_path / "b", rows_of([5.0, 6.0], [0.5, 0.7]))
    assert main([str(a), str(b), "--pick-by", "train_ratio_mean", "--up-to", "200"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "picked by" in ln]
    assert lines[0].startswith("a:") and lines[0].endswith("8.0 at step 200")  # steps 300-400 are not common
    assert lines[1].startswith("b:") and lines[1].endswith("5.0 at step 100")


def test_bad_input(tmp_path):
    a = write_run(tmp_path / "a", rows_of([1.0, 2.0], [1.0, 1.0]))
    with pytest.raises(UsageError, match="at least two runs"):
        main([str(a)])
    with pytest.raises(UsageError, match="--pick-by: .* has no column 'nope'"):
        main([str(a), "--pick-by", "nope"])
    with pytest.raises(UsageError, match="--column: .* has no column 'nope'"):
        main([str(a), "--pick-by", "train_ratio_mean", "--column", "nope"])
