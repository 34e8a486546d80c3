"""Taichi kernels of tkheur.

Every kernel takes arrays and returns nothing: the caller allocates the outputs (numpy arrays or
torch tensors, contiguous). Kernel factories are cached on frozen configs. ``ti.init`` is never
called here; see ``tkheur.runtime``.

Do not add ``from __future__ import annotations`` to modules in this package: it breaks Taichi's
annotation parsing.
"""
import os

# Keep stdout for results: Taichi prints a banner on import unless told not to.
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
