"""The CI gate: per env, the search-cost ceiling that ``tests/test_gate.py`` holds the shipped sparse
model to on the first validation maps (``models/gate.json``)."""

import json
import math
from pathlib import Path

from tkheur.core.files import atomic_write_json

GATE_MAPS = 10
"""The CI gate evaluates this many validation maps per env (the first ones)."""


GATE_MARGIN = 1.5
"""Gate threshold = this times the shipped model's own mean on those maps, capped at euclid / 3."""


MODEL_MARGIN = 1.15
"""The wide gate (tests/test_gate.py): every shipped CNN, under its default backend, holds its search
cost on the first ``GATE_MAPS`` validation maps of each of its envs to this times its own figure there
(``first_learned`` in its ``.json``, per env for a multi-environment model)."""


def gate_threshold(first_learned: float, first_euclid: float) -> float:
    """The CI ceiling on the mean search cost of the first maps: a margin over the shipped model's own
    figure, never looser than a third of euclid-greedy's."""
    return float(math.floor(min(GATE_MARGIN * first_learned, first_euclid / 3.0)))


def update_gate(root: Path, fig: dict) -> Path:
    """Write (env -> threshold) for a shipped sparse model into ``root``/gate.json."""
    path = Path(root) / "gate.json"
    gate = json.loads(path.read_text()) if path.exists() else {"maps": GATE_MAPS, "margin": GATE_MARGIN, "envs": {}}
    e = fig["eval"]
    measured = e.get("eager_first_learned", e["first_learned"])  # the gate's tests run eager torch
    threshold = gate_threshold(measured, e["first_euclid"])
    gate["envs"][fig["env"]] = {
        "model": f"{fig['name']}.pt",
        "threshold": threshold,
        "measured": measured,
        "euclid": e["first_euclid"],
        "optimal": e["first_optimal"],
        "meets_floor": bool(measured <= threshold),  # False: the model itself is above euclid / 3
    }
    gate["envs"] = dict(sorted(gate["envs"].items()))
    atomic_write_json(path, gate)
    return path
