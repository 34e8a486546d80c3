"""Crash-safe file writing: write to a temporary name in the same folder, then rename."""

import json
import os
import tempfile
from pathlib import Path


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a crash leaves the old file or the new one, never a torn one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual mode
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path, text: str) -> None:
    """Text version of :func:`atomic_write_bytes` (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, obj) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    atomic_write_text(path, json.dumps(obj, indent=1, allow_nan=True) + "\n")


def check_writable(path, name: str) -> Path:
    """Raise ValueError unless a file can be created at ``path`` (its folder exists or can be made)."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{name}: cannot create folder {parent} ({e.strerror})") from None
    if p.is_dir():
        raise ValueError(f"{name}: {p} is a folder, expected a file path")
    if not os.access(parent, os.W_OK):
        raise ValueError(f"{name}: folder {parent} is not writable")
    return p


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def absolute(path):
    """``path`` made absolute against the folder the user typed it in (None stays None).

    Paths are resolved once, where they enter (CLI parsing, environment variables), so nothing
    that later changes folder or starts a subprocess reads a relative path against another folder.
    """
    if path is None or str(path) == "":
        return None
    return str(Path(os.path.expanduser(str(path))).absolute())
