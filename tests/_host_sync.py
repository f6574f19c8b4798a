"""A dispatch spy for the ops that read a value back to the host: each one aborts a CUDA-graph capture."""

from __future__ import annotations

from torch.utils._python_dispatch import TorchDispatchMode

SYNCING_OPS = ("aten._local_scalar_dense", "aten._linalg_check_errors", "aten.nonzero", "aten.is_nonzero")
"""Ops that read a value back to the host (on CUDA: a synchronisation)."""


class HostSyncSpy(TorchDispatchMode):
    """Records every op of :data:`SYNCING_OPS` dispatched while it is active (``with HostSyncSpy() as spy``)."""

    def __init__(self):
        super().__init__()
        self.ops: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if str(func).startswith(SYNCING_OPS):
            self.ops.append(str(func))
        return func(*args, **(kwargs or {}))
