"""A dispatch spy for the ops that abort a CUDA-graph capture: reads back to the host, and tensors made
from host data (on CUDA each one is a copy from pageable host memory)."""

from __future__ import annotations

from torch.utils._python_dispatch import TorchDispatchMode

SYNCING_OPS = ("aten._local_scalar_dense", "aten._linalg_check_errors", "aten.nonzero", "aten.is_nonzero")
"""Ops that read a value back to the host (on CUDA: a synchronisation)."""

HOST_DATA_OPS = ("aten.lift_fresh",)
"""Ops that make a tensor from host data (``torch.tensor``, ``torch.as_tensor`` of a list or array)."""


class HostSyncSpy(TorchDispatchMode):
    """Records every op of :data:`SYNCING_OPS` (``ops``) and of :data:`HOST_DATA_OPS` (``host_data``)
    dispatched while it is active (``with HostSyncSpy() as spy``)."""

    def __init__(self):
        super().__init__()
        self.ops: list[str] = []
        self.host_data: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if str(func).startswith(SYNCING_OPS):
            self.ops.append(str(func))
        elif str(func).startswith(HOST_DATA_OPS):
            self.host_data.append(str(func))
        return func(*args, **(kwargs or {}))
