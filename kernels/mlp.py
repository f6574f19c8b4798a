"""Dense layers of the learned networks as Warp tile GEMMs, with their tangent and adjoint passes.

An MLP of :mod:`pepc_warp.models.mlp` is evaluated layer by layer over a batch of points (the
rows of a 2D array). Each layer is one tiled launch: a block of ``block_dim`` threads owns an
``m x n`` output tile (:class:`TileConfig`) and accumulates ``x @ W^T`` over ``k`` chunks with
``wp.tile_matmul`` (cuBLASDx on CUDA, a scalar GEMM on the CPU), then applies bias and activation
in the epilogue. Widths are runtime values (out-of-range tile elements read as zero and are not
stored), so one kernel serves every layer of every network with the same activation.

Three passes are offered:

- ``forward``: ``y = act(x W^T + b)``, optionally with ``s = act'(x W^T + b)`` for later passes;
- ``dual`` (forward mode): also pushes a tangent ``t`` through, ``t_out = (t W^T) * s``;
- ``reverse`` (adjoint): ``g_in = (g W) * s_in``, the vector-Jacobian product of one layer.

Weights are copied once from the PyTorch modules into :class:`DenseLayer` structs
(:func:`mlp_weights_from_torch`); nothing is read from PyTorch afterwards.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np
import warp as wp

from . import dense_cublas, dense_simt
from .activations import _ACT_FUNCS, ACTIVATIONS, sigmoid, softplus  # noqa: F401 (re-exported)


@dataclasses.dataclass(frozen=True)
class TileConfig:
    """Tile shape of the dense-layer GEMMs."""

    m: int = 32
    """Rows (points) per output tile."""
    n: int = 64
    """Output features per output tile."""
    k: int = 64
    """Reduction chunk (64 measured fastest for the 256-wide layers on an H100: 1.1x over 32)."""
    block_dim: int = 128
    """Threads per block (CUDA; the CPU runs each block serially)."""


_TILES = [TileConfig()]


def _tag(tiles: TileConfig) -> str:
    return f"{tiles.m}x{tiles.n}x{tiles.k}x{tiles.block_dim}"


def set_tile_config(tiles: TileConfig) -> None:
    """Tile shape for the dense layers launched from now on (each shape compiles its own kernels)."""
    _TILES[0] = tiles


def tile_config() -> TileConfig:
    """The tile shape in use."""
    return _TILES[0]


PRECISIONS = ("float32", "tf32", "float16")
"""GEMM input precisions, all with float32 sums, bias and activations: exact float32 FMA; TF32
tensor cores (CUDA, sm_80+); or float16 operands (activations rounded to half on load, weights
stored in half) on tensor cores. With the ``cublas`` backend the float16 product is also rounded to
half before the float32 epilogue, and the hidden activations, tangents and adjoints are stored in
half (:func:`hidden_dtype`): the values its GEMMs multiply, at half the bytes. Small batches
(:data:`SMALL_BATCH_ROWS`) always run float32."""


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


def mlp_weights_from_torch(mlp, device=None) -> MLPWeights:
    """Copy an :class:`pepc_warp.models.mlp.MLP` (or anything with ``layers``, ``activation``,
    ``in_mean`` and ``in_std``) into Warp arrays on ``device``, as float32."""
    layers = []
    dims = []
    for lin in mlp.layers:
        w = lin.weight.detach().cpu().double().numpy().astype(np.float32)
        b = lin.bias.detach().cpu().double().numpy().astype(np.float32)
        layer = DenseLayer()
        layer.weight = wp.array(np.ascontiguousarray(w), dtype=float, device=device)
        layer.weight_t = wp.array(np.ascontiguousarray(w.T), dtype=float, device=device)
        layer.bias = wp.array(b, dtype=float, device=device)
        layer.weight_h = wp.array(np.ascontiguousarray(w).astype(np.float16), dtype=wp.float16, device=device)
        layer.weight_t_h = wp.array(np.ascontiguousarray(w.T).astype(np.float16), dtype=wp.float16, device=device)
        layers.append(layer)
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


# --------------------------------------------------------------------------------------------
# Kernel factories (one compiled module per activation / pass / precision, built on first use).
# Each variant needs its own ``name``: the module hash does not see the closure's activation.


@functools.cache
def _forward_kernel(activation: str, store_grad: bool, precision: str, tiles: TileConfig):
    TM, TN, TK = tiles.m, tiles.n, tiles.k
    act, act_grad = _ACT_FUNCS[activation]
    is_linear = activation == "linear"
    tf32 = precision == "tf32"
    half = precision == "float16"

    @wp.kernel(
        enable_backward=False,
        module="unique",
        name=f"dense_forward_{activation}_{int(store_grad)}_{precision}_{_tag(tiles)}",
    )
    def dense_forward(
        x_in: wp.array2d[float],
        layer: DenseLayer,
        # outputs
        y_out: wp.array2d[float],
        s_out: wp.array2d[float],
    ):
        i, j = wp.tid()
        acc = wp.tile_zeros(shape=(TM, TN), dtype=float)
        nk = (layer.weight_t.shape[0] + TK - 1) // TK
        for kk in range(nk):
            a = wp.tile_load(x_in, shape=(TM, TK), offset=(i * TM, kk * TK))
            if wp.static(half):
                b = wp.tile_load(layer.weight_t_h, shape=(TK, TN), offset=(kk * TK, j * TN))
                wp.tile_matmul(wp.tile_astype(a, wp.float16), b, acc)
            else:
                b = wp.tile_load(layer.weight_t, shape=(TK, TN), offset=(kk * TK, j * TN))
                if wp.static(tf32):
                    wp.tile_matmul(a, b, acc, precision="tf32")
                else:
                    wp.tile_matmul(a, b, acc)
        bias = wp.tile_load(layer.bias, shape=(TN,), offset=(j * TN,))
        z = wp.tile_map(wp.add, acc, wp.tile_broadcast(bias, shape=(TM, TN)))
        if wp.static(is_linear):
            wp.tile_store(y_out, z, offset=(i * TM, j * TN))
        else:
            wp.tile_store(y_out, wp.tile_map(act, z), offset=(i * TM, j * TN))
        if wp.static(store_grad):
            wp.tile_store(s_out, wp.tile_map(act_grad, z), offset=(i * TM, j * TN))

    return dense_forward


@functools.cache
def _dual_kernel(activation: str, precision: str, tiles: TileConfig):
    TM, TN, TK = tiles.m, tiles.n, tiles.k
    act, act_grad = _ACT_FUNCS[activation]
    is_linear = activation == "linear"
    tf32 = precision == "tf32"
    half = precision == "float16"

    @wp.kernel(
        enable_backward=False,
        module="unique",
        name=f"dense_dual_{activation}_{precision}_{_tag(tiles)}",
    )
    def dense_dual(
        x_in: wp.array2d[float],
        t_in: wp.array2d[float],
        layer: DenseLayer,
        # outputs
        y_out: wp.array2d[float],
        s_out: wp.array2d[float],
        t_out: wp.array2d[float],
    ):
        i, j = wp.tid()
        acc = wp.tile_zeros(shape=(TM, TN), dtype=float)
        acc_t = wp.tile_zeros(shape=(TM, TN), dtype=float)
        nk = (layer.weight_t.shape[0] + TK - 1) // TK
        for kk in range(nk):
            a = wp.tile_load(x_in, shape=(TM, TK), offset=(i * TM, kk * TK))
            at = wp.tile_load(t_in, shape=(TM, TK), offset=(i * TM, kk * TK))
            if wp.static(half):
                b = wp.tile_load(layer.weight_t_h, shape=(TK, TN), offset=(kk * TK, j * TN))
                wp.tile_matmul(wp.tile_astype(a, wp.float16), b, acc)
                wp.tile_matmul(wp.tile_astype(at, wp.float16), b, acc_t)
            else:
                b = wp.tile_load(layer.weight_t, shape=(TK, TN), offset=(kk * TK, j * TN))
                if wp.static(tf32):
                    wp.tile_matmul(a, b, acc, precision="tf32")
                    wp.tile_matmul(at, b, acc_t, precision="tf32")
                else:
                    wp.tile_matmul(a, b, acc)
                    wp.tile_matmul(at, b, acc_t)
        bias = wp.tile_load(layer.bias, shape=(TN,), offset=(j * TN,))
        z = wp.tile_map(wp.add, acc, wp.tile_broadcast(bias, shape=(TM, TN)))
        if wp.static(is_linear):
            wp.tile_store(y_out, z, offset=(i * TM, j * TN))
            wp.tile_store(t_out, acc_t, offset=(i * TM, j * TN))
        else:
            s = wp.tile_map(act_grad, z)
            wp.tile_store(y_out, wp.tile_map(act, z), offset=(i * TM, j * TN))
            wp.tile_store(s_out, s, offset=(i * TM, j * TN))
            wp.tile_store(t_out, wp.tile_map(wp.mul, acc_t, s), offset=(i * TM, j * TN))

    return dense_dual


@functools.cache
def _reverse_kernel(scale_by_s: bool, precision: str, tiles: TileConfig):
    TM, TN, TK = tiles.m, tiles.n, tiles.k
    tf32 = precision == "tf32"
    half = precision == "float16"

    @wp.kernel(
        enable_backward=False,
        module="unique",
        name=f"dense_reverse_{int(scale_by_s)}_{precision}_{_tag(tiles)}",
    )
    def dense_reverse(
        g_in: wp.array2d[float],
        layer: DenseLayer,
        s_in: wp.array2d[float],
        # outputs
        g_out: wp.array2d[float],
    ):
        i, j = wp.tid()
        acc = wp.tile_zeros(shape=(TM, TN), dtype=float)
        nk = (layer.weight.shape[0] + TK - 1) // TK
        for kk in range(nk):
            a = wp.tile_load(g_in, shape=(TM, TK), offset=(i * TM, kk * TK))
            if wp.static(half):
                b = wp.tile_load(layer.weight_h, shape=(TK, TN), offset=(kk * TK, j * TN))
                wp.tile_matmul(wp.tile_astype(a, wp.float16), b, acc)
            else:
                b = wp.tile_load(layer.weight, shape=(TK, TN), offset=(kk * TK, j * TN))
                if wp.static(tf32):
                    wp.tile_matmul(a, b, acc, precision="tf32")
                else:
                    wp.tile_matmul(a, b, acc)
        if wp.static(scale_by_s):
            s = wp.tile_load(s_in, shape=(TM, TN), offset=(i * TM, j * TN))
            wp.tile_store(g_out, wp.tile_map(wp.mul, acc, s), offset=(i * TM, j * TN))
        else:
            wp.tile_store(g_out, acc, offset=(i * TM, j * TN))

    return dense_reverse


def _grid(rows: int, cols: int) -> tuple[int, int]:
    t = tile_config()
    return ((rows + t.m - 1) // t.m, (cols + t.n - 1) // t.n)


GEMM_BACKENDS = ("tile", "cublas")
"""Who multiplies the large batches: Warp tile GEMMs (:class:`TileConfig`), or cuBLAS through
PyTorch on Warp's stream with Warp epilogues (:mod:`.dense_cublas`)."""

SMALL_BATCH_ROWS = 64
"""Default of :func:`set_small_batch_rows`: launches over at most this many rows run the SIMT
kernels of :mod:`.dense_simt` (float32 sums, any backend or precision); the Dreamer rollout and the
command of a few robots are latency-bound."""

_SIMT_ROWS = [SMALL_BATCH_ROWS]


def set_small_batch_rows(rows: int) -> None:
    """Launches over at most ``rows`` rows run the SIMT kernels from now on (0: never)."""
    if rows < 0:
        raise ValueError(f"rows must be >= 0, got {rows}")
    _SIMT_ROWS[0] = int(rows)


def _path(rows: int, backend: str) -> str:
    if backend not in GEMM_BACKENDS:
        raise ValueError(f"backend must be one of {GEMM_BACKENDS}, got {backend!r}")
    return "simt" if rows <= _SIMT_ROWS[0] else backend


def on_cublas(rows: int, backend: str) -> bool:
    """Whether layers over ``rows`` points run their products on cuBLAS (backend ``cublas`` above
    the SIMT kernels' row count)."""
    return _path(rows, backend) == "cublas"


def padded_inputs(precision: str, backend: str, rows: int) -> bool:
    """Whether a network's inputs over ``rows`` points are stored in rows padded to 16 bytes
    (:func:`~.dense_cublas.zero_padded_view`): on the cuBLAS path while it pads its widths
    (:func:`~.dense_cublas.set_padding`), so its first GEMM reads them without a copy."""
    return on_cublas(rows, backend) and dense_cublas.padding()


def _check(arr, rows: int, cols: int, name: str) -> None:
    if arr.shape != (rows, cols):
        raise ValueError(f"{name} must have shape {(rows, cols)}, got {arr.shape}")


def hidden_dtype(precision: str, backend: str, rows: int):
    """dtype of the hidden activations, tangents and adjoints of a layer over ``rows`` points:
    float16 where ``float16`` GEMMs run on cuBLAS (they round their operands to half anyway, so
    storing them in half halves the bytes moved at no further cost in accuracy), else float32."""
    if precision == "float16" and _path(rows, backend) == "cublas":
        return wp.float16
    return wp.float32


def _check_float32(path: str, *arrays) -> None:
    for a in arrays:
        if a is not None and a.dtype != wp.float32:
            raise TypeError(
                f"the {path} dense kernels need float32 operands, got {a.dtype.__name__} "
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
    precision: str = "float32",
    backend: str = "tile",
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
        precision: One of :data:`PRECISIONS`.
        backend: One of :data:`GEMM_BACKENDS` (batches of up to :func:`set_small_batch_rows` rows
            run the SIMT kernels either way).
        temps: Owner of the cuBLAS path's temporaries (default: a process-wide cache).
    """
    rows = x.shape[0]
    _check(x, rows, dims[0], "x")
    _check(y, rows, dims[1], "y")
    if s is not None:
        _check(s, rows, dims[1], "s")
    path = _path(rows, backend)
    if path != "cublas":
        _check_float32(path, x, y, s)
    if path == "simt":
        dense_simt.forward(layer, activation, x, y, s)
        return
    if path == "cublas":
        dense_cublas.forward(layer, activation, x, y, s, precision, temps)
        return
    kernel = _forward_kernel(activation, s is not None, precision, tile_config())
    wp.launch_tiled(
        kernel,
        dim=_grid(rows, dims[1]),
        inputs=[x, layer],
        outputs=[y, s if s is not None else y],
        block_dim=tile_config().block_dim,
        device=x.device,
    )


def dense_dual(
    layer: DenseLayer,
    dims: tuple[int, int],
    activation: str,
    x: wp.array2d[float],
    t: wp.array2d[float],
    y: wp.array2d[float],
    s: wp.array2d[float],
    t_out: wp.array2d[float],
    precision: str = "float32",
    backend: str = "tile",
    temps: Scratch | None = None,
) -> None:
    """Primal and tangent: ``y = act(z)``, ``s = act'(z)``, ``t_out = (t W^T) * s`` with
    ``z = x W^T + b``. Shapes: x, t (P, in); y, s, t_out (P, out)."""
    rows = x.shape[0]
    _check(x, rows, dims[0], "x")
    _check(t, rows, dims[0], "t")
    for name, arr in (("y", y), ("s", s), ("t_out", t_out)):
        _check(arr, rows, dims[1], name)
    path = _path(rows, backend)
    if path != "cublas":
        _check_float32(path, x, t, y, s, t_out)
    if path == "simt":
        dense_simt.dual(layer, activation, x, t, y, s, t_out)
        return
    if path == "cublas":
        dense_cublas.dual(layer, activation, x, t, y, s, t_out, precision, temps)
        return
    wp.launch_tiled(
        _dual_kernel(activation, precision, tile_config()),
        dim=_grid(rows, dims[1]),
        inputs=[x, t, layer],
        outputs=[y, s, t_out],
        block_dim=tile_config().block_dim,
        device=x.device,
    )


def dense_reverse(
    layer: DenseLayer,
    dims: tuple[int, int],
    g: wp.array2d[float],
    g_out: wp.array2d[float],
    s: wp.array2d[float] | None = None,
    precision: str = "float32",
    backend: str = "tile",
    temps: Scratch | None = None,
) -> None:
    """Adjoint of one layer: ``g_out = (g W) * s`` (``* s`` only when ``s`` is given).

    Shapes: g (P, out); g_out and s (P, in), with ``dims = (in, out)``."""
    rows = g.shape[0]
    _check(g, rows, dims[1], "g")
    _check(g_out, rows, dims[0], "g_out")
    if s is not None:
        _check(s, rows, dims[0], "s")
    path = _path(rows, backend)
    if path != "cublas":
        _check_float32(path, g, g_out, s)
    if path == "simt":
        dense_simt.reverse(layer, g, g_out, s)
        return
    if path == "cublas":
        dense_cublas.reverse(layer, g, g_out, s, precision, temps)
        return
    wp.launch_tiled(
        _reverse_kernel(s is not None, precision, tile_config()),
        dim=_grid(rows, dims[0]),
        inputs=[g, layer, s if s is not None else g_out],
        outputs=[g_out],
        block_dim=tile_config().block_dim,
        device=g.device,
    )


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
    slots: tuple[int, int] = (0, 1),
    precision: str = "float32",
    backend: str = "tile",
) -> None:
    """Evaluate a whole MLP on already standardised inputs ``x`` (P, in) into ``y`` (P, out).

    Hidden activations ping-pong between the two scratch buffers ``slots``, stored as
    :func:`hidden_dtype` says."""
    h = mlp_features(net, x, scratch, slots, precision, backend)
    dims = (net.dims[-2], net.dims[-1])
    dense_forward(net.layers[-1], dims, "linear", h, y, precision=precision, backend=backend, temps=scratch)


def _hidden_layers(net: MLPWeights, x, scratch: Scratch, slots, precision: str, backend: str, first: int, stop: int):
    """Layers ``first .. stop - 1`` of ``net`` on ``x``, ping-ponging between scratch ``slots``."""
    rows = x.shape[0]
    h = x
    dtype = hidden_dtype(precision, backend, rows)
    for li in range(first, stop):
        layer = net.layers[li]
        dims = (net.dims[li], net.dims[li + 1])
        out = scratch.view(slots[li % 2], rows, dims[1], dtype)
        dense_forward(layer, dims, net.activation, h, out, precision=precision, backend=backend, temps=scratch)
        h = out
    return h


def mlp_features(
    net: MLPWeights,
    x: wp.array2d[float],
    scratch: Scratch,
    slots: tuple[int, int] = (0, 1),
    precision: str = "float32",
    backend: str = "tile",
    first: int = 0,
) -> wp.array2d[float]:
    """Every layer of ``net`` from ``first`` but the last on ``x`` (P, dims[first]): the network's
    standardised inputs, or with ``first > 0`` the activations of layer ``first - 1`` (which a
    caller computed itself, in scratch buffer ``slots[(first - 1) % 2]``). Returns the last hidden
    activations (P, hidden) (``x`` itself when no layer runs), a view of scratch buffer
    ``slots[(L - 2) % 2]`` in :func:`hidden_dtype`, for a consumer that applies the last (linear)
    layer itself."""
    return _hidden_layers(net, x, scratch, slots, precision, backend, first, len(net.layers) - 1)


def mlp_pending_features(
    net: MLPWeights,
    x: wp.array2d[float],
    scratch: Scratch,
    slots: tuple[int, int] = (0, 1),
    precision: str = "float32",
    backend: str = "tile",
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
    if first > last or not on_cublas(x.shape[0], backend):
        return mlp_features(net, x, scratch, slots, precision, backend, first), False
    h = _hidden_layers(net, x, scratch, slots, precision, backend, first, last)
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
