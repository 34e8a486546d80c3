"""Where the shipped models live and which one serves a learned method: the one model registry.

``models/<env>-<target>.pt`` per environment and target, and ``all-<target>.pt`` (or
``<env>+<env>-<target>.pt``) for models of several environments. :func:`resolve_models` is what every
command calls to get the heuristics of the learned methods it runs.
"""

import json
import math
import os
from pathlib import Path
from typing import Dict, NamedTuple, Optional

from tkheur.core.errors import FieldError
from tkheur.core.files import absolute
from tkheur.core.progress import LOG
from tkheur.grid.maps import ENVS, parse_envs

MODELS_ENV = "TKHEUR_MODELS"
GENERAL_NAME = "general"
"""The shipped name of the model of any map (trained on ``--env general``): ``models/general.pt``."""


TARGET_OF_PROVIDER = {
    "learned": "sparse",
    "learned-sparse": "sparse",
    "learned-bd": "bd",
    "learned-sparse-td": "sparse-td",
}
"""Which shipped model serves each learned heuristic. learned-greedy ("learned") takes the env's best
shipped model on the validation split (:func:`best_shipped`), the sparse one when none has figures."""


def models_dir(given=None) -> Path:
    """The shipped models' folder: ``given``, else ``$TKHEUR_MODELS``, else ``models/`` of this checkout."""
    if given:
        return Path(absolute(given))
    if os.environ.get(MODELS_ENV):
        return Path(absolute(os.environ[MODELS_ENV]))
    return Path(__file__).resolve().parents[2] / "models"


MODEL_SIZES = ("paper", "small", "fast")
"""The shipped model sizes (``tkheur.learning.model.SIZES``): ``<env>-<target>.pt`` is the paper's
network, ``<env>-<target>-small.pt`` and ``<env>-<target>-fast.pt`` its students."""


def size_suffix(size: str) -> str:
    """The file-name suffix of a model size: '' for the paper's network, ``-small`` or ``-fast`` for a student."""
    if size not in MODEL_SIZES:
        raise FieldError("model_size", f"unknown size {size!r}; choose from {', '.join(MODEL_SIZES)}")
    return "" if size == "paper" else f"-{size}"


def shipped_path(root, env: str, target: str, size: str = "paper") -> Path:
    """Where the shipped model of (env, target) and model ``size`` lives under ``root``."""
    return Path(root) / f"{env}-{target}{size_suffix(size)}.pt"


def general_path(root=None, size: str = "paper") -> Path:
    """Where the model of any map lives: ``general.pt`` (``general-small.pt``) in :func:`models_dir`."""
    return models_dir(root) / f"{GENERAL_NAME}{size_suffix(size)}.pt"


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


def best_shipped(root, env: str, size: str = "paper") -> Optional[Path]:
    """The shipped model of ``env`` with the lowest learned-greedy search cost, whatever its target:
    the model behind ``learned-greedy``. The costs compared are the selection split's when every
    candidate has them, else the validation split's (models shipped before the split). None when no
    model of ``env`` has figures (then learned-greedy takes the sparse one)."""
    figures = {}
    for target in ("sparse", "bd", "sparse-td"):  # ties go to the paper's Table 2 target, sparse
        path = shipped_path(root, env, target, size)
        fig = path.with_suffix(".json")
        if path.exists() and fig.exists():
            try:
                figures[path] = json.loads(fig.read_text())
            except ValueError:
                continue
    split = "selection" if figures and all("selection" in f for f in figures.values()) else "eval"
    best = None
    for path, fig in figures.items():
        try:
            cost = float(fig[split]["learned_search_cost"])
        except (KeyError, TypeError, ValueError):
            continue
        if math.isfinite(cost) and (best is None or cost < best[0]):
            best = (cost, path)
    return None if best is None else best[1]


def shipped_model(root, env: str, provider: str, size: str = "paper") -> Path:
    """The file that serves ``provider`` on ``env`` at model ``size``: learned-greedy's pick
    (:func:`best_shipped`) or the provider's target; where ``size`` ships none, the paper's network.
    The path may not exist (then a multi-environment model may serve; see :func:`load_shipped`)."""
    for s in dict.fromkeys((size, "paper")):
        path = best_shipped(root, env, s) if provider == "learned" else None
        path = path or shipped_path(root, env, TARGET_OF_PROVIDER[provider], s)
        if path.exists():
            return path
    return path


def load_shipped(
    root, envs, providers_needed, device="cpu", backend=None, size: str = "paper"
) -> Dict[str, Dict[str, object]]:
    """{env: {provider name: LearnedHeuristic}} of the shipped models that exist, for the asked
    providers, at model ``size`` where it ships one (else the paper's network)."""
    from tkheur.learning.heuristic import LearnedHeuristic

    out = {}
    cache = {}
    for env in envs:
        for prov in providers_needed:
            path = shipped_model(root, env, prov, size)
            if not path.exists():  # a multi-environment model of that target that covers env
                path = next((p for p in multi_env_models(root, TARGET_OF_PROVIDER[prov]) if env in p[1]), (path, None))[
                    0
                ]
            if path.exists():
                if path not in cache:
                    cache[path] = LearnedHeuristic(path, device, **({"backend": backend} if backend else {}))
                out.setdefault(env, {})[prov] = cache[path]
    return out


class ModelSet(NamedTuple):
    """The learned heuristics of a command, per env: ``models`` {env: [LearnedHeuristic]} (each once,
    in order), ``providers`` {env: {provider name: LearnedHeuristic}} (what each learned method
    searches with) and ``learned`` {env: learned-greedy's model}."""

    models: Dict[str, list]
    providers: Dict[str, Dict[str, object]]
    learned: Dict[str, object]


def load_model_files(specs, envs, device="cpu", backend=None) -> Dict[str, list]:
    """{env: [LearnedHeuristic]} in the given order from model files ``specs``, each ``PATH`` or
    ``ENV=PATH``. One bare ``PATH`` alone serves every env in ``envs``; otherwise a bare path serves
    the envs its checkpoint was trained on (FieldError ``model`` when it does not say)."""
    from tkheur.learning.heuristic import DEFAULT_BACKEND, LearnedHeuristic

    out, bare, cache = {}, [], {}

    def add(env, h):
        if h not in out.setdefault(env, []):
            out[env].append(h)

    def get(path):
        if path not in cache:
            cache[path] = LearnedHeuristic(path, device, backend or DEFAULT_BACKEND)
        return cache[path]

    for spec in specs:
        env, sep, path = spec.partition("=")
        if sep and env in ENVS:
            add(env, get(path))
        else:
            bare.append(spec)
    if len(bare) == 1 and not out:
        h = get(bare[0])
        return {env: [h] for env in envs}
    for path in bare:
        h = get(path)
        if not h.envs:
            raise FieldError("model", f"{path} does not say which env it was trained on; pass ENV={path}")
        for env in h.envs:  # a multi-environment model serves each of its environments
            add(env, h)
    return out


def providers_of(models) -> dict:
    """Heuristic providers of one env's models: ``learned`` is the first, ``learned-<target>`` the first
    of each target."""
    providers = {}
    for h in reversed(models):  # the first model given wins
        providers["learned"] = h
        providers[f"learned-{h.target}"] = h
    return providers


def resolve_models(
    envs, wanted, model_files=(), models_root=None, device="cpu", backend=None, say=LOG.info, size: str = "paper"
) -> ModelSet:
    """The learned heuristics that the learned methods ``wanted`` ({method name: provider}, e.g.
    ``{"learned-greedy": "learned", "learned-bd-greedy": "learned-bd"}``) search with on ``envs``:
    from ``model_files`` (see :func:`load_model_files`) when given, else the
    shipped models under ``models_root`` (:func:`models_dir`) at model ``size`` (the paper's network
    where that size ships none). FieldError ``model`` when a wanted provider has no model in any env;
    ``say`` names the envs a provider leaves out, and those where a small model was asked for and the
    paper's network serves."""
    models = load_model_files(model_files, envs, device, backend) if model_files else {}
    providers = {env: providers_of(hs) for env, hs in models.items()}
    if wanted and not model_files:
        root = models_dir(models_root)
        providers = load_shipped(root, envs, list(dict.fromkeys(wanted.values())), device, backend, size)
        if size != "paper":
            paper = sorted({e for e, p in providers.items() for h in p.values() if h.size != size})
            if paper:
                say(f"no {size} model shipped for {', '.join(paper)}; the paper's network serves there")
        for method, prov in wanted.items():
            have = [e for e in envs if prov in providers.get(e, {})]
            if not have:
                raise FieldError(
                    "model",
                    f"no shipped model in {root} for {method} (target {TARGET_OF_PROVIDER[prov]}); "
                    "train one or pass {model} PATH",
                    "model",
                )
            if len(have) < len(envs):
                say(f"{method}: no shipped model for {', '.join(e for e in envs if e not in have)}; left out there")
        models = {env: list(dict.fromkeys(p.values())) for env, p in providers.items()}
    learned = {env: p["learned"] for env, p in providers.items() if "learned" in p}  # learned-greedy's model
    return ModelSet(models, providers, learned)


def sail_path(root, env: str) -> Path:
    """Where the shipped SaIL model of ``env`` lives under ``root``."""
    return Path(root) / f"{env}-sail.pt"


def load_sail_models(envs, models_root=None, model_files=(), say=LOG.info) -> Dict[str, object]:
    """{env: SailModel} for ``sail-greedy``: from ``model_files`` (each a checkpoint serving the env it
    was trained on) when given, else the shipped ``<env>-sail.pt`` under ``models_root``. FieldError
    ``sail_model`` when no env has one; ``say`` names the envs left out."""
    from tkheur.learning.sail import SailModel

    out = {}
    if model_files:
        for path in model_files:
            m = SailModel(path)
            out[m.env] = m
    else:
        root = models_dir(models_root)
        out = {env: SailModel(sail_path(root, env)) for env in envs if sail_path(root, env).exists()}
    if not any(env in out for env in envs):
        where = ", ".join(str(p) for p in model_files) if model_files else str(models_dir(models_root))
        raise FieldError(
            "sail_model",
            f"no SaIL model for {', '.join(envs)} in {where}; train one (method sail)",
        )
    missing = [e for e in envs if e not in out]
    if missing:
        say(f"sail-greedy: no SaIL model for {', '.join(missing)}; left out there")
    return out
