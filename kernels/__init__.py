"""Taichi kernels of tkheur.

Every kernel takes arrays and returns nothing: the caller allocates the outputs (numpy arrays or
torch tensors, contiguous). Kernel factories are cached on frozen configs. ``ti.init`` is never
called here; see ``tkheur.core.runtime``.

Do not turn on postponed evaluation of annotations (PEP 563) in this package's modules: it breaks
Taichi's annotation parsing.
"""

import os

# Keep stdout for results: Taichi prints a banner on import unless told not to.
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
