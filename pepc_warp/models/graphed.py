"""The expert actor's Dreamer inputs (the encoder and Algorithm 1's dream) replayed from a CUDA graph.

Eager, they are about 2,400 small launches per call whatever the batch, which is most of a 50 Hz
tick and most of what the Dreamer adds to the training loop's collection. On CUDA the first call
for a batch shape captures them; later calls copy the history into the captured input and replay.
Each capture is checked once against the eager result, and it is redone when a parameter or buffer
is replaced rather than updated in place (optimizers and ``fit_normalization`` update in place).
"""

from __future__ import annotations

import contextlib
import itertools
import warnings

import torch

from pepc_warp.models._checks import finite_checks_enabled, set_finite_checks
from pepc_warp.models.dreamer import actor_inputs

WARMUP_CALLS = 2
"""Eager calls on a side stream before a capture (lazy initialisation must not land in the graph)."""
CHECK_RTOL = 1e-4
"""Relative tolerance of the one-time check of a capture against the eager result."""
CHECK_ATOL = 1e-5
"""Absolute tolerance of that check (the outputs are states of order 1)."""


@contextlib.contextmanager
def _syncs_raise():
    """Make host-synchronizing CUDA ops raise: such an op invalidates a capture, and an aborted capture
    can leave the CUDA generator unusable for the rest of the process (``Offset increment outside
    graph capture``), so the eager warm-up must catch it first."""
    previous = torch.cuda.get_sync_debug_mode()
    torch.cuda.set_sync_debug_mode("error")
    try:
        yield
    finally:
        torch.cuda.set_sync_debug_mode(previous)


class GraphedActorInputs:
    """``history (N, M*45) -> (z_hat (N, 36), dream (N, H*36))``, as
    :func:`~pepc_warp.models.dreamer.actor_inputs`, from a CUDA graph where it can be.

    ``enabled=False``, a CPU tensor, or a capture that fails or disagrees with the eager result
    (warned once) runs eagerly. :attr:`graphed` tells which path the last call took.
    """

    def __init__(self, encoder, dreamer, horizon: int, enabled: bool = True):
        self.encoder, self.dreamer, self.horizon = encoder, dreamer, int(horizon)
        self.enabled = bool(enabled)
        self.graphed = False
        self.captures = 0
        """Captures made so far (a new batch shape or replaced parameters each add one)."""
        self._graph: torch.cuda.CUDAGraph | None = None
        self._key = None
        self._input: torch.Tensor | None = None
        self._outputs: tuple[torch.Tensor, torch.Tensor] | None = None
        self._broken: str | None = None

    def eager(self, history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            return actor_inputs(self.encoder, self.dreamer, history, self.horizon)

    def __call__(self, history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        self.graphed = False
        if not self.enabled or self._broken is not None or history.device.type != "cuda":
            return self.eager(history)
        key = (tuple(history.shape), history.dtype, history.device, self.tensor_pointers())
        if key != self._key and not self._capture(history, key):
            return self.eager(history)
        with torch.inference_mode():
            self._input.copy_(history)
            self._graph.replay()
        self.graphed = True
        return self._outputs[0].clone(), self._outputs[1].clone()

    def tensor_pointers(self) -> tuple[int, ...]:
        """Addresses of every parameter and buffer the capture reads: a change means one was replaced."""
        modules = (self.encoder, self.dreamer)
        tensors = itertools.chain.from_iterable(itertools.chain(m.parameters(), m.buffers()) for m in modules)
        return tuple(t.data_ptr() for t in tensors)

    def _capture(self, history: torch.Tensor, key) -> bool:
        checks = finite_checks_enabled()
        set_finite_checks(False)  # a finiteness check reads back from the device, which a capture forbids
        try:
            with torch.inference_mode():
                static = history.detach().clone()
                side = torch.cuda.Stream(device=history.device)
                side.wait_stream(torch.cuda.current_stream(history.device))
                with torch.cuda.stream(side):
                    for i in range(WARMUP_CALLS):  # the last as the capture will see it: a host sync raises here
                        with _syncs_raise() if i == WARMUP_CALLS - 1 else contextlib.nullcontext():
                            actor_inputs(self.encoder, self.dreamer, static, self.horizon)
                torch.cuda.current_stream(history.device).wait_stream(side)
                graph = torch.cuda.CUDAGraph()
                with torch.cuda.graph(graph):
                    outputs = actor_inputs(self.encoder, self.dreamer, static, self.horizon)
                graph.replay()
                reference = actor_inputs(self.encoder, self.dreamer, static, self.horizon)
                pairs = zip(outputs, reference, strict=True)
                agree = all(torch.allclose(a, b, rtol=CHECK_RTOL, atol=CHECK_ATOL) for a, b in pairs)
            if not agree:
                raise RuntimeError("the replayed graph disagrees with the eager result")
        except Exception as err:  # noqa: BLE001 - any failure to capture falls back to eager, once and loudly
            self._broken = f"{type(err).__name__}: {err}"
            self._graph = self._outputs = self._input = None
            warnings.warn(f"actor inputs run eagerly: no CUDA graph ({self._broken})", RuntimeWarning, stacklevel=3)
            return False
        finally:
            set_finite_checks(checks)
        self._graph, self._input, self._outputs, self._key = graph, static, outputs, key
        self.captures += 1
        return True
