"""The numeric forms a shipped model is measured under before it ships: float16 weights, and the CNN
backend it runs under ``--cnn-backend auto``."""

from pathlib import Path
from typing import Dict, NamedTuple, Optional, Sequence

from tkheur.core.progress import LOG
from tkheur.evaluation.protocol import Method, evaluate_files, summarize, summary_value
from tkheur.learning.checkpoint import load_checkpoint, save_checkpoint

FP16_TOLERANCE = 0.01
"""float16 weights ship only when their mean search cost is at most this much worse (relative) than
float32's: 1%, well inside the spread between two training seeds (see docs/models.md)."""


class BackendChoice(NamedTuple):
    """The CNN backend a shipped model runs under ``--cnn-backend auto``, and the evidence."""

    backend: str
    eager_search_cost: float
    bf16_search_cost: float
    candidate: str = "compile-bf16"
    """The bfloat16 backend measured (``compile-bf16`` in records made before ``aot-bf16``)."""
    worst_env: str = ""
    """For a model of several envs: the env where bfloat16 read worst against eager ("" otherwise)."""
    worst_env_ratio: float = float("nan")
    """Its bfloat16 / eager mean search cost there."""
    exact_ms: tuple = ()
    """When bfloat16 was refused: ((backend, median CNN ms), ...) of ``EXACT_CANDIDATES`` at the ship, the
    faster chosen (() in records made before the exact backends were timed: they chose compile)."""


def pick_backend(model: Path, files: Dict[str, list], eager_rows: Sequence = (), say=LOG.info) -> BackendChoice:
    """Measure the shipped ``model`` under ``BF16_CANDIDATE`` (``aot-bf16``) on the maps
    ``files`` ({env: [map files]}) against eager, and record the fastest backend within
    ``BACKEND_TOLERANCE`` of eager in the model file (``shipped.cnn_backend``): ``aot-bf16``, else the
    faster of the float32 ``EXACT_CANDIDATES`` on this machine (:func:`time_exact`). ``eager_rows``:
    the model's rows under eager on those maps when already evaluated (any method name); eager is run
    only without them.

    A model of several envs takes ``aot-bf16`` only when it is within the tolerance in every env as
    well as over all the maps: a mean over envs can hide one env where bfloat16 sends greedy search
    into other basins."""
    from tkheur.learning.heuristic import BACKEND_TOLERANCE, BF16_CANDIDATE, LearnedHeuristic

    model = Path(model)
    providers = {"bf16": LearnedHeuristic(model, backend=BF16_CANDIDATE)}
    methods = [Method("bf16", "greedy", "bf16")]
    if not eager_rows:
        providers["eager"] = LearnedHeuristic(model, backend="eager")
        methods.append(Method("eager", "greedy", "eager"))
    say(f"backend {model.name}: {BF16_CANDIDATE} against eager on {sum(len(f) for f in files.values())} maps")
    rows = [r._replace(method="eager") for r in eager_rows] + evaluate_files(files, methods, providers)
    sm = summarize([r._replace(env="all") for r in rows])
    bf16 = summary_value(sm, "bf16", "search_cost_mean")
    eager = summary_value(sm, "eager", "search_cost_mean")
    within = bf16 <= eager * (1 + BACKEND_TOLERANCE)
    worst = worst_env(summarize(rows)) if len(files) > 1 else None
    if worst is not None:
        within = within and worst[1] <= 1 + BACKEND_TOLERANCE
    exact = () if within else time_exact(model, say)
    choice = BF16_CANDIDATE if within else min(exact, key=lambda t: t[1])[0]
    ckpt = load_checkpoint(model)
    ckpt["shipped"] = {
        **(ckpt.get("shipped") or {}),
        "cnn_backend": choice,
        "backend_evidence": {
            "eager_search_cost": eager,
            "bf16_search_cost": bf16,
            "tolerance": BACKEND_TOLERANCE,
            "candidate": BF16_CANDIDATE,
            **({"worst_env": worst[0], "worst_env_ratio": worst[1]} if worst else {}),
            **({"exact_ms": [list(t) for t in exact]} if exact else {}),
        },
    }
    save_checkpoint(model, ckpt)
    return BackendChoice(choice, eager, bf16, BF16_CANDIDATE, *(worst or ("", float("nan"))), exact)


def time_exact(model: Path, say=LOG.info, side: int = 224, repeats: int = 30) -> tuple:
    """((backend, median ms), ...): the CNN of ``model`` on one (1, 3, side, side) input under each of
    ``EXACT_CANDIDATES``, after each one's warm-up (compilation), in turns, so that a slow moment of the
    machine hits them alike."""
    import statistics
    import time

    import torch

    from tkheur.learning.heuristic import EXACT_CANDIDATES, LearnedHeuristic

    nets = {b: LearnedHeuristic(model, backend=b) for b in EXACT_CANDIDATES}
    x = torch.zeros(1, 3, side, side).to(memory_format=torch.channels_last)
    times = {b: [] for b in nets}
    for net in nets.values():
        net.warm_up(tuple(x.shape))
    with torch.inference_mode():
        for _ in range(repeats):
            for b, net in nets.items():
                t0 = time.perf_counter()
                net.cnn(x)
                times[b].append((time.perf_counter() - t0) * 1e3)
    out = tuple((b, round(statistics.median(t), 3)) for b, t in times.items())
    say(f"backend {Path(model).name}: bfloat16 refused; float32 " + ", ".join(f"{b} {t:.2f} ms" for b, t in out))
    return out


def worst_env(summary) -> Optional[tuple]:
    """(env, bf16 / eager mean search cost) of the env where bfloat16 reads worst against eager, from a
    per-(env, method) summary holding both; None when no env has both."""
    envs = dict.fromkeys(s["env"] for s in summary)
    ratios = []
    for env in envs:
        by = {s["method"]: s["search_cost_mean"] for s in summary if s["env"] == env}
        if "bf16" in by and "eager" in by and by["eager"] > 0:
            ratios.append((env, by["bf16"] / by["eager"]))
    return max(ratios, key=lambda t: t[1]) if ratios else None
