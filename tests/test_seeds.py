"""``python -m train.seeds`` and ``tkheur.zoo.seeds``: the seeds of one recipe, side by side."""

import json
import math
import re
import statistics

import pytest

from tests.helpers import run_module
from tests.test_zoo import _training_ckpt
from tkheur.core.errors import FieldError
from tkheur.evaluation.protocol import MapRow
from tkheur.learning.checkpoint import save_checkpoint
from tkheur.zoo import seeds


def _run(root, name, **cfg):
    """A run folder holding a best.pt of an untrained forest model with config ``cfg``."""
    run = root / name
    run.mkdir()
    ck = _training_ckpt("forest", "sparse", **cfg)
    save_checkpoint(run / "best.pt", ck)
    return run


def _row(name, method, expanded, found=True, solvable=True):
    return MapRow("forest", name, method, solvable, found, expanded, expanded, 1.0, 0.0, 0.0, 1.0)


def test_read_runs_takes_one_recipe_and_refuses_what_differs(tmp_path):
    runs = [_run(tmp_path, f"s{s}", seed=s, out=f"checkpoints/s{s}", threads=1 + s) for s in (2, 0, 1)]
    got = seeds.read_runs(runs)
    assert [r.seed for r in got] == [2, 0, 1] and [r.run for r in got] == runs
    assert all(r.env == "forest" and r.target == "sparse" and r.step == 7 for r in got)
    other = _run(tmp_path, "lr", seed=3, lr=0.01)
    with pytest.raises(FieldError, match=r"lr: not the recipe of .*s2 \(differs in lr\)"):
        seeds.read_runs([runs[0], other])
    with pytest.raises(FieldError, match="seed repeated"):
        seeds.read_runs([runs[0], _run(tmp_path, "again", seed=2)])
    with pytest.raises(FieldError, match="picked on the validation split"):
        seeds.read_runs([_run(tmp_path, "val", seed=4, selection=False)])
    with pytest.raises(FieldError, match="no best.pt"):
        seeds.read_runs([tmp_path / "missing"])


def test_figures_are_the_ratio_of_means_and_the_per_map_tail():
    costs = {"a.png": (300, 100), "b.png": (120, 100), "c.png": (900, 150), "d.png": (200, 200), "e.png": (80, 40)}
    rows = []
    for name, (learned, opt) in costs.items():
        rows += [_row(name, "optimal-greedy", opt), _row(name, "seed", learned)]
    rows += [_row("f.png", "optimal-greedy", 100), _row("f.png", "seed", 10**6, found=False)]  # not found: left out
    rows += [_row("g.png", "optimal-greedy", 0, solvable=False), _row("g.png", "seed", 0, solvable=False)]
    f = seeds.figures(rows, "seed")
    learned, opt = [c[0] for c in costs.values()], [c[1] for c in costs.values()]
    per_map = sorted(a / b for a, b in zip(learned, opt))  # 1.0, 1.2, 2.0, 3.0, 6.0
    assert f.maps == 5
    assert f.ratio == pytest.approx((sum(learned) / 5) / (sum(opt) / 5))
    assert f.median == pytest.approx(statistics.median(per_map))
    pos = 0.9 * (len(per_map) - 1)  # the 90th percentile between order statistics, linearly
    lo = int(pos)
    assert f.p90 == pytest.approx(per_map[lo] + (pos - lo) * (per_map[lo + 1] - per_map[lo]))
    assert f.worst == pytest.approx(6.0) and f.worst_map == "c.png"
    assert seeds.figures([_row("a.png", "optimal-greedy", 5)], "seed").maps == 0


def test_spread_and_the_shipped_seed_come_from_the_selection_split(tmp_path):
    s = seeds.spread([1.2, 1.5, 1.35])
    assert s.n == 3 and s.mean == pytest.approx(statistics.mean([1.2, 1.5, 1.35]))
    assert s.sd == pytest.approx(statistics.stdev([1.2, 1.5, 1.35]))
    assert math.isnan(seeds.spread([2.0]).sd)
    runs = [seeds.SeedRun(tmp_path / f"s{k}", k, "forest", "sparse", 10, tmp_path) for k in range(3)]
    fig = lambda r: seeds.SeedFigures(10, r, r, r, r, "x.png")  # noqa: E731
    assert seeds.ship_choice(runs, [fig(1.4), fig(1.2), fig(1.3)]) == 1
    assert seeds.ship_choice(runs, [fig(1.2), fig(1.3), fig(1.2)]) == 0  # a tie: the earlier run
    text = seeds.format_seeds(runs, {"selection": [fig(1.4), fig(1.2), fig(1.3)], "validation": [fig(9.0)] * 3})
    assert "ships: seed 1 (s1), lowest on selection (1.200); its validation figure 9.000" in text


def test_the_command_reads_each_seed_as_eval_does(tmp_path, data_dir):
    runs = [_run(tmp_path, f"s{s}", seed=s) for s in (0, 1)]
    out = tmp_path / "seeds.json"
    p = run_module(
        "train.seeds", [*map(str, runs), "--data-dir", str(data_dir), "--limit", "2", "--out", str(out)], tmp_path
    )
    assert p.returncode == 0, p.stderr
    saved = json.loads(out.read_text())
    for split in seeds.SPLITS:
        ev = tmp_path / f"{split}.json"
        q = run_module(
            "eval",
            ["--envs", "forest", "--split", split, "--limit", "2", "--methods", "optimal-greedy,learned-greedy"]
            + ["--model", str(runs[0] / "best.pt"), "--data-dir", str(data_dir), "--out", str(ev), "--quiet"],
            tmp_path,
        )
        assert q.returncode == 0, q.stderr
        summary = {s["method"]: s["search_cost_mean"] for s in json.loads(ev.read_text())["results"]}
        want = summary["learned-greedy"] / summary["optimal-greedy"]
        assert saved[split][0]["ratio"] == pytest.approx(want)
        assert saved[split][1]["ratio"] == pytest.approx(want)  # the same weights under another seed's config
        m = re.search(rf"{split} \(2 maps\): ([\d.]+) ± ([\d.]+) over 2 seeds", p.stdout)
        assert m and float(m.group(1)) == pytest.approx(want, abs=5e-4) and float(m.group(2)) == 0.0
    assert saved["ships"] == 0
    assert (saved["env"], saved["target"]) == ("forest", "sparse")
    assert saved["command"] == " ".join(["python -m train.seeds", *map(str, runs), "--limit", "2"])
    folder = tmp_path / "models" / "seeds"
    folder.mkdir(parents=True)
    (folder / "forest-sparse.json").write_text(out.read_text())
    from tkheur.zoo.tables import seeds_table

    line = seeds_table(tmp_path / "models").splitlines()[2]
    assert line.startswith("| forest | sparse | 2 | ") and "| seed 0 |" in line


def test_the_records_table_gives_mean_sd_and_the_shipped_seed():
    def fig(ratio, worst):
        return {"maps": 80, "ratio": ratio, "median": 1.0, "p90": 1.0, "worst": worst, "worst_map": "x.png"}

    runs = [{"seed": k, "run": f"s{k}"} for k in (0, 1, 2)]
    rec = {
        "env": "mazes",
        "target": "sparse",
        "runs": runs,
        "selection": [fig(1.4, 3.0), fig(1.2, 2.0), fig(1.9, 9.0)],
        "validation": [fig(1.5, 4.0), fig(1.1, 2.0), fig(2.0, 6.0)],
        "ships": 1,
    }
    one = dict(rec, env="forest", runs=runs[:1], selection=[fig(1.3, 2.0)], validation=[fig(1.25, 3.0)], ships=0)
    lines = seeds.format_records([rec, one]).splitlines()
    sd = lambda xs: f"{statistics.mean(xs):.3f} ± {statistics.stdev(xs):.3f}"  # noqa: E731
    assert lines[2] == (
        f"| mazes | sparse | 3 | {sd([1.4, 1.2, 1.9])} | {sd([1.5, 1.1, 2.0])} | {sd([4.0, 2.0, 6.0])}x "
        "| seed 1 | 1.200 | 1.100 |"
    )
    assert lines[3] == "| forest | sparse | 1 | 1.300 | 1.250 | 3.000x | seed 0 | 1.300 | 1.250 |"
    assert seeds.format_records([]) is None


def test_the_command_needs_the_dataset(tmp_path):
    run = _run(tmp_path, "s0", seed=0)
    p = run_module("train.seeds", [str(run)], tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "train.seeds: error: --data-dir:" in p.stderr


def test_the_report_shows_the_seeds_section_after_the_targets_only_when_given():
    from tkheur.evaluation.report import table_rows, table_sections

    def row(method, cost):
        times = {f"{k}_ms_median": 0.1 for k in ("features", "cnn", "search")}
        return {"env": "forest", "method": method, "search_cost_mean": cost, "evaluated_mean": 2 * cost,
                "path_quality_mean": 310.0, **times}  # fmt: skip

    results = {"results": [row("optimal-greedy", 250.0), row("euclid-greedy", 9000.0)], "maps": []}
    rows = table_rows(results, {})
    lines = table_sections(rows, results, {}, None, "| the seeds table |")
    heads = [ln for ln in lines if ln.startswith("## ")]
    at = heads.index("## Seeds: one recipe, several seeds")
    assert heads[at - 1].startswith("## Targets") and heads[at + 1].startswith("## Per-map spread")
    assert lines[lines.index(heads[at]) + 4] == "| the seeds table |"  # heading, blank, intro, blank, table
    assert not [ln for ln in table_sections(rows, results, {}) if ln.startswith("## Seeds")]


def test_tables_1_and_2_say_how_many_seeds_stand_behind_each_cell(tmp_path):
    from tkheur.evaluation.report import format_table1, format_table2, table_rows
    from tkheur.zoo.tables import seed_counts

    (tmp_path / "seeds").mkdir()
    for env, target, n in (("forest", "sparse", 3), ("forest", "sparse-td", 4), ("mazes", "bd", 2)):
        rec = {"env": env, "target": target, "runs": [{"seed": k} for k in range(n)]}
        (tmp_path / "seeds" / f"{env}-{target}.json").write_text(json.dumps(rec))
    counts = seed_counts(tmp_path)
    assert counts == {("forest", "sparse"): 3, ("forest", "sparse-td"): 4, ("mazes", "bd"): 2}

    def row(env, method, cost):
        return {"env": env, "method": method, "search_cost_mean": cost, "evaluated_mean": cost,
                "path_quality_mean": 1.0}  # fmt: skip

    results = {"results": [row(e, m, c) for e in ("forest", "mazes")
                           for m, c in (("optimal-greedy", 250.0), ("learned-greedy", 300.0))]}  # fmt: skip
    rows = table_rows(results, {"forest": "sparse", "mazes": "bd"})
    t1 = {ln.split(" | ")[0]: ln for ln in format_table1(rows, counts).splitlines()[2:]}
    assert t1["| Forest"].endswith("| 1 / 3 / 4 |") and t1["| Mazes"].endswith("| 2 / 1 / 1 |")
    t2 = format_table2(rows, counts)
    assert "[sparse, 3 seeds]" in t2 and "[bd, 2 seeds]" in t2
    assert "seeds" not in format_table1(rows) and "seed" not in format_table2(rows)  # no counts: no column


def test_a_seed_of_a_later_sitting_adds_to_the_record_as_if_read_with_the_others(tmp_path, data_dir):
    """--add: the record of seed 0 plus seed 1 read later is the record of both read at once (figures,
    spread, shipped seed), with the chain of both commands; the earlier seed's best.pt need not be
    there. A seed already in it, another recipe, other maps or no record are one-line errors."""
    runs = [_run(tmp_path, "a0", seed=0), _run(tmp_path, "a1", seed=1)]
    common = ["--data-dir", str(data_dir), "--limit", "2"]
    both, rec = tmp_path / "both.json", tmp_path / "rec.json"
    p = run_module("train.seeds", [*map(str, runs), *common, "--out", str(both)], tmp_path)
    assert p.returncode == 0, p.stderr
    p = run_module("train.seeds", [str(runs[0]), *common, "--out", str(rec)], tmp_path)
    assert p.returncode == 0, p.stderr
    (runs[0] / "best.pt").rename(tmp_path / "gone.pt")  # a later sitting's checkout has no best.pt of seed 0
    p = run_module("train.seeds", [str(runs[1]), *common, "--add", str(rec)], tmp_path)
    assert p.returncode == 0, p.stderr
    a, b = json.loads(rec.read_text()), json.loads(both.read_text())
    for key in ("env", "target", "recipe", "limit", "runs", "ships", *seeds.SPLITS):
        assert a[key] == b[key], key
    assert a["command"] == (
        " ".join(["python -m train.seeds", str(runs[0]), "--limit", "2"])
        + " && "
        + " ".join(["python -m train.seeds", str(runs[1]), "--limit", "2", "--add", str(rec)])
    )
    assert "over 2 seeds" in p.stdout
    for args, needle in (
        ([str(runs[1]), *common, "--add", str(rec)], "seed 1 already in the record"),
        ([str(_run(tmp_path, "lr", seed=2, lr=0.01)), *common, "--add", str(rec)], "differs in lr"),
        ([str(_run(tmp_path, "a2", seed=2)), "--data-dir", str(data_dir), "--add", str(rec)], "limit: None here, 2"),
        ([str(runs[1]), *common, "--add", str(tmp_path / "none.json")], "--add: cannot read a seeds record"),
    ):
        q = run_module("train.seeds", args, tmp_path)
        assert q.returncode == 2 and needle in q.stderr and "Traceback" not in q.stderr, (needle, q.stderr)
    assert json.loads(rec.read_text()) == a  # a refused --add leaves the record as it was
