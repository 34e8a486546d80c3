"""The CUDA paths: the CNN on a GPU and the Taichi kernels on the CUDA arch, against the CPU.

Marked ``cuda`` and skipped cleanly on a machine without CUDA (CI has none). Run them on a GPU with
``python -m pytest -m cuda tests/test_cuda.py``. The Taichi checks run in a child process, since a
process initialises Taichi once (here on the CPU).
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

pytestmark = [pytest.mark.cuda, pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU on this machine")]


def test_cnn_on_cuda_equals_the_cpu():
    """The learned heuristic on the GPU, float32 eager, within float32 rounding of the CPU's."""
    from tkheur.grid.generators import generate_maps
    from tkheur.learning.heuristic import LearnedHeuristic
    from tkheur.learning.model import HeuristicNet

    torch.manual_seed(0)
    net = HeuristicNet()
    ck = {
        "model": net.state_dict(),
        "model_config": net.cfg.to_dict(),
        "config": {"env": "forest", "target": "bd"},
        "step": 0,
    }
    free = generate_maps("forest", 1, seed=0)[0]
    cpu = LearnedHeuristic(ck, device="cpu", backend="eager")(free, (0, 0), (200, 200))[0]
    gpu, timing = LearnedHeuristic(ck, device="cuda", backend="eager")(free, (0, 0), (200, 200))
    np.testing.assert_allclose(gpu, cpu, rtol=1e-3, atol=1e-2)  # cuDNN's convolutions sum in another order
    assert timing.cnn_ms > 0


CHILD = r"""
import json, sys
import numpy as np
import tkheur
from tkheur.grid import reference as ref
from tkheur.grid.generators import generate_maps
assert tkheur.init("cuda") == "cuda"
free = generate_maps("forest", 1, seed=1, size=96)[0]
g = (95, 95)
free[g] = True
def gap(ours, theirs):
    return float(np.nanmax(np.abs(np.where(np.isfinite(theirs), ours - theirs, 0))))
out = {
    "ctg": gap(tkheur.cost_to_go(free, g), ref.cost_to_go(free, g)),
    "edt": float(np.abs(tkheur.obstacle_distance(free) - ref.obstacle_distance(free)).max()),
    "td": gap(tkheur.td_sweep(np.zeros(free.shape, np.float32), free, np.array([g]), 3),
              ref.td_sweep(np.zeros(free.shape), free, g, 3)),
}
print(json.dumps(out))
"""


def test_taichi_kernels_on_the_cuda_arch_equal_their_references(tmp_path):
    env = {k: v for k, v in os.environ.items()}
    p = subprocess.run(
        [sys.executable, "-c", CHILD], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
    )
    assert p.returncode == 0, p.stderr
    err = json.loads(p.stdout.strip().splitlines()[-1])
    assert err["ctg"] < 1e-3 and err["edt"] < 1e-4 and err["td"] < 1e-4, err  # float32 fields


def test_eval_on_cuda_prints_the_papers_timing_columns(tmp_path):
    """The paper-comparable figures on a GPU: features, CNN and search ms for learned-greedy beside
    euclid-astar (docs/planning.md, "On a GPU")."""
    env = {k: v for k, v in os.environ.items() if k != "TKHEUR_DATA"}
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "eval",
            "--device",
            "cuda",
            "--envs",
            "forest",
            "--limit",
            "3",
            "--methods",
            "euclid-astar,learned-greedy",
            "--out",
            str(tmp_path / "r.json"),
            "--quiet",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr
    res = {r["method"]: r for r in json.loads((tmp_path / "r.json").read_text())["results"]}
    assert (
        res["learned-greedy"]["cnn_ms_median"] > 0
        and res["learned-greedy"]["n_solved"] == res["learned-greedy"]["n_solvable"]
    )
