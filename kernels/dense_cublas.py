"""The GEMMs of large-batch dense layers on cuBLAS (through PyTorch), with Warp epilogues.

On an H100, cuBLAS runs the planner's 256 x 256 layer over 8480 rows in 8 us with float16
operands and 20 us with TF32, against 62 us for the best Warp tile GEMM (float32; Warp's
float16/TF32 tiles are no faster), measured side by side by ``scripts/bench_dense.py``. This
module runs ``x @ W^T`` (or ``g @ W``) with ``torch.mm`` on Warp's current stream, so that the
products land in the same CUDA graph as the Warp kernels around them, and leaves bias, activation
and tangent scaling to the epilogue kernels of :mod:`.dense_epilogue`.

With ``float16`` the products are half (cuBLAS sums in float32 and rounds the result) and hidden
operands arrive and leave in half (:func:`~.mlp.hidden_dtype`), so no conversion pass runs between
layers; only float32 network inputs and seeds are rounded to half on the way in, and float32
outputs are written from the half product.

Nothing is allocated while a graph is captured: the operand copies and products live in buffers
of the caller's :class:`~.mlp.Scratch` (the planner's workspaces, freed with them), created on the
first (eager) call; direct calls without one use a process-wide cache per (stream, role, shape,
dtype). On the CPU the same code runs ``torch.mm`` on
Warp's CPU arrays (zero-copy).
"""

from __future__ import annotations

import contextlib

import warp as wp

from . import dense_epilogue

_TEMPS: dict = {}
_STREAMS: dict = {}


def _torch():
    import torch

    return torch


def _stream_scope(device):
    """``torch.cuda.stream`` on Warp's current stream of ``device`` (a no-op on the CPU)."""
    if not device.is_cuda:
        return contextlib.nullcontext()
    stream = wp.get_stream(device)
    ext = _STREAMS.get(stream.cuda_stream)
    if ext is None:
        ext = _STREAMS[stream.cuda_stream] = wp.stream_to_torch(stream)
    return _torch().cuda.stream(ext)


def _temp(device, role: str, shape: tuple[int, int], dtype, temps=None):
    if temps is not None:
        return temps.torch_buffer(role, shape, dtype)
    torch = _torch()
    stream = wp.get_stream(device).cuda_stream if device.is_cuda else 0
    key = (str(device), stream, role, shape, dtype)
    buf = _TEMPS.get(key)
    if buf is None:
        if device.is_cuda and wp.get_stream(device).is_capturing:
            raise RuntimeError(
                f"dense_cublas: buffer {role} {shape} first needed during graph capture; run eagerly first"
            )
        buf = _TEMPS[key] = torch.empty(shape, dtype=dtype, device=wp.device_to_torch(device))
    return buf


@contextlib.contextmanager
def _math(precision: str):
    """cuBLAS math mode of ``precision`` for the products issued inside (restored after)."""
    m = _torch().backends.cuda.matmul
    saved = (m.allow_tf32, m.allow_fp16_reduced_precision_reduction)
    m.allow_tf32 = precision == "tf32"
    m.allow_fp16_reduced_precision_reduction = False  # float16 operands, float32 sums
    try:
        yield
    finally:
        m.allow_tf32, m.allow_fp16_reduced_precision_reduction = saved


def _half_operand(a: wp.array, role: str, temps):
    """``a`` as a float16 torch tensor: itself when stored in half, else a rounded copy."""
    torch = _torch()
    ta = wp.to_torch(a)
    if ta.dtype == torch.float16:
        return ta
    ah = _temp(a.device, role + "_a16", tuple(a.shape), torch.float16, temps)
    ah.copy_(ta)
    return ah


def _product(a: wp.array, b_full: wp.array, b_half: wp.array, out, precision: str, role: str, temps):
    """``out = a @ b`` (torch tensor ``out``). float16 multiplies half operands (``a`` rounded to
    half unless stored so) with float32 sums and a half result, copied into ``out`` when ``out``
    is float32; otherwise ``a`` and ``out`` are float32."""
    torch = _torch()
    device = a.device
    with _math(precision):
        if precision == "float16":
            ah = _half_operand(a, role, temps)
            if out.dtype == torch.float16:
                torch.mm(ah, wp.to_torch(b_half), out=out)
                return
            zh = _temp(device, role + "_z16", tuple(out.shape), torch.float16, temps)
            torch.mm(ah, wp.to_torch(b_half), out=zh)
            out.copy_(zh)
        else:
            torch.mm(wp.to_torch(a), wp.to_torch(b_full), out=out)


def _product_dtype(precision: str):
    """dtype of the products handed to the epilogues: half for float16 (cuBLAS rounds them to half
    either way), else float32."""
    torch = _torch()
    return torch.float16 if precision == "float16" else torch.float32


def _check_storage(precision: str, *arrays) -> None:
    if precision != "float16":
        for a in arrays:
            if a is not None and a.dtype != wp.float32:
                raise TypeError(f"precision {precision!r} needs float32 operands, got {a.dtype.__name__}")


def forward(layer, activation: str, x, y, s, precision: str, temps=None) -> None:
    """``y = act(x W^T + b)`` (and ``s``) with the product on cuBLAS. With ``float16`` any of
    ``x``, ``y``, ``s`` may be stored in half (hidden activations); otherwise all are float32."""
    _check_storage(precision, x, y, s)
    with _stream_scope(x.device):
        if activation == "linear" and s is None and precision != "float16":
            with _math(precision):
                _torch().addmm(wp.to_torch(layer.bias), wp.to_torch(x), wp.to_torch(layer.weight_t),
                               out=wp.to_torch(y))  # fmt: skip
            return
        z = _temp(x.device, "z", tuple(y.shape), _product_dtype(precision), temps)
        _product(x, layer.weight_t, layer.weight_t_h, z, precision, "x", temps)
        dense_epilogue.forward_epilogue(wp.from_torch(z), layer.bias, activation, y, s)


def _stacked(x: wp.array, t: wp.array):
    """``[x; t]`` as one (2P, in) array when ``t`` directly follows ``x`` in memory, else None."""
    if not (x.is_contiguous and t.is_contiguous and x.shape == t.shape and x.dtype == t.dtype and x.ptr):
        return None
    if t.ptr != x.ptr + x.size * wp.types.type_size_in_bytes(x.dtype):
        return None
    both = wp.array(ptr=x.ptr, dtype=x.dtype, shape=(2 * x.shape[0], x.shape[1]), device=x.device, copy=False)
    both._ref = (x, t)  # keep the owners alive
    return both


def dual(layer, activation: str, x, t, y, s, t_out, precision: str, temps=None) -> None:
    """Primal and tangent with both products on cuBLAS (one GEMM over ``[x; t]`` when the two
    are adjacent in memory, as the Lagrangian workspaces lay them out)."""
    _check_storage(precision, x, t, y, s, t_out)
    dtype = _product_dtype(precision)
    with _stream_scope(x.device):
        both = _stacked(x, t)
        if both is not None:
            rows = x.shape[0]
            zz = _temp(x.device, "zz", (2 * rows, y.shape[1]), dtype, temps)
            _product(both, layer.weight_t, layer.weight_t_h, zz, precision, "xt", temps)
            z, zt = zz[:rows], zz[rows:]
        else:
            z = _temp(x.device, "z", tuple(y.shape), dtype, temps)
            zt = _temp(x.device, "zt", tuple(y.shape), dtype, temps)
            _product(x, layer.weight_t, layer.weight_t_h, z, precision, "x", temps)
            _product(t, layer.weight_t, layer.weight_t_h, zt, precision, "t", temps)
        if activation == "linear":  # s = 1: y = z + b, t_out = zt
            dense_epilogue.dual_linear_epilogue(wp.from_torch(z), wp.from_torch(zt), layer.bias, y, t_out)
            return
        dense_epilogue.dual_epilogue(wp.from_torch(z), wp.from_torch(zt), layer.bias, activation, y, s, t_out)


def reverse(layer, g, g_out, s, precision: str, temps=None) -> None:
    """Adjoint ``g_out = (g W) * s`` with the product on cuBLAS."""
    _check_storage(precision, g, g_out, s)
    with _stream_scope(g.device):
        if s is None:
            _product(g, layer.weight, layer.weight_h, wp.to_torch(g_out), precision, "g", temps)
            return
        z = _temp(g.device, "zg", tuple(g_out.shape), _product_dtype(precision), temps)
        _product(g, layer.weight, layer.weight_h, z, precision, "g", temps)
        dense_epilogue.scale_epilogue(wp.from_torch(z), s, g_out)
