"""Checkpoints: one dict per file, written atomically, loaded with ``weights_only=True``.

A checkpoint holds ``format`` ("tkheur-checkpoint"), ``format_version``, ``model`` (state dict),
``model_config``, ``optimizer``, ``step``, ``rng`` and ``config`` (the full training config), plus
``metrics`` and ``machine``. Eval rebuilds the model from the checkpoint alone.

A *shipped* checkpoint (``tkheur.zoo.registry``, the files under ``models/``) has ``shipped`` set and no
optimizer or rng state: it evaluates but does not resume. Its weights may be float16; loading
casts them into the float32 model. An *eval-only* checkpoint (a run's ``best.pt``) has
``eval_only`` set and no optimizer or rng state either; it ships (``python -m train.ship``) and
evaluates, but does not resume.
"""

import hashlib
import io
import warnings
from pathlib import Path
from typing import Optional

import torch

from tkheur.core.errors import FieldError
from tkheur.core.files import atomic_write_bytes
from tkheur.learning.model import HeuristicNet, ModelConfig

FORMAT = "tkheur-checkpoint"
FORMAT_VERSION = 1
REQUIRED = ("model", "model_config", "optimizer", "step", "rng", "config")
REQUIRED_SHIPPED = ("model", "model_config", "step", "config")


class CheckpointError(FieldError):
    """A file that is not a usable checkpoint; the message names it and says why, and ``field``
    the config field or argument it came in through, when there is one."""

    def __init__(self, why: str, field: Optional[str] = None, *mentions: str):
        super().__init__(field, why, *mentions)


def save_checkpoint(path, ckpt: dict) -> None:
    """Write ``ckpt`` to ``path`` atomically (temp file + rename): never a torn checkpoint."""
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "format_version": FORMAT_VERSION, **ckpt}, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path) -> dict:
    """Load and check a checkpoint; raise CheckpointError with a one-line reason otherwise."""
    return _load(Path(path), None)


def load_checkpoint_digest(path):
    """:func:`load_checkpoint`, plus the sha256 hex digest of the very bytes it loaded (the file is
    read once, so a checkpoint replaced meanwhile cannot pair one version's weights with another's
    digest): ``(ckpt, sha256)``."""
    digest = []
    return _load(Path(path), digest), digest[0]


def _load(p: Path, digest) -> dict:
    """The checks and the load of :func:`load_checkpoint`; with a ``digest`` list, the file's bytes
    are read once and their sha256 is appended to it."""
    if not p.exists():
        raise CheckpointError(f"{p}: no such checkpoint")
    if p.is_dir():
        raise CheckpointError(f"{p}: is a folder, expected a checkpoint file (model.pt)")
    if p.stat().st_size == 0:
        raise CheckpointError(f"{p}: empty file, not a checkpoint")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch warns about foreign pickle protocols; we report our own error
            source = p
            if digest is not None:
                data = p.read_bytes()
                digest.append(hashlib.sha256(data).hexdigest())
                source = io.BytesIO(data)
            ckpt = torch.load(source, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for torn or foreign files
        msg = str(e).splitlines()[0][:160] if str(e) else type(e).__name__
        raise CheckpointError(f"{p}: not a readable checkpoint ({msg})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{p}: not a tkheur checkpoint")
    v = ckpt.get("format_version")
    if not isinstance(v, int) or v > FORMAT_VERSION:
        raise CheckpointError(
            f"{p}: checkpoint format version {v} is newer than this tkheur reads ({FORMAT_VERSION}); upgrade tkheur"
        )
    missing = [
        k for k in (REQUIRED_SHIPPED if ckpt.get("shipped") or ckpt.get("eval_only") else REQUIRED) if k not in ckpt
    ]
    if missing:
        raise CheckpointError(f"{p}: checkpoint lacks {', '.join(missing)}")
    return ckpt


def build_model(ckpt: dict, path="checkpoint") -> HeuristicNet:
    """Rebuild the model of a loaded checkpoint, in eval mode; CheckpointError on a mismatch."""
    try:
        cfg = ModelConfig.from_dict(ckpt["model_config"])
        model = HeuristicNet(cfg)
        model.load_state_dict(ckpt["model"], strict=True)  # copies (and casts float16) into the float32 model
    except (TypeError, ValueError, RuntimeError, KeyError) as e:
        first = str(e).splitlines()[0][:160]
        raise CheckpointError(f"{path}: checkpoint does not match this architecture ({first})") from None
    return model.eval()
