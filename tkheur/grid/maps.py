"""Maps: PNG occupancy grids, dataset folders, and Moving AI benchmark files."""

import os
import re
from pathlib import Path
from typing import List, NamedTuple, Optional, Tuple

import numpy as np

from tkheur.core.errors import FieldError

ENVS = (
    "alternating_gaps",
    "bugtrap_forest",
    "forest",
    "gaps_and_forest",
    "mazes",
    "multiple_bugtraps",
    "shifting_gaps",
    "single_bugtrap",
)
FREE_THRESHOLD = 128  # 8-bit gray value at or above which a cell is free


class MapError(FieldError):
    """A map file, dataset folder or environment name that cannot be used; the message names it, and
    ``field`` the argument or config field it came in through, when there is one."""

    def __init__(self, why: str, field: Optional[str] = None, *mentions: str):
        super().__init__(field, why, *mentions)


def load_map(path) -> np.ndarray:
    """Load a PNG (gray, RGB or RGBA; any image Pillow reads) as a bool (H, W) grid, True = free.

    The image is converted to 8-bit gray; a cell is free iff its value is >= 128.
    """
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.exists():
        raise MapError(f"{p}: no such file")
    if p.is_dir():
        raise MapError(f"{p}: is a folder, not a map image")
    try:
        with Image.open(p) as im:
            im.load()
            if im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info):
                im = im.convert("RGBA").convert("RGB")  # drop alpha, keep the colour channels
            gray = np.asarray(im.convert("L"))
    except UnidentifiedImageError:
        raise MapError(f"{p}: not an image file") from None
    except (OSError, SyntaxError, ValueError) as e:
        raise MapError(f"{p}: unreadable image ({e})") from None
    if gray.ndim != 2:
        raise MapError(f"{p}: not a 2D image after conversion to gray (shape {gray.shape})")
    if gray.size == 0:
        raise MapError(f"{p}: empty image")
    free = np.ascontiguousarray(gray >= FREE_THRESHOLD)
    if not free.any():
        raise MapError(f"{p}: the map has no free cell (every value is below {FREE_THRESHOLD})")
    return free


def _numeric_key(p: Path):
    m = re.match(r"(\d+)", p.stem)
    return (0, int(m.group(1)), p.name) if m else (1, 0, p.name)


SELECTION_SHARE = 0.1
"""The selection split: the last tenth of each env's train maps in numeric order (train/720.png to
799.png of the real dataset). Training never draws them; checkpoints and recipes are picked on them,
so the validation split stays for the report."""
FAMILIES = ("random", "rooms", "maze", "game", "street")
"""Generated map families beyond the dataset (:mod:`tkheur.grid.families`): they train a model of any map."""
GENERAL = ENVS + FAMILIES
"""What ``general`` names: the dataset's 8 environments and the generated families."""
SPLITS = ("train", "validation", "selection", "train-fit")
"""``selection`` and ``train-fit`` (the train maps without the selection split) are parts of ``train/``."""


def dataset_files(root, env: str, split: str) -> List[Path]:
    """The map PNGs of ``root/env/split/`` in numeric order (0.png, 1.png, ..., 10.png, ...); the
    ``selection`` split is the last :data:`SELECTION_SHARE` of ``train/``, ``train-fit`` the rest of it."""
    if split in ("selection", "train-fit"):
        files = dataset_files(root, env, "train")
        cut = len(files) - max(1, int(round(SELECTION_SHARE * len(files))))
        return files[cut:] if split == "selection" else files[:cut]
    if env not in ENVS:
        raise MapError(f"env: unknown environment {env!r}; choose from {', '.join(ENVS)}")
    root = Path(root)
    if not root.is_dir():
        raise MapError(f"{root}: no such dataset folder")
    folder = root / env / split
    if not folder.is_dir():
        raise MapError(f"{folder}: no such folder (expected <data-dir>/<env>/<split>/<n>.png)")
    files = sorted((f for f in folder.iterdir() if f.suffix.lower() == ".png"), key=_numeric_key)
    if not files:
        raise MapError(f"{folder}: holds no .png maps")
    return files


def load_dataset(root, env: str, split: str = "validation", limit=None) -> List[np.ndarray]:
    """Load the maps of ``root/env/split/`` in numeric order, the first ``limit`` if given."""
    files = dataset_files(root, env, split)
    if limit is not None:
        files = files[:limit]
    return [load_map(f) for f in files]


def parse_envs(text, field: str = "env", families: bool = False) -> List[str]:
    """Environments named by ``text``: one of ENVS, a comma list of them, or ``all``; in order, once each.
    With ``families`` also the generated FAMILIES, and ``general`` for all of GENERAL."""
    items = [x for x in str(text).replace(" ", "").split(",") if x]
    if items == ["all"]:
        return list(ENVS)
    if families and items == ["general"]:
        return list(GENERAL)
    if not items:
        raise MapError("empty environment list", field)
    known = GENERAL if families else ENVS
    for x in items:
        if x not in known:
            more = ", the families " + ", ".join(FAMILIES) + ", general" if families else ""
            raise MapError(
                f"unknown environment {x!r}; choose from {', '.join(ENVS)}{more}, a comma list of them, or all", field
            )
    return list(dict.fromkeys(items))


def data_dir(explicit=None):
    """The dataset folder: ``explicit`` if given, else ``$TKHEUR_DATA``, else None."""
    d = explicit if explicit else os.environ.get("TKHEUR_DATA") or None
    return Path(os.path.expanduser(str(d))).absolute() if d else None  # relative: to the folder it was typed in


class Scenario(NamedTuple):
    """One Moving AI scenario line; cells as (row, col)."""

    bucket: int
    map_name: str
    width: int
    height: int
    start: tuple
    goal: tuple
    optimal: float


def read_movingai_map(path) -> np.ndarray:
    """Read a Moving AI ``.map`` file as a bool (H, W) grid; '.' and 'G' are free, the rest blocked."""
    p = Path(path)
    if not p.is_file():
        raise MapError(f"{p}: no such file")
    lines = p.read_text().splitlines()
    try:
        header = {}
        i = 0
        while lines[i].strip() != "map":
            k, v = lines[i].split(None, 1)
            header[k] = v.strip()
            i += 1
        H, W = int(header["height"]), int(header["width"])
        rows = lines[i + 1 : i + 1 + H]
    except (IndexError, KeyError, ValueError):
        raise MapError(f"{p}: not a Moving AI map (expected 'type', 'height', 'width', 'map' header lines)") from None
    if len(rows) != H or any(len(r) < W for r in rows):
        raise MapError(f"{p}: map body is not {H} rows of {W} cells")
    grid = np.array([[ch in ".G" for ch in r[:W]] for r in rows], bool)
    return grid


def read_movingai_scen(path) -> List[Scenario]:
    """Read a Moving AI ``.scen`` file; stops at the first line that is not a scenario."""
    p = Path(path)
    if not p.is_file():
        raise MapError(f"{p}: no such file")
    out = []
    for line in p.read_text().splitlines()[1:]:
        parts = line.split("\t") if "\t" in line else line.split()
        if len(parts) != 9:
            break
        try:
            b, name, w, h, sx, sy, gx, gy, opt = parts
            out.append(Scenario(int(b), name, int(w), int(h), (int(sy), int(sx)), (int(gy), int(gx)), float(opt)))
        except ValueError:
            break
    return out


def default_query(env: str, shape) -> Tuple[tuple, tuple]:
    """The protocol's (start, goal): (0, 0) -> (H-1, W-1); mazes use (H-1, 0) -> (0, W-1)."""
    H, W = shape
    if env == "mazes":
        return (H - 1, 0), (0, W - 1)
    return (0, 0), (H - 1, W - 1)


def grid_digest(free: np.ndarray) -> str:
    """A digest of a grid's cells (its shape and which cells are free), equal for equal maps whatever
    their files' bytes."""
    import hashlib

    return hashlib.sha256(np.asarray(free.shape, np.int64).tobytes() + np.packbits(free).tobytes()).hexdigest()


def train_copies(root, env: str) -> dict:
    """{validation file name: train file name} of the validation maps of ``env`` whose grid equals a
    train map's: the dataset repeats some layouts across its splits."""
    train = {grid_digest(load_map(f)): f.name for f in dataset_files(root, env, "train")}
    out = {}
    for f in dataset_files(root, env, "validation"):
        twin = train.get(grid_digest(load_map(f)))
        if twin is not None:
            out[f.name] = twin
    return out
