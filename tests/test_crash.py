"""Crash safety: signals checkpoint and exit; SIGKILL never leaves a torn checkpoint."""

import os
import signal
import subprocess
import sys
import time

import pytest

from tkheur.learning.checkpoint import load_checkpoint

ARGS = [
    "--env",
    "forest",
    "--batch-size",
    "2",
    "--val-maps",
    "2",
    "--eval-every",
    "50",
    "--generated-maps",
    "6",
    "--device",
    "cpu",
    "--threads",
    "1",
    "--log-every",
    "1",
]


def start_train(out, steps, ckpt_every, cwd):
    env = {k: v for k, v in os.environ.items() if k != "TKHEUR_DATA"}
    env["RERUN"] = "off"
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "train",
            "--out",
            str(out),
            "--steps",
            str(steps),
            "--ckpt-every",
            str(ckpt_every),
            *ARGS,
        ],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for_line(proc, needle, timeout=300):
    t = time.time()
    lines = []
    while time.time() - t < timeout:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if needle in line:
            return lines
    raise AssertionError("never saw %r in:\n%s" % (needle, "".join(lines)))


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_writes_checkpoint_and_exits(tmp_path, sig, code):
    out = tmp_path / "run"
    p = start_train(out, 1000, 1000, tmp_path)
    wait_for_line(p, "step 2/1000")
    p.send_signal(sig)
    _, err = p.communicate(timeout=300)
    assert p.returncode == code, err
    assert "checkpoint written to" in err and "Traceback" not in err
    ck = load_checkpoint(out / "model.pt")
    assert 2 <= ck["step"] < 1000


def test_sigkill_never_leaves_a_torn_checkpoint(tmp_path):
    out = tmp_path / "run"
    last = 0
    for delay in (0.0, 0.05, 0.13, 0.31):
        if last == 0:
            p = start_train(out, 1000, 1, tmp_path)
            wait_for_line(p, "step 2/1000")  # the step-1 checkpoint exists
        else:
            p = _resume(out, tmp_path)
            wait_for_line(p, "resumed from step")
        time.sleep(delay)
        p.kill()  # SIGKILL, possibly in the middle of a checkpoint write
        p.communicate(timeout=60)
        ck = load_checkpoint(out / "model.pt")  # always a complete checkpoint
        assert ck["step"] >= last
        last = ck["step"]
    p = _resume(out, tmp_path, steps=last + 2)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert f"resumed from step {last}" in err
    assert load_checkpoint(out / "model.pt")["step"] == last + 2
    assert not [f for f in os.listdir(out) if f.endswith(".tmp")]  # temp files of killed writes are cleaned


def _resume(out, cwd, steps=None):
    env = {k: v for k, v in os.environ.items() if k != "TKHEUR_DATA"}
    env["RERUN"] = "off"
    extra = ["--steps", str(steps)] if steps else []
    return subprocess.Popen(
        [sys.executable, "-m", "train", "--out", str(out), "--resume", *extra],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
