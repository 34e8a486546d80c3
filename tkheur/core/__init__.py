"""The base layer: errors, atomic files, progress, the Taichi runtime and rerun logging helpers.

Nothing here imports another tkheur layer."""
