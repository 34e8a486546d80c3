"""SaIL (Bhardwaj et al., "Learning Heuristic Search via Imitation", CoRL 2017), measured beside the CNN.

SaIL learns a heuristic per vertex, from features of the vertex and of the search so far, by
imitating a clairvoyant oracle (the exact cost-to-go) in DAgger rounds:

map + goal -> static features (coordinates, distances, obstacle distance) -> greedy search where each
pushed vertex's h is a small MLP of its features at push time (g, depth, expansions so far) ->
a path; training rolls in with a mix of the learner and the oracle, collects ``k`` open-list states
per map with the oracle's labels, aggregates them and refits the MLP.

The features (:data:`FEATURES`), each divided by the map's diagonal D (the coordinates too, so that
a feature does not depend on where the map sits), the expansions by the map's cell count:

- the vertex's row and column, the goal's row and column;
- its Euclidean and Manhattan distance to the goal;
- its distance to the nearest obstacle (exact EDT; 1 on a map without obstacles);
- its g (cost so far through the parent that pushed it), its depth in the search tree (edges from the
  start), and the number of vertices expanded so far when it was pushed.

Where this follows the authors' public code (``SaIL/planners/sail_planner.py``, ``SaIL/agents/sail_agent.py``,
``SaIL/learners``): the feature list (without their direction to the nearest obstacle), the MLP
(two hidden layers of 100 and 50 ReLU units, one linear output, squared error), the mixture policy
(with probability beta the oracle's best open vertex is expanded, else the learner's), the ``k``
states per map drawn uniformly over the rollout's steps from the open list, the aggregation, and the
pick of the round with the fewest expansions on held-out maps. Where it differs: fixed per-map scales
instead of their min-max normalisation of each feature vector (which mixes units), beta = beta0^i
as in the paper (their code holds beta at 0), Adam instead of RMSProp, and Algorithm 1's search rules
(re-opening, dead cells, the kernels' tie order) instead of their planner's.

The search calls the MLP once per expansion, on the improving successors (at most 8), in numpy:
that is SaIL's cost, and eval's search time for ``sail-greedy`` includes it.
"""

import heapq
import math
import time
from dataclasses import asdict, dataclass
from typing import List, NamedTuple, Optional, Sequence, Tuple

import numpy as np
import torch
from torch import nn

from tkheur.grid.fields import obstacle_distance
from tkheur.grid.planning import SearchResult, path_cost, successors

FEATURES = (
    "row",
    "col",
    "goal_row",
    "goal_col",
    "euclid",
    "manhattan",
    "obstacle_distance",
    "g",
    "depth",
    "expansions",
)
"""The per-vertex features, in input order (see the module docstring for their scales)."""
STATIC = 7
"""The first STATIC features depend on the map and the goal only; the rest on the search state."""


@dataclass(frozen=True)
class SailNetConfig:
    """Architecture of :class:`SailNet`; saved in every SaIL checkpoint."""

    inputs: int = len(FEATURES)
    """Input features per vertex."""
    hidden: Tuple[int, ...] = (100, 50)
    """Units of the hidden ReLU layers (the authors' network)."""

    def to_dict(self) -> dict:
        return {"inputs": self.inputs, "hidden": list(self.hidden)}

    @classmethod
    def from_dict(cls, d: dict) -> "SailNetConfig":
        return cls(int(d["inputs"]), tuple(int(x) for x in d["hidden"]))


class SailNet(nn.Module):
    """Features (K, 10) -> cost-to-go / D (K,): an MLP of ReLU layers and a linear output."""

    def __init__(self, cfg: SailNetConfig = SailNetConfig()):
        super().__init__()
        self.cfg = cfg
        sizes = (cfg.inputs,) + tuple(cfg.hidden)
        layers: List[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        layers.append(nn.Linear(sizes[-1], 1))
        self.body = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)[:, 0]  # (K,)

    def numpy_layers(self) -> List[Tuple[np.ndarray, np.ndarray]]:
        """[(W (in, out) float32, b (out,) float32)] of each linear layer, for :class:`SailScorer`."""
        return [
            (m.weight.detach().float().cpu().numpy().T.copy(), m.bias.detach().float().cpu().numpy().copy())
            for m in self.body
            if isinstance(m, nn.Linear)
        ]


class SailScorer:
    """The learned heuristic of one map and goal: h in cells of vertices from their features.

    Holds the map's static features (H, W, 7) and the MLP as numpy arrays; ``__call__(cells (K, 2),
    g (K,), depth (K,), expansions)`` -> h (K,) float64 in cells."""

    def __init__(self, layers, free: np.ndarray, goal, residual: bool = True):
        self.layers, self.residual = layers, float(residual)
        self.static, self.scale, self.n = static_features(free, goal), diagonal(free.shape), free.size

    def features(self, cells: np.ndarray, g: np.ndarray, depth: np.ndarray, expansions: int) -> np.ndarray:
        """(K, 10) float32 features of ``cells`` at push time."""
        x = np.empty((len(cells), len(FEATURES)), np.float32)
        x[:, :STATIC] = self.static[cells[:, 0], cells[:, 1]]
        x[:, STATIC] = g / self.scale
        x[:, STATIC + 1] = depth / self.scale
        x[:, STATIC + 2] = expansions / self.n
        return x

    def __call__(self, cells: np.ndarray, g: np.ndarray, depth: np.ndarray, expansions: int) -> np.ndarray:
        z = x = self.features(cells, g, depth, expansions)
        for i, (w, b) in enumerate(self.layers):
            z = z @ w + b
            if i < len(self.layers) - 1:
                np.maximum(z, 0.0, out=z)
        return (z[:, 0].astype(np.float64) + self.residual * x[:, 4]) * self.scale


def diagonal(shape) -> float:
    """The map's diagonal in cells, the scale of every distance feature and of the output."""
    return float(math.hypot(*shape))


def static_features(free: np.ndarray, goal) -> np.ndarray:
    """The map-and-goal features of every cell, float32 (H, W, 7), each / the diagonal: row, column,
    goal row, goal column, Euclidean and Manhattan distance to the goal, obstacle distance (clipped at 1)."""
    H, W = free.shape
    D = diagonal(free.shape)
    r, c = np.meshgrid(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64), indexing="ij")
    dr, dc = r - goal[0], c - goal[1]
    out = np.empty((H, W, STATIC), np.float32)
    out[..., 0], out[..., 1] = r / D, c / D
    out[..., 2], out[..., 3] = goal[0] / D, goal[1] / D
    out[..., 4] = np.hypot(dr, dc) / D
    out[..., 5] = (np.abs(dr) + np.abs(dc)) / D
    out[..., 6] = np.minimum(obstacle_distance(free) / D, 1.0)
    return out


class Rollout(NamedTuple):
    """A search with the learned heuristic: its result, and the states it collected for training
    (features (k, 10) float32 at push time, oracle labels (k,) cost-to-go / D)."""

    result: SearchResult
    features: np.ndarray
    labels: np.ndarray


def greedy_search(
    free: np.ndarray,
    start,
    goal,
    score,
    *,
    reopen: bool = True,
    corner_cutting: bool = True,
    max_expansions: Optional[int] = None,
    oracle: Optional[np.ndarray] = None,
    beta: float = 0.0,
    k: int = 0,
    rng: Optional[np.random.Generator] = None,
) -> Rollout:
    """Algorithm 1 (greedy best-first, lazy deletion, the kernels' neighbour and tie order) where a
    pushed vertex's key is ``score(cells, g, depth, expansions)``, called once per expansion on its
    improving successors; an inf score marks a dead cell (never pushed).

    For DAgger: with ``oracle`` (the exact cost-to-go (H, W)) each expansion takes, with probability
    ``beta``, the open vertex of least cost-to-go instead of the learner's; and ``k`` > 0 collects
    ``k`` states drawn uniformly over the expansion steps (reservoir sampling), each a random open
    vertex of that step with its push-time features and its label ``oracle / D``."""
    rng = rng or np.random.default_rng(0)
    s, goal = tuple(int(x) for x in start), tuple(int(x) for x in goal)
    g, depth, parent, closed = {s: 0.0}, {s: 0}, {}, set()
    feats = [score.features(np.array([s]), np.zeros(1), np.zeros(1), 0)[0]] if k else []
    heap = [(float(score(np.array([s]), np.zeros(1), np.zeros(1), 0)[0]), 0, s)]
    oheap = [(float(oracle[s]), 0, s)] if oracle is not None else None
    pushes, expanded, found, steps = 1, 0, False, 0
    picked: List[Tuple[int, tuple]] = []  # reservoir of (push order, vertex)
    while heap:
        use_oracle = oheap is not None and beta > 0 and rng.random() < beta
        _, _, v = heapq.heappop(oheap if use_oracle else heap)
        if v in closed:
            continue
        if k:
            steps += 1
            _reservoir(picked, _open_entry(heap, closed, rng), steps, k, rng)
        closed.add(v)
        expanded += 1
        if v == goal:
            found = True
            break
        if max_expansions is not None and expanded >= max_expansions:
            break
        succ = [(u, g[v] + c) for u, c in successors(free, v, corner_cutting)]
        succ = [(u, ng) for u, ng in succ if ng < g.get(u, math.inf) and (reopen or u not in closed)]
        if not succ:
            continue
        cells = np.array([u for u, _ in succ], np.int64)
        ngs = np.array([ng for _, ng in succ])
        dep = np.full(len(succ), depth[v] + 1.0)
        hs = score(cells, ngs, dep, expanded)
        if k:
            fs = score.features(cells, ngs, dep, expanded)
        for i, (u, ng) in enumerate(succ):
            if not hs[i] < 1e30:
                continue
            g[u], parent[u], depth[u] = ng, v, depth[v] + 1
            heapq.heappush(heap, (float(hs[i]), pushes, u))
            if oheap is not None:
                heapq.heappush(oheap, (float(oracle[u]), pushes, u))
            if k:
                feats.append(fs[i])
            pushes += 1
            closed.discard(u)
    result = _result(found, parent, s, goal, expanded, pushes)
    if not k or oracle is None:
        return Rollout(result, np.zeros((0, len(FEATURES)), np.float32), np.zeros(0, np.float32))
    X = np.array([feats[o] for o, _ in picked], np.float32).reshape(-1, len(FEATURES))
    y = np.array([oracle[u] for _, u in picked], np.float32) / diagonal(free.shape)
    if getattr(score, "residual", 0.0):  # the MLP learns the cost-to-go over the straight line
        y = y - X[:, 4]
    return Rollout(result, X, y)


def _result(found: bool, parent: dict, s, goal, expanded: int, pushes: int) -> SearchResult:
    """The SearchResult of a finished search: the path walked back from the goal by the parents."""
    if not found:
        return SearchResult(False, np.zeros((0, 2), np.int64), math.inf, expanded, pushes)
    path = [goal]
    while path[-1] != s:
        path.append(parent[path[-1]])
    p = np.array(path[::-1], np.int64)
    return SearchResult(True, p, path_cost(p), expanded, pushes)


def _reservoir(picked: list, cand, steps: int, k: int, rng) -> None:
    """Reservoir sampling: after ``steps`` candidates, ``picked`` holds ``k`` of them, each equally likely."""
    if cand is None:
        return
    if len(picked) < k:
        picked.append(cand)
    elif (j := int(rng.integers(steps))) < k:
        picked[j] = cand


def _open_entry(heap, closed, rng, tries: int = 8):
    """(push order, vertex) of a random open entry of ``heap`` (None when a few draws find none)."""
    for _ in range(tries if heap else 0):
        _, order, u = heap[int(rng.integers(len(heap)))]
        if u not in closed:
            return order, u
    return None


@dataclass
class SailConfig:
    """Everything a SaIL training run depends on; saved in its checkpoint."""

    env: str = "forest"
    """Environment type: one of the 8 of the dataset."""
    rounds: int = 8
    """DAgger rounds (the authors' N)."""
    maps_per_round: int = 40
    """Train maps rolled out per round (the authors' m); each round draws its own."""
    k: int = 50
    """States collected per rolled-out map (the authors' k)."""
    episode: int = 4000
    """Expansions at most per training rollout (the authors' T)."""
    beta0: float = 0.7
    """Mixing: round i expands the oracle's choice with probability beta0**i (round 0: the oracle alone)."""
    epochs: int = 20
    """Passes over the aggregated dataset per round."""
    batch_size: int = 256
    """States per optimiser step."""
    lr: float = 0.001
    """Adam learning rate."""
    val_maps: int = 30
    """Selection maps (the env's selection split) on which every round's learner is scored; the round
    with the fewest mean expansions is the run's pick (best.pt)."""
    val_expansions: int = 40000
    """Expansions at most per selection search (a capped search counts its cap)."""
    seed: int = 0
    """Seed of the map draws, the rollouts, the sampling and the weights."""
    out: str = "runs/forest-sail"
    """Folder for model.pt (every round), best.pt and metrics.csv."""
    data_dir: Optional[str] = None
    """Dataset folder; None means $TKHEUR_DATA, and without it generated maps."""
    generated_maps: int = 200
    """Size of the generated pools when there is no dataset."""
    threads: int = 0
    """Torch threads (0 = torch's default)."""

    def to_dict(self) -> dict:
        return asdict(self)


def fit(net: SailNet, X: np.ndarray, y: np.ndarray, cfg: SailConfig, gen: torch.Generator) -> float:
    """``cfg.epochs`` passes of Adam on the squared error over (X, y); the last pass's mean loss."""
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    Xt, yt = torch.from_numpy(X), torch.from_numpy(y)
    loss_sum = 0.0
    for _ in range(cfg.epochs):
        order = torch.randperm(len(Xt), generator=gen)
        loss_sum, n = 0.0, 0
        for i in range(0, len(order), cfg.batch_size):
            idx = order[i : i + cfg.batch_size]
            loss = ((net(Xt[idx]) - yt[idx]) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            loss_sum, n = loss_sum + float(loss.detach()) * len(idx), n + len(idx)
        loss_sum /= max(n, 1)
    return loss_sum


def score_maps(net: SailNet, queries: Sequence[tuple], max_expansions: int) -> Tuple[float, int]:
    """(mean expansions, maps solved) of sail-greedy with ``net`` over ``queries`` [(free, s, g)];
    a search stopped at ``max_expansions`` counts its cap."""
    layers = net.numpy_layers()
    total, solved = 0, 0
    for free, s, g in queries:
        res = greedy_search(free, s, g, SailScorer(layers, free, g), max_expansions=max_expansions).result
        total += res.expanded
        solved += int(res.found)
    return total / max(len(queries), 1), solved


def check_sail_config(cfg: SailConfig) -> None:
    """Raise FieldError naming the first bad field of ``cfg``."""
    from tkheur.core.errors import FieldError
    from tkheur.grid.maps import ENVS

    if cfg.env not in ENVS:
        raise FieldError("env", f"unknown environment {cfg.env!r}; choose from {', '.join(ENVS)}")
    for name in ("rounds", "maps_per_round", "k", "episode", "epochs", "batch_size", "val_maps", "val_expansions"):
        v = getattr(cfg, name)
        if not isinstance(v, int) or v < 1:
            raise FieldError(name, f"must be a positive integer, got {v!r}")
    if not (0.0 <= cfg.beta0 <= 1.0):
        raise FieldError("beta0", f"must be in [0, 1], got {cfg.beta0}")
    if not (cfg.lr > 0 and math.isfinite(cfg.lr)):
        raise FieldError("lr", f"must be a positive number, got {cfg.lr}")


def sail_maps(cfg: SailConfig, say):
    """(train pool [(free, s, g, cost-to-go)], selection queries [(free, s, g)]) of ``cfg.env``: the
    dataset's train-fit and selection splits, else seeded generated maps; unsolvable maps left out."""
    from tkheur.grid.fields import cost_to_go
    from tkheur.grid.generators import generate_maps
    from tkheur.grid.maps import data_dir, dataset_files, default_query, load_map

    root = data_dir(cfg.data_dir)
    if root is not None:
        train = [load_map(f) for f in dataset_files(root, cfg.env, "train-fit")]
        sel = [load_map(f) for f in dataset_files(root, cfg.env, "selection")[: cfg.val_maps]]
        say(f"sail: {len(train)} train-fit maps and the first {len(sel)} selection maps of {root / cfg.env}")
    else:
        train = generate_maps(cfg.env, cfg.generated_maps, seed=cfg.seed)
        sel = generate_maps(cfg.env, cfg.val_maps, seed=cfg.seed + 1)
        say(f"sail: no dataset; {len(train)} generated train maps (seed {cfg.seed}), {len(sel)} selection maps")
    pool = []
    for free in train:
        s, g = default_query(cfg.env, free.shape)
        if free[s] and free[g]:
            ctg = cost_to_go(free, g).astype(np.float64)
            if math.isfinite(ctg[s]):
                pool.append((free, s, g, ctg))
    queries = []
    for free in sel:
        s, g = default_query(cfg.env, free.shape)
        if free[s] and free[g] and math.isfinite(cost_to_go(free, g)[s]):
            queries.append((free, s, g))
    if not pool or not queries:
        from tkheur.core.errors import FieldError

        raise FieldError("env", f"no solvable {'train' if not pool else 'selection'} map of {cfg.env}")
    return pool, queries


def dagger_round(net: SailNet, pool, cfg: SailConfig, i: int) -> Tuple[np.ndarray, np.ndarray, float]:
    """Round ``i``'s rollouts: ``cfg.maps_per_round`` maps of ``pool`` drawn with the round's seed,
    each searched with the mixture policy (beta = beta0**i) for at most ``cfg.episode`` expansions,
    ``cfg.k`` states each: (features (n, 10), labels (n,), mean expansions)."""
    rng = np.random.default_rng([cfg.seed, i])
    beta = cfg.beta0**i
    layers = net.numpy_layers()
    picks = rng.choice(len(pool), size=cfg.maps_per_round, replace=len(pool) < cfg.maps_per_round)
    Xs, ys, exp = [], [], []
    for j in picks:
        free, s, g, ctg = pool[int(j)]
        roll = greedy_search(
            free, s, g, SailScorer(layers, free, g), max_expansions=cfg.episode, oracle=ctg, beta=beta, k=cfg.k, rng=rng
        )
        Xs.append(roll.features)
        ys.append(roll.labels)
        exp.append(roll.result.expanded)
    return np.concatenate(Xs), np.concatenate(ys), float(np.mean(exp))


def sail_checkpoint(net: SailNet, cfg: SailConfig, rounds: int, X, y, metrics, best) -> dict:
    """The checkpoint of a SaIL run after ``rounds`` rounds: weights, config, the aggregated dataset
    (a resume goes on from it) and the per-round metrics."""
    return {
        "model": net.state_dict(),
        "model_config": net.cfg.to_dict(),
        "config": {**cfg.to_dict(), "method": "sail"},
        "step": int(rounds),
        "rng": {},
        "optimizer": {},
        "dataset": {"X": torch.from_numpy(np.ascontiguousarray(X)), "y": torch.from_numpy(np.ascontiguousarray(y))},
        "metrics": list(metrics),
        "best": best,
    }


def run_dagger(cfg: SailConfig, say, resume: Optional[dict] = None) -> dict:
    """Train SaIL: ``cfg.rounds`` DAgger rounds, each rolled out, aggregated, refitted and scored on
    the selection maps; ``model.pt`` is written after every round, ``best.pt`` on each new best, both
    atomically. ``resume``: the checkpoint of an interrupted run (it goes on from its last round).
    Returns the best round's metrics row."""
    from pathlib import Path

    from tkheur.core.files import atomic_write_text
    from tkheur.learning.checkpoint import save_checkpoint

    check_sail_config(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    pool, queries = sail_maps(cfg, say)
    net = SailNet()
    X, y = np.zeros((0, len(FEATURES)), np.float32), np.zeros(0, np.float32)
    metrics, best, first = [], None, 0
    if resume is not None:
        net.load_state_dict(resume["model"])
        X, y = resume["dataset"]["X"].numpy(), resume["dataset"]["y"].numpy()
        metrics, best, first = list(resume["metrics"]), resume.get("best"), int(resume["step"])
        say(f"sail: resumed after round {first} ({len(X)} states)")
    gen = torch.Generator().manual_seed(cfg.seed)
    for i in range(first, cfg.rounds):
        t0 = time.perf_counter()
        Xi, yi, roll_exp = dagger_round(net, pool, cfg, i)
        X, y = np.concatenate([X, Xi]), np.concatenate([y, yi])
        loss = fit(net, X, y, cfg, gen)
        mean_exp, solved = score_maps(net, queries, cfg.val_expansions)
        row = {"round": i + 1, "beta": cfg.beta0**i, "states": len(X), "loss": loss, "rollout_expansions": roll_exp}
        row.update(selection_expansions=mean_exp, selection_solved=solved, seconds=time.perf_counter() - t0)
        metrics.append(row)
        if best is None or mean_exp < best["selection_expansions"]:
            best = row
            save_checkpoint(out / "best.pt", sail_checkpoint(net, cfg, i + 1, X[:0], y[:0], metrics, best))
        save_checkpoint(out / "model.pt", sail_checkpoint(net, cfg, i + 1, X, y, metrics, best))
        atomic_write_text(out / "metrics.csv", metrics_csv(metrics))
        say(
            f"sail round {i + 1}/{cfg.rounds}: beta {row['beta']:.3f}, {len(X):,} states, loss {loss:.5f}, "
            f"selection expansions {mean_exp:,.0f} ({solved}/{len(queries)} solved), {row['seconds']:.0f} s"
        )
    return best


def metrics_csv(metrics) -> str:
    """The per-round rows as CSV (header first)."""
    keys = list(metrics[0])
    return "\n".join([",".join(keys)] + [",".join(f"{m[k]}" for k in keys) for m in metrics]) + "\n"


class SailModel:
    """A trained SaIL heuristic, rebuilt from its checkpoint alone: ``scorer(free, goal)`` gives the
    :class:`SailScorer` of one map (its static features, the obstacle distance among them, are the
    map's feature time)."""

    def __init__(self, path):
        from tkheur.learning.checkpoint import CheckpointError, load_checkpoint

        ckpt = load_checkpoint(path)
        if ckpt["config"].get("method") != "sail":
            raise CheckpointError(f"{path}: not a SaIL checkpoint (a SaIL training run writes one)")
        self.path, self.config, self.step = str(path), dict(ckpt["config"]), int(ckpt["step"])
        self.env = str(self.config.get("env", ""))
        self.net = SailNet(SailNetConfig.from_dict(ckpt["model_config"]))
        self.net.load_state_dict({k: v.float() for k, v in ckpt["model"].items()})
        self.layers = self.net.numpy_layers()
        self.best = ckpt.get("best")

    def scorer(self, free: np.ndarray, goal) -> SailScorer:
        return SailScorer(self.layers, free, goal)
