"""Robot constants (one module per robot)."""

from pepc_warp.robots import go1

__all__ = ["go1"]
