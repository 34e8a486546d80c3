"""Reading shipped models again, for figures their ship did not take: validation under the default
backend (:func:`restamp_default_backend`, for models shipped before :func:`tkheur.zoo.ship.ship` read
it), and the selection split (:func:`read_selection`, for models shipped before the split existed).
``python -m train.ship --default-figures`` and ``--selection-figures`` call these. The weights never
change; the figures, the card and the index are written again."""

import json
from pathlib import Path
from typing import Optional

from tkheur.core.errors import FieldError
from tkheur.core.files import atomic_write_json, atomic_write_text
from tkheur.core.progress import LOG
from tkheur.evaluation.protocol import METHODS, Method, evaluate_files
from tkheur.grid.maps import data_dir, dataset_files
from tkheur.zoo.cards import model_card, write_index
from tkheur.zoo.ship import default_backend_rows, eval_figures, read_default_backend, shipped_name


def validation_files(dataset, figures: dict) -> dict:
    """{env: [map files]}: the validation maps a shipped model's ``figures`` were measured on (the first
    ``n_maps`` of each of its envs)."""
    blocks = figures.get("eval_by_env") or {figures["env"]: figures["eval"]}
    return {e: dataset_files(dataset, e, "validation")[: int(b["n_maps"])] for e, b in blocks.items()}


def restamp_default_backend(model: Path, data: Optional[str] = None, say=LOG.info) -> dict:
    """Read a shipped ``model`` (``models/NAME.pt``) on the validation maps of its figures again under
    ``--cnn-backend auto``, and write its figures, card and the index with those (the eager figures kept
    beside them); the weights, the selection figures and the gate stay as they are. Returns the new
    figures. For models shipped before :func:`ship` read validation under the default backend itself."""
    model = Path(model)
    dataset = data_dir(data)
    if dataset is None:
        raise FieldError("data_dir", "the figures are read on the real validation split; set $TKHEUR_DATA", "data_dir")
    path = model.with_suffix(".json")
    figures = shipped_cnn_figures(model)
    rows, backend = default_backend_rows(model, validation_files(dataset, figures), say)
    figures = read_default_backend(figures, rows, backend)
    atomic_write_json(path, figures)
    atomic_write_text(model.with_suffix(".md"), model_card(figures))
    write_index(model.parent)
    return figures


def read_selection(model: Path, data: Optional[str] = None, say=LOG.info, limit: Optional[int] = None) -> dict:
    """Give a shipped ``model`` that has no selection figures (shipped before the selection split) its
    figures on the whole selection split of each of its envs: optimal-greedy, euclid-greedy and the
    shipped weights under eager torch, as :func:`ship` reads them. Its run trained on those maps (the
    split did not exist yet): the block says so (``seen_in_training``), :func:`refuse_if_worse` never
    compares against it, and the card names it. With them learned-greedy's choice among an env's
    targets (:func:`tkheur.zoo.registry.best_shipped`) reads the selection split, not the validation
    split it reports. ``limit``: the first maps of each env only. Writes the figures, the card and the
    index; returns the figures."""
    from tkheur.learning.heuristic import LearnedHeuristic

    model = Path(model)
    path = model.with_suffix(".json")
    figures = shipped_cnn_figures(model)
    if figures.get("selection"):
        raise FieldError(None, f"{model}: has selection figures already (its ship read the selection split)")
    dataset = data_dir(data)
    if dataset is None:
        raise FieldError("data_dir", "the selection split is read from the dataset; set $TKHEUR_DATA", "data_dir")
    envs = shipped_name(figures["env"], figures["target"])[0]  # general: the dataset's 8 envs
    picks = {e: dataset_files(dataset, e, "selection")[:limit] for e in envs}
    shipped = "fp16" if figures["dtype"] == "float16" else "fp32"
    methods = [METHODS["optimal-greedy"], METHODS["euclid-greedy"], Method(shipped, "greedy", shipped)]
    say(f"selection {model.name}: {sum(len(f) for f in picks.values())} maps, eager torch")
    rows = evaluate_files(picks, methods, {shipped: LearnedHeuristic(model, backend="eager")})
    figures["selection"] = {**eval_figures(rows, figures["name"], shipped, split="selection"), "seen_in_training": True}
    atomic_write_json(path, figures)
    atomic_write_text(model.with_suffix(".md"), model_card(figures))
    write_index(model.parent)
    return figures


def shipped_cnn_figures(model: Path) -> dict:
    """The figures of a shipped CNN ``model`` (``models/NAME.pt`` with ``NAME.json`` beside it); a
    :class:`FieldError` naming it for anything else."""
    model = Path(model)
    path = model.with_suffix(".json")
    if not model.is_file() or not path.is_file():
        raise FieldError(None, f"{model}: not a shipped model (expected the file and {path.name} beside it)")
    figures = json.loads(path.read_text())
    if figures.get("method") == "sail" or "eval" not in figures:
        raise FieldError(None, f"{model}: has no CNN figures (a SaIL model runs no CNN)")
    return figures
