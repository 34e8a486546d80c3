"""The ``python -m train.ship`` command (``train/ship.py`` is a thin wrapper over this)."""

import argparse
import sys
from pathlib import Path

from eval.cli import UsageError, run_cli
from tkheur.core import runtime
from tkheur.grid.maps import data_dir
from tkheur.zoo.registry import MODELS_ENV, models_dir
from tkheur.zoo.ship import WorseThanShipped, ship


def build_parser() -> argparse.ArgumentParser:
    """The flags of ``python -m train.ship``."""
    p = argparse.ArgumentParser(
        prog="python -m train.ship", description="Export trained runs as shipped models with cards."
    )
    p.add_argument("runs", nargs="*", help="run folders of python -m train (with model.pt), or checkpoint files")
    p.add_argument("--models-dir", help=f"destination (default: ${MODELS_ENV} or models/ of this checkout)")
    p.add_argument("--data-dir", help="dataset folder (default: $TKHEUR_DATA); its validation split is evaluated")
    p.add_argument("--limit", type=int, help="only the first N validation maps (the card says so)")
    p.add_argument(
        "--raw-bn",
        action="store_true",
        help="ship the EMA weights with the raw model's BatchNorm statistics "
        "(measures --ema-bn copy against recompute on one run; use another --models-dir)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace a shipped model even when the run's search cost on the same "
        "validation maps is worse (without it such a run is refused, and the shipped files stay as they were)",
    )
    p.add_argument(
        "--glance", action="store_true", help="only print the README's results table from the shipped models' figures"
    )
    p.add_argument(
        "--cells",
        action="store_true",
        help="only print the 32 learned cells of Tables 1 and 2 (each env's "
        "learned-greedy and its bd, sparse and sparse-td models) against the paper's ratios",
    )
    p.add_argument(
        "--pick-backend",
        action="store_true",
        help="the given paths are shipped models (models/NAME.pt): measure "
        "aot-bf16 against eager on their selection split (for a model of several envs, in every env) "
        "and record the --cnn-backend auto choice in each model, its figures and its card (shipping "
        "does this itself)",
    )
    p.add_argument(
        "--default-figures",
        action="store_true",
        help="the given paths are shipped models (models/NAME.pt): read their validation figures again under "
        "--cnn-backend auto (the backend each records) and write their figures, cards and the index with them, "
        "the eager figures beside (shipping does this itself)",
    )
    p.add_argument(
        "--selection-figures",
        action="store_true",
        help="the given paths are shipped models without selection figures (shipped before the split): read "
        "them on the selection split (eager torch), which their runs trained on, so that learned-greedy's "
        "choice among an env's targets reads the selection split; writes their figures and cards",
    )
    p.add_argument("--cards", action="store_true", help="only render every model card again from its figures file")
    p.add_argument(
        "--general-glance",
        action="store_true",
        help="only print the general model's validation figures beside each env's own learned-greedy model "
        "(bold: more than 1.25x)",
    )
    p.add_argument(
        "--sail-glance",
        action="store_true",
        help="only print the shipped SaIL models' validation figures beside learned-greedy's, env by env",
    )
    return p


def print_tables(args) -> int:
    """``--cards``, ``--glance`` or ``--cells``: render or print from the shipped figures alone."""
    if args.cards:
        from tkheur.zoo.cards import rewrite_cards

        cards = rewrite_cards(models_dir(args.models_dir))
        print(f"{len(cards)} cards written under {models_dir(args.models_dir)}")
        return 0
    if args.general_glance:
        from tkheur.zoo.tables import general_table

        print(general_table(models_dir(args.models_dir)) or f"no general model in {models_dir(args.models_dir)}")
        return 0
    if args.sail_glance:
        from tkheur.zoo.tables import sail_table

        print(sail_table(models_dir(args.models_dir)))
        return 0
    if args.glance:
        from tkheur.zoo.tables import glance_table

        print(glance_table(models_dir(args.models_dir)))
        return 0
    if args.cells:
        from tkheur.zoo.tables import cells_table, multi_env_table

        table, met, total = cells_table(models_dir(args.models_dir))
        print(table)
        print(
            f"\n{met} of {total} cells at or under the paper's ratio (search cost / optimal-greedy's; bold). "
            "learned-greedy is held to the paper's Learned (Sparse) ratio, alternating_gaps to 1.5x."
        )
        multi = multi_env_table(models_dir(args.models_dir))
        if multi:
            print("\nMulti-environment models, env by env (search cost / optimal-greedy's, whole validation split):\n")
            print(multi)
        return 0
    return 0


def main(argv=None) -> int:
    """``python -m train.ship RUN [RUN ...]``: ship training runs into the models folder."""
    args = build_parser().parse_args(argv)
    if args.cards or args.glance or args.cells or args.sail_glance or args.general_glance:
        return print_tables(args)
    if not args.runs:
        raise UsageError("runs: give at least one run folder or checkpoint to ship (or --glance)")
    if args.limit is not None and args.limit < 1:
        raise UsageError(f"--limit: must be >= 1, got {args.limit}")
    if args.pick_backend:
        return _pick_backends(args)
    if args.default_figures or args.selection_figures:
        return _read_again(args)
    for r in args.runs:
        src = Path(r) / "model.pt" if Path(r).is_dir() else Path(r)
        if Path(r).is_dir() and (Path(r) / "best.pt").is_file() and not src.exists():
            src = Path(r) / "best.pt"
        if not src.exists():
            raise UsageError(f"{r}: no checkpoint (expected {src})")
    if data_dir(args.data_dir) is None:
        raise UsageError(
            "--data-dir: shipping evaluates on the real validation split; pass --data-dir or set $TKHEUR_DATA"
        )
    root = models_dir(args.models_dir)
    runtime.init("cpu")
    say = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    refused = 0
    for r in args.runs:
        if is_sail_run(Path(r)):  # a SaIL run (python -m train --method sail) ships its best round
            from tkheur.zoo.sailship import ship_sail

            e = ship_sail(Path(r), root, args.data_dir, args.limit, say).figures["eval"]
            print(
                f"{Path(r).name}: sail-greedy search cost {e['sail_search_cost']:.1f} (optimal "
                f"{e['optimal_search_cost']:.1f}, euclid {e['euclid_search_cost']:.1f}), "
                f"path {e['sail_path_quality']:.1f}"
            )
            continue
        try:
            s = ship(Path(r), root, args.data_dir, args.limit, say, raw_bn=args.raw_bn, force=args.force)
        except WorseThanShipped as e:  # the other runs still ship; the exit code says one did not
            print(f"train.ship: refused: {e}", file=sys.stderr)
            refused += 1
            continue
        e = s.figures["eval"]
        print(
            f"{s.name}: search cost {e['learned_search_cost']:.1f} (optimal {e['optimal_search_cost']:.1f}, "
            f"euclid {e['euclid_search_cost']:.1f}), path {e['learned_path_quality']:.1f} "
            f"(optimal {e['optimal_path_quality']:.1f}), {s.figures['dtype']}"
        )
    return 1 if refused else 0


def is_sail_run(run: Path) -> bool:
    """True for a SaIL run folder or checkpoint (its config says method sail)."""
    from tkheur.learning.checkpoint import load_checkpoint

    src = run / "best.pt" if run.is_dir() else run
    if not src.is_file():
        return False
    return load_checkpoint(src)["config"].get("method") == "sail"


def _read_again(args) -> int:
    """``--default-figures MODEL ...``: the validation figures of shipped models under the default backend
    (``zoo.reread.restamp_default_backend``); ``--selection-figures MODEL ...``: their selection figures
    (``zoo.reread.read_selection``). Every model is checked before the first is read."""
    from tkheur.zoo.reread import read_selection, restamp_default_backend, shipped_cnn_figures

    flag = "--default-figures" if args.default_figures else "--selection-figures"
    if data_dir(args.data_dir) is None:
        raise UsageError(f"--data-dir: {flag} evaluates on the real dataset; pass --data-dir or set $TKHEUR_DATA")
    for m in args.runs:
        shipped_cnn_figures(Path(m))
    runtime.init("cpu")
    say = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    for m in args.runs:
        if args.selection_figures:
            sel = read_selection(Path(m), args.data_dir, say, args.limit)["selection"]
            print(
                f"{Path(m).stem}: selection search cost {sel['learned_search_cost']:.1f} "
                f"({sel['learned_search_cost'] / sel['optimal_search_cost']:.3f}x), its run trained on these maps"
            )
            continue
        e = restamp_default_backend(Path(m), args.data_dir, say)["eval"]
        print(
            f"{Path(m).stem}: {e['backend']} search cost {e['learned_search_cost']:.1f} "
            f"({e['learned_search_cost'] / e['optimal_search_cost']:.3f}x), eager {e['eager_search_cost']:.1f} "
            f"({e['eager_search_cost'] / e['optimal_search_cost']:.3f}x)"
        )
    return 0


def _pick_backends(args) -> int:
    """``--pick-backend MODEL ...``: record the auto backend of shipped models (``zoo.pick_backend``)."""
    import json

    from tkheur.core.files import atomic_write_json, atomic_write_text
    from tkheur.grid.maps import dataset_files
    from tkheur.learning.checkpoint import load_checkpoint
    from tkheur.zoo.backend import pick_backend
    from tkheur.zoo.cards import model_card
    from tkheur.zoo.ship import shipped_name

    models = [Path(r) for r in args.runs]
    for m in models:
        if not m.is_file() or not m.with_suffix(".json").is_file():
            raise UsageError(
                f"{m}: not a shipped model (expected the file and its {m.with_suffix('.json').name} beside it)"
            )
        if not load_checkpoint(m).get("shipped"):
            raise UsageError(f"{m}: is a training checkpoint; --pick-backend takes shipped models (models/NAME.pt)")
    dataset = data_dir(args.data_dir)
    if dataset is None:
        raise UsageError(
            "--data-dir: --pick-backend evaluates on the real selection split; pass --data-dir or set $TKHEUR_DATA"
        )
    runtime.init("cpu")
    say = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    for m in models:
        fig = json.loads(m.with_suffix(".json").read_text())
        envs = shipped_name(fig["env"], fig["target"])[0]  # general: the dataset's 8 envs
        files = {e: dataset_files(dataset, e, "selection")[: args.limit] for e in envs}  # never validation
        choice = pick_backend(m, files, say=say)
        fig["cnn_backend"] = choice._asdict()
        atomic_write_json(m.with_suffix(".json"), fig)
        atomic_write_text(m.with_suffix(".md"), model_card(fig))
        print(
            f"{m.stem}: {choice.backend} ({choice.candidate} search cost {choice.bf16_search_cost:.1f}, eager "
            f"{choice.eager_search_cost:.1f})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, "train.ship"))
