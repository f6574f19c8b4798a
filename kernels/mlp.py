"""Dense layers of the learned networks, with their tangent and adjoint passes, and whole MLPs.

An MLP of :mod:`pepc_warp.models.mlp` is evaluated layer by layer over a batch of points (the
rows of a 2D array). Three passes are offered:

- ``forward``: ``y = act(x W^T + b)``, optionally with ``s = act'(x W^T + b)`` for later passes;
- ``dual`` (forward mode): also pushes a tangent ``t`` through, ``t_out = (t W^T) * s``;
- ``reverse`` (adjoint): ``g_in = (g W) * s_in``, the vector-Jacobian product of one layer.

Batches of up to :data:`SMALL_BATCH_ROWS` rows run the SIMT kernels of :mod:`.dense_simt`; larger
ones multiply on cuBLAS (:mod:`.dense_cublas`, ``torch.mm`` on Warp's stream, or on the CPU) with
the Warp epilogues of :mod:`.dense_epilogue`. Weights are copied once from the PyTorch modules
into :class:`DenseLayer` structs (:func:`mlp_weights_from_torch`); nothing is read from PyTorch
afterwards.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import warp as wp

from . import dense_cublas, dense_simt
from .activations import ACTIVATIONS, sigmoid, softplus  # noqa: F401 (re-exported)

PRECISIONS = ("float32", "tf32", "float16")
"""Precisions of the cuBLAS products, all with float32 sums, bias and activations: float32; TF32
tensor cores (CUDA, sm_80+; float32 on the CPU); or float16 operands and products (weights stored
in half), with the hidden activations, tangents and adjoints stored in half too
(:func:`hidden_dtype`). Small batches (:data:`SMALL_BATCH_ROWS`) run float32 at any precision."""


@wp.struct
class DenseLayer:
    """One ``torch.nn.Linear``: ``y = x @ weight^T + bias``."""

    weight: wp.array2d[float]
    """Weight, shape (out, in), float32 (the adjoint pass multiplies by it)."""
    weight_t: wp.array2d[float]
    """Transposed weight, shape (in, out), float32 (the forward passes multiply by it)."""
    bias: wp.array[float]
    """Bias, shape (out,), float32."""
    weight_h: wp.array2d[wp.float16]
    """``weight`` rounded to float16 (the ``float16`` precision's adjoint pass)."""
    weight_t_h: wp.array2d[wp.float16]
    """``weight_t`` rounded to float16 (the ``float16`` precision's forward passes)."""


@dataclasses.dataclass(frozen=True)
class MLPWeights:
    """The Warp copy of one :class:`pepc_warp.models.mlp.MLP`."""

    layers: tuple[DenseLayer, ...]
    """One struct per ``nn.Linear``, input layer first."""
    dims: tuple[int, ...]
    """Widths ``(in, hidden..., out)``."""
    activation: str
    """Activation after every layer but the last, one of :data:`ACTIVATIONS`."""
    in_mean: wp.array[float]
    """Input standardisation mean, shape (in,)."""
    in_std: wp.array[float]
    """Input standardisation std, shape (in,)."""

    @property
    def in_dim(self) -> int:
        return self.dims[0]

    @property
    def out_dim(self) -> int:
        return self.dims[-1]

    @property
    def max_hidden(self) -> int:
        return max(self.dims[1:-1]) if len(self.dims) > 2 else 1


def dense_layer(weight: np.ndarray, bias: wp.array, device=None) -> DenseLayer:
    """A :class:`DenseLayer` of ``weight`` (out, in) and the float32 array ``bias`` (out,), with the
    transposed and half copies of the weight."""
    w = np.ascontiguousarray(weight, dtype=np.float32)
    layer = DenseLayer()
    layer.weight = wp.array(w, dtype=float, device=device)
    layer.weight_t = wp.array(np.ascontiguousarray(w.T), dtype=float, device=device)
    layer.bias = bias
    layer.weight_h = wp.array(w.astype(np.float16), dtype=wp.float16, device=device)
    layer.weight_t_h = wp.array(np.ascontiguousarray(w.T).astype(np.float16), dtype=wp.float16, device=device)
    return layer


def mlp_weights_from_torch(mlp, device=None) -> MLPWeights:
    """Copy an :class:`pepc_warp.models.mlp.MLP` (or anything with ``layers``, ``activation``,
    ``in_mean`` and ``in_std``) into Warp arrays on ``device``, as float32."""
    layers = []
    dims = []
    for lin in mlp.layers:
        w = lin.weight.detach().cpu().double().numpy().astype(np.float32)
        b = lin.bias.detach().cpu().double().numpy().astype(np.float32)
        layers.append(dense_layer(w, wp.array(b, dtype=float, device=device), device))
        if not dims:
            dims.append(w.shape[1])
        elif dims[-1] != w.shape[1]:
            raise ValueError(f"layer widths do not chain: {dims[-1]} -> {w.shape[1]}")
        dims.append(w.shape[0])
    if mlp.activation not in ACTIVATIONS:
        raise ValueError(f"activation {mlp.activation!r} not implemented in Warp; expected one of {ACTIVATIONS}")
    mean = mlp.in_mean.detach().cpu().double().numpy().astype(np.float32)
    std = mlp.in_std.detach().cpu().double().numpy().astype(np.float32)
    return MLPWeights(
        layers=tuple(layers),
        dims=tuple(int(d) for d in dims),
        activation=str(mlp.activation),
        in_mean=wp.array(mean, dtype=float, device=device),
        in_std=wp.array(std, dtype=float, device=device),
    )


SMALL_BATCH_ROWS = 64
"""Launches over at most this many rows run the SIMT kernels of :mod:`.dense_simt` (float32 sums
at any precision): the Dreamer rollout and the command of a few robots are latency-bound."""


def on_cublas(rows: int) -> bool:
    """Whether layers over ``rows`` points multiply on cuBLAS (above :data:`SMALL_BATCH_ROWS`); their
    network inputs are then stored in rows padded to 16 bytes (:func:`~.dense_cublas.zero_padded_view`),
    which the first GEMM reads without a copy."""
    return rows > SMALL_BATCH_ROWS


def _check(arr, rows: int, cols: int, name: str) -> None:
    if arr.shape != (rows, cols):
        raise ValueError(f"{name} must have shape {(rows, cols)}, got {arr.shape}")


def hidden_dtype(precision: str, rows: int):
    """dtype of the hidden activations, tangents and adjoints of a layer over ``rows`` points:
    float16 where ``float16`` GEMMs run on cuBLAS (they round their operands to half anyway, so
    storing them in half halves the bytes moved at no further cost in accuracy), else float32."""
    return wp.float16 if precision == "float16" and on_cublas(rows) else wp.float32


def _check_float32(*arrays) -> None:
    for a in arrays:
        if a is not None and a.dtype != wp.float32:
            raise TypeError(
                f"the SIMT dense kernels need float32 operands, got {a.dtype.__name__} "
                "(float16 storage is for cuBLAS float16 layers; see hidden_dtype)"
            )


# --------------------------------------------------------------------------------------------
# Typed launchers: each launch is written once, here.


def dense_forward(
    layer: DenseLayer,
    dims: tuple[int, int],
    activation: str,
    x: wp.array2d[float],
    y: wp.array2d[float],
    s: wp.array2d[float] | None = None,
    *,
    precision: str = "tf32",
    temps: Scratch | None = None,
) -> None:
    """``y = act(x W^T + b)``; with ``s`` also ``s = act'(x W^T + b)``.

    Args:
        layer: The layer's weights.
        dims: ``(in, out)`` of the layer.
        activation: One of :data:`ACTIVATIONS`.
        x: Inputs, shape (P, in).
        y: Outputs, shape (P, out).
        s: Optional activation derivatives, shape (P, out).
        precision: One of :data:`PRECISIONS` (cuBLAS products only).
        temps: Owner of the cuBLAS path's temporaries (default: a process-wide cache).
    """
    rows = x.shape[0]
    _check(x, rows, dims[0], "x")
    _check(y, rows, dims[1], "y")
    if s is not None:
        _check(s, rows, dims[1], "s")
    if on_cublas(rows):
        dense_cublas.forward(layer, activation, x, y, s, precision, temps)
        return
    _check_float32(x, y, s)
    dense_simt.forward(layer, activation, x, y, s)


def dense_dual(
    layer: DenseLayer,
    dims: tuple[int, int],
    activation: str,
    x: wp.array2d[float],
    t: wp.array2d[float],
    y: wp.array2d[float],
    s: wp.array2d[float],
    t_out: wp.array2d[float],
    *,
    precision: str = "tf32",
    temps: Scratch | None = None,
) -> None:
    """Primal and tangent: ``y = act(z)``, ``s = act'(z)``, ``t_out = (t W^T) * s`` with
    ``z = x W^T + b``. Shapes: x, t (P, in); y, s, t_out (P, out)."""
    rows = x.shape[0]
    _check(x, rows, dims[0], "x")
    _check(t, rows, dims[0], "t")
    for name, arr in (("y", y), ("s", s), ("t_out", t_out)):
        _check(arr, rows, dims[1], name)
    if on_cublas(rows):
        dense_cublas.dual(layer, activation, x, t, y, s, t_out, precision, temps)
        return
    _check_float32(x, t, y, s, t_out)
    dense_simt.dual(layer, activation, x, t, y, s, t_out)


def dense_reverse(
    layer: DenseLayer,
    dims: tuple[int, int],
    g: wp.array2d[float],
    g_out: wp.array2d[float],
    s: wp.array2d[float] | None = None,
    *,
    precision: str = "tf32",
    temps: Scratch | None = None,
) -> None:
    """Adjoint of one layer: ``g_out = (g W) * s`` (``* s`` only when ``s`` is given).

    Shapes: g (P, out); g_out and s (P, in), with ``dims = (in, out)``."""
    rows = g.shape[0]
    _check(g, rows, dims[1], "g")
    _check(g_out, rows, dims[0], "g_out")
    if s is not None:
        _check(s, rows, dims[0], "s")
    if on_cublas(rows):
        dense_cublas.reverse(layer, g, g_out, s, precision, temps)
        return
    _check_float32(g, g_out, s)
    dense_simt.reverse(layer, g, g_out, s)


class Scratch:
    """Flat float32 buffers handed out as contiguous 2D views, reused across networks.

    Args:
        count: Number of buffers.
        size: Floats per buffer.
        device: Warp device.
    """

    def __init__(self, count: int, size: int, device=None):
        self.size = int(size)
        self.device = wp.get_device(device)
        self.buffers = [wp.zeros(self.size, dtype=float, device=device) for _ in range(count)]
        self._torch = {}  # role -> flat torch buffer of the cuBLAS path (dense_cublas)

    def torch_buffer(self, role: str, shape: tuple[int, ...], dtype, zeroed: bool = False):
        """A torch tensor of ``shape``/``dtype`` for temporary ``role`` of the cuBLAS path, owned by
        this scratch (so freed with it); it grows on demand, which must happen before a graph is
        captured (the first, eager step does it). ``zeroed`` buffers start (and restart, when they
        grow) at zero."""
        import math

        numel = math.prod(shape)
        buf = self._torch.get((role, dtype))
        if buf is None or buf.numel() < numel:
            if self.device.is_cuda and wp.get_stream(self.device).is_capturing:
                raise RuntimeError(
                    f"cuBLAS temporary {role} {shape} first needed during graph capture; step eagerly first"
                )
            import torch

            make = torch.zeros if zeroed else torch.empty
            buf = self._torch[(role, dtype)] = make(numel, dtype=dtype, device=wp.device_to_torch(self.device))
        return buf[:numel].view(shape)

    def view(self, index: int, rows: int, cols: int, dtype=wp.float32) -> wp.array2d:
        """Buffer ``index`` as a (rows, cols) array of ``dtype`` (float32, or float16 in the
        buffer's first half of bytes)."""
        if rows * cols > self.size:
            raise ValueError(f"scratch buffer of {self.size} floats cannot hold ({rows}, {cols})")
        if dtype == wp.float32:
            return self.buffers[index][: rows * cols].reshape((rows, cols))
        return self._typed(index, 0, rows, cols, dtype)

    def pair(self, index: int, rows: int, cols: int, dtype=wp.float32) -> tuple[wp.array2d, wp.array2d]:
        """Buffer ``index`` as two (rows, cols) arrays of ``dtype``, the second right after the
        first in memory (a dual pass over them multiplies both by the weight in one GEMM)."""
        n = rows * cols
        if 2 * n > self.size:
            raise ValueError(f"scratch buffer of {self.size} floats cannot hold two ({rows}, {cols})")
        if dtype == wp.float32:
            buf = self.buffers[index]
            return buf[:n].reshape((rows, cols)), buf[n : 2 * n].reshape((rows, cols))
        return self._typed(index, 0, rows, cols, dtype), self._typed(index, n, rows, cols, dtype)

    def _typed(self, index: int, offset: int, rows: int, cols: int, dtype) -> wp.array2d:
        """(rows, cols) elements of ``dtype`` from element ``offset`` of buffer ``index``."""
        if dtype != wp.float16:
            raise TypeError(f"scratch views are float32 or float16, got {dtype.__name__}")
        buf = self.buffers[index]
        view = wp.array(ptr=buf.ptr + 2 * offset, dtype=dtype, shape=(rows, cols), device=self.device, copy=False)
        view._ref = buf  # keep the owner alive
        return view


def mlp_forward(
    net: MLPWeights,
    x: wp.array2d[float],
    y: wp.array2d[float],
    scratch: Scratch,
    *,
    slots: tuple[int, int] = (0, 1),
    precision: str = "tf32",
) -> None:
    """Evaluate a whole MLP on already standardised inputs ``x`` (P, in) into ``y`` (P, out).

    Hidden activations ping-pong between the two scratch buffers ``slots``, stored as
    :func:`hidden_dtype` says."""
    h = mlp_features(net, x, scratch, slots=slots, precision=precision)
    dims = (net.dims[-2], net.dims[-1])
    dense_forward(net.layers[-1], dims, "linear", h, y, precision=precision, temps=scratch)


def _hidden_layers(net: MLPWeights, x, scratch: Scratch, slots, precision: str, first: int, stop: int):
    """Layers ``first .. stop - 1`` of ``net`` on ``x``, ping-ponging between scratch ``slots``."""
    rows = x.shape[0]
    h = x
    dtype = hidden_dtype(precision, rows)
    for li in range(first, stop):
        layer = net.layers[li]
        dims = (net.dims[li], net.dims[li + 1])
        out = scratch.view(slots[li % 2], rows, dims[1], dtype)
        dense_forward(layer, dims, net.activation, h, out, precision=precision, temps=scratch)
        h = out
    return h


def mlp_features(
    net: MLPWeights,
    x: wp.array2d[float],
    scratch: Scratch,
    *,
    slots: tuple[int, int] = (0, 1),
    precision: str = "tf32",
    first: int = 0,
) -> wp.array2d[float]:
    """Every layer of ``net`` from ``first`` but the last on ``x`` (P, dims[first]): the network's
    standardised inputs, or with ``first > 0`` the activations of layer ``first - 1`` (which a
    caller computed itself, in scratch buffer ``slots[(first - 1) % 2]``). Returns the last hidden
    activations (P, hidden) (``x`` itself when no layer runs), a view of scratch buffer
    ``slots[(L - 2) % 2]`` in :func:`hidden_dtype`, for a consumer that applies the last (linear)
    layer itself."""
    return _hidden_layers(net, x, scratch, slots, precision, first, len(net.layers) - 1)


def mlp_pending_features(
    net: MLPWeights,
    x: wp.array2d[float],
    scratch: Scratch,
    *,
    slots: tuple[int, int] = (0, 1),
    precision: str = "tf32",
    first: int = 0,
) -> tuple[wp.array2d, bool]:
    """:func:`mlp_features`, but where the last hidden layer ``L - 2`` runs on cuBLAS it stops at
    that layer's product: returns ``(features, pending)``, with ``pending`` True when ``features``
    is ``h W^T`` without the layer's bias and activation (a view of the product buffer in the
    GEMM's dtype, :func:`~.dense_cublas.forward_product`, valid until that buffer's next product),
    for a consumer that adds them as it reads (:func:`~.returns.feature_returns`): one
    elementwise launch and one pass over the activations fewer. Otherwise ``features`` are
    :func:`mlp_features`' activations and ``pending`` is False."""
    last = len(net.layers) - 2
    if first > last or not on_cublas(x.shape[0]):
        return mlp_features(net, x, scratch, slots=slots, precision=precision, first=first), False
    h = _hidden_layers(net, x, scratch, slots, precision, first, last)
    _check(h, x.shape[0], net.dims[last], "x")
    return dense_cublas.forward_product(net.layers[last], h, precision, temps=scratch), True


@wp.kernel(enable_backward=False)
def standardize_kernel(
    x_in: wp.array2d[float],
    mean_in: wp.array[float],
    std_in: wp.array[float],
    # outputs
    x_out: wp.array2d(dtype=Any),
):
    i, j = wp.tid()
    x_out[i, j] = x_out.dtype((x_in[i, j] - mean_in[j]) / std_in[j])


def standardize(net: MLPWeights, x: wp.array2d[float], x_out: wp.array2d[float]) -> None:
    """``x_out = (x - in_mean) / in_std`` for network ``net``; shapes (P, in)."""
    _check(x, x.shape[0], net.in_dim, "x")
    _check(x_out, x.shape[0], net.in_dim, "x_out")
    wp.launch(standardize_kernel, dim=x.shape, inputs=[x, net.in_mean, net.in_std], outputs=[x_out], device=x.device)
