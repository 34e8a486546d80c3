"""Taichi runtime set-up: one ``ti.init`` per process, called by entry points and test fixtures.

Library functions call :func:`ensure_init`, which initialises Taichi on the CPU only when nothing
has initialised it yet, so the library also works when imported on its own.
"""

import contextlib
import sys

import taichi as ti
from taichi.lang import impl

import kernels  # noqa: F401  (banner off)

DEVICES = ("auto", "cpu", "cuda")


def is_initialized() -> bool:
    """True when Taichi has a live program in this process."""
    return impl.get_runtime().prog is not None


def init(device: str = "cpu", offline_cache: bool = True) -> str:
    """Initialise Taichi for ``device`` ("auto", "cpu" or "cuda") and return the arch in use.

    "auto" tries CUDA then falls back to the CPU. "cuda" on a machine without CUDA raises
    ``ValueError``. Calling it again after Taichi is up returns the current arch and changes nothing.
    """
    if device not in DEVICES:
        raise ValueError(f"device: unknown device {device!r}; choose one of {', '.join(DEVICES)}")
    if is_initialized():
        return current_arch()
    kw = dict(offline_cache=offline_cache, log_level=ti.ERROR, default_fp=ti.f32, fast_math=False)
    with contextlib.redirect_stdout(sys.stderr):  # Taichi's "Starting on arch" line
        if device == "cpu":
            ti.init(arch=ti.cpu, **kw)
        elif device == "cuda":
            ti.init(arch=ti.cuda, **kw)
        else:
            ti.init(arch=[ti.cuda, ti.cpu], **kw)
    if device == "cuda" and current_arch() != "cuda":
        raise ValueError("device: 'cuda' was asked for but CUDA is not available on this machine")
    return current_arch()


def ensure_init() -> str:
    """Initialise Taichi on the CPU if no one has yet; return the arch in use."""
    if not is_initialized():
        return init("cpu")
    return current_arch()


def current_arch() -> str:
    """The Taichi arch of this process as "cuda" or "cpu"."""
    arch = impl.current_cfg().arch
    return "cuda" if arch == ti.cuda else "cpu"


def cpuinfo_field(name: str) -> str:
    """The first ``name : value`` line of /proc/cpuinfo ("model name", "flags", ...), or "" where
    there is none (not Linux, or no such field)."""
    try:
        with open("/proc/cpuinfo") as f:
            return next((ln.split(":", 1)[1].strip() for ln in f if ln.split(":", 1)[0].strip() == name), "")
    except OSError:
        return ""


def machine_info() -> dict:
    """What ran this: CPU model, core count, OS and torch version (for checkpoints and model cards)."""
    import os
    import platform

    cpu = cpuinfo_field("model name") or platform.processor() or platform.machine()
    try:
        import torch

        tv = str(torch.__version__)
    except ImportError:  # pragma: no cover - torch is a dependency
        tv = None
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": cpu, "cores": cores, "system": f"{platform.system()} {platform.machine()}", "torch": tv}


def describe_machine(info: dict) -> str:
    """One line for a :func:`machine_info` dict, e.g. ``CPU, 2 cores (Intel ...), Linux x86_64, torch 2.13.0``."""
    dev = info.get("torch_device", "cpu")
    head = (
        f"CPU, {info.get('cores')} cores"
        if str(dev).startswith("cpu")
        else f"torch on {dev}, host CPU {info.get('cores')} cores"
    )
    return f"{head} ({info.get('cpu')}), {info.get('system')}, torch {info.get('torch')}"
