"""Data-parallel training under torchrun, 2 CPU processes with gloo, tiny budgets."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from tkheur.learning.checkpoint import load_checkpoint
from tkheur.learning.config import TrainConfig
from tkheur.learning.distributed import World, rank_seed
from tkheur.learning.training import Trainer

HERE = Path(__file__).resolve().parent
REPO = HERE.parent


def _env():
    env = {k: v for k, v in os.environ.items() if k not in ("TKHEUR_DATA", "WORLD_SIZE", "RANK", "LOCAL_RANK")}
    env.update(RERUN="off", OMP_NUM_THREADS="1", PYTHONPATH=str(REPO))
    return env


def torchrun(args, cwd, timeout=600):
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-port",
        str(29500 + os.getpid() % 2000),
        *args,
    ]
    return subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)


def test_ranks_agree_after_every_step_and_equal_averaged_single_process_gradients(tmp_path, monkeypatch):
    p = torchrun([str(HERE / "ddp_worker.py"), str(tmp_path), "3"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    for k in (1, 2, 3):
        a, b = (torch.load(tmp_path / f"rank{r}_step{k}.pt") for r in (0, 1))
        for n in a:
            torch.testing.assert_close(a[n], b[n], rtol=0, atol=0)  # DDP keeps the replicas identical
    # the first step by hand: each rank's own batch (its seed from (seed, rank)), gradients averaged, one Adam step
    monkeypatch.delenv("TKHEUR_DATA", raising=False)
    cfg = TrainConfig(
        env="forest",
        target="bd",
        steps=3,
        batch_size=2,
        val_maps=1,
        generated_maps=6,
        device="cpu",
        out=str(tmp_path / "ref"),
        threads=1,
        amp="off",
        compile="off",
        seed=3,
    )
    grads = []
    ref = None
    for r in (0, 1):
        t = Trainer(cfg, say=lambda *_: None)
        t.rng = np.random.default_rng(rank_seed(cfg.seed, World(r, 2)))
        main, td, _ = t.loss(*t.sample_batch())
        t.opt.zero_grad()
        (main + td).backward()
        grads.append([q.grad.clone() for q in t.model.parameters()])
        ref = ref or t
    for q, g0, g1 in zip(ref.model.parameters(), *grads):
        q.grad = (g0 + g1) / 2
    for group in ref.opt.param_groups:
        group["lr"] = ref.lr_at(0)
    ref.opt.step()
    got = torch.load(tmp_path / "rank0_step1.pt")
    for n, q in ref.model.named_parameters():
        torch.testing.assert_close(got[n], q.detach(), rtol=1e-4, atol=1e-6)  # float32 reduction order only


def test_torchrun_trains_writes_once_and_resumes_on_one_process(tmp_path):
    out = tmp_path / "run"
    p = torchrun(
        [
            "-m",
            "train",
            "--env",
            "forest",
            "--steps",
            "3",
            "--batch-size",
            "2",
            "--val-maps",
            "1",
            "--eval-every",
            "3",
            "--generated-maps",
            "6",
            "--device",
            "cpu",
            "--threads",
            "1",
            "--out",
            str(out),
        ],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stderr.count("config:") == 1 and "world_size = 2 (gloo; global batch 4)" in p.stderr  # rank 0 alone speaks
    ck = load_checkpoint(out / "model.pt")
    assert (
        ck["step"] == 3
        and ck["config"]["world_size"] == 2
        and ck["sessions"] == [{"from": 0, "to": 3, "world_size": 2}]
    )
    assert len((out / "metrics.csv").read_text().splitlines()) == 2  # header and step 3, written once
    q = subprocess.run(
        [sys.executable, "-m", "train", "--resume", "--steps", "5", "--extend-schedule", "hold", "--out", str(out)],
        cwd=tmp_path,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert q.returncode == 0, q.stderr[-3000:]
    ck = load_checkpoint(out / "model.pt")
    assert ck["step"] == 5 and ck["config"]["world_size"] == 1


def test_torchrun_with_an_ema_whose_statistics_rank_0_recomputes(tmp_path):
    """--ema with --ema-bn recompute under 2 gloo ranks: rank 0 alone re-estimates the EMA copy's
    BatchNorm statistics at each validation and checkpoint, and no rank waits for it forever."""
    out = tmp_path / "run"
    args = ["-m", "train", "--env", "forest", "--steps", "4", "--batch-size", "2", "--val-maps", "1", "--eval-every",
            "2", "--generated-maps", "6", "--device", "cpu", "--threads", "1", "--ema", "0.9", "--ema-bn",
            "recompute", "--ema-bn-batches", "1", "--out", str(out)]  # fmt: skip
    p = torchrun(args, tmp_path, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    ck = load_checkpoint(out / "model.pt")
    assert ck["step"] == 4 and ck["config"]["world_size"] == 2 and "model_train" in ck
    assert not any(torch.equal(ck["model"][k], ck["model_train"][k]) for k in ck["model"] if k.endswith("running_mean"))


def test_shutdown_frees_the_ddp_wrapper_and_its_process_group_before_exit(tmp_path):
    # with the collector off, a Trainer dropped by its last name stays alive in its reference cycle,
    # and its DDP wrapper keeps the gloo process group to the interpreter's finalization
    p = torchrun([str(HERE / "ddp_worker.py"), str(tmp_path), "1", "nogc"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert [(tmp_path / f"rank{r}_ddp_alive.txt").read_text() for r in (0, 1)] == ["0", "0"]


def test_a_dead_rank_ends_the_run_with_an_error(tmp_path):
    t0 = time.perf_counter()
    p = torchrun([str(HERE / "ddp_worker.py"), str(tmp_path), "4", "die"], tmp_path, timeout=300)
    assert p.returncode != 0
    assert time.perf_counter() - t0 < 240  # no hang: torchrun stops the other rank


def test_sigterm_checkpoints_once_and_stops_every_rank(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-port",
        str(31500 + os.getpid() % 2000),
        "-m",
        "train",
        "--env",
        "forest",
        "--steps",
        "500",
        "--batch-size",
        "2",
        "--val-maps",
        "1",
        "--eval-every",
        "1000",
        "--ckpt-every",
        "1000",
        "--log-every",
        "1",
        "--generated-maps",
        "6",
        "--device",
        "cpu",
        "--threads",
        "1",
        "--compile",
        "off",
        "--out",
        str(out),
    ]
    log = open(tmp_path / "log.txt", "w")
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=_env(), stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.time() + 300
        while "step 2/500" not in (tmp_path / "log.txt").read_text():
            assert time.time() < deadline and proc.poll() is None, (tmp_path / "log.txt").read_text()[-3000:]
            time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    text = (tmp_path / "log.txt").read_text()
    assert text.count("stopped by signal") == 1, text[-3000:]
    ck = load_checkpoint(out / "model.pt")
    assert 2 <= ck["step"] < 500


def test_cuda_with_more_ranks_than_gpus_is_a_one_line_error(tmp_path):
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    p = torchrun(
        ["-m", "train", "--device", "cuda", "--steps", "2", "--out", str(tmp_path / "x")], tmp_path, timeout=300
    )
    assert p.returncode != 0 and "train: error: --device: 'cuda'" in p.stderr
    assert "tkheur/" not in p.stderr  # each rank's one-line error; the only traceback is torchrun's own report
