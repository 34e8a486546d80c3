"""Where the shipped models live and which one serves a learned method: the one model registry.

``models/<env>-<target>.pt`` per environment and target, and ``all-<target>.pt`` (or
``<env>+<env>-<target>.pt``) for models of several environments. :func:`resolve_models` is what every
command calls to get the heuristics of the learned methods it runs.
"""
import json
import math
import os
from pathlib import Path
from typing import Dict, Optional

from tkheur.core.files import absolute
from tkheur.grid.maps import ENVS, parse_envs


MODELS_ENV = "TKHEUR_MODELS"


TARGET_OF_PROVIDER = {"learned": "sparse", "learned-sparse": "sparse", "learned-bd": "bd", "learned-sparse-td": "sparse-td"}
"""Which shipped model serves each learned heuristic. learned-greedy ("learned") takes the env's best
shipped model on the validation split (:func:`best_shipped`), the sparse one when none has figures."""


def models_dir(given=None) -> Path:
    """The shipped models' folder: ``given``, else ``$TKHEUR_MODELS``, else ``models/`` of this checkout."""
    if given:
        return Path(absolute(given))
    if os.environ.get(MODELS_ENV):
        return Path(absolute(os.environ[MODELS_ENV]))
    return Path(__file__).resolve().parents[2] / "models"


def shipped_path(root, env: str, target: str) -> Path:
    """Where the shipped model of (env, target) lives under ``root``."""
    return Path(root) / f"{env}-{target}.pt"


def multi_env_name(envs, target: str) -> str:
    """The shipped name of a model of several envs: ``all-<target>`` for all 8, else ``a+b-<target>``."""
    return f"{'all' if sorted(envs) == sorted(ENVS) else '+'.join(envs)}-{target}"


def multi_env_models(root, target: str):
    """[(path, envs)] of the shipped multi-environment models of ``target`` in ``root``, by name
    (``all-<target>.pt`` or ``<env>+<env>...-<target>.pt``), sorted."""
    out = []
    for p in sorted(Path(root).glob(f"*-{target}.pt")):
        prefix = p.name[: -len(f"-{target}.pt")]
        if prefix in ENVS:
            continue
        try:
            out.append((p, parse_envs(prefix.replace("+", ","))))
        except ValueError:
            continue
    return out


def best_shipped(root, env: str) -> Optional[Path]:
    """The shipped model of ``env`` with the lowest learned-greedy search cost on the validation split
    (from each model's ``.json`` figures), whatever its target: the model behind ``learned-greedy``.
    None when no model of ``env`` has figures (then learned-greedy takes the sparse one)."""
    best = None
    for target in ("sparse", "bd", "sparse-td"):  # ties go to the paper's Table 2 target, sparse
        path = shipped_path(root, env, target)
        fig = Path(root) / f"{env}-{target}.json"
        if not (path.exists() and fig.exists()):
            continue
        try:
            cost = float(json.loads(fig.read_text())["eval"]["learned_search_cost"])
        except (ValueError, KeyError, TypeError):
            continue
        if math.isfinite(cost) and (best is None or cost < best[0]):
            best = (cost, path)
    return None if best is None else best[1]


def load_shipped(root, envs, providers_needed, device="cpu", backend=None) -> Dict[str, Dict[str, object]]:
    """{env: {provider name: LearnedHeuristic}} of the shipped models that exist, for the asked providers."""
    from tkheur.learning.heuristic import LearnedHeuristic

    out = {}
    cache = {}
    for env in envs:
        for prov in providers_needed:
            path = best_shipped(root, env) if prov == "learned" else None
            path = path or shipped_path(root, env, TARGET_OF_PROVIDER[prov])
            if not path.exists():  # a multi-environment model of that target that covers env
                path = next((p for p in multi_env_models(root, TARGET_OF_PROVIDER[prov]) if env in p[1]), (path, None))[0]
            if path.exists():
                if path not in cache:
                    cache[path] = LearnedHeuristic(path, device, **({"backend": backend} if backend else {}))
                out.setdefault(env, {})[prov] = cache[path]
    return out
