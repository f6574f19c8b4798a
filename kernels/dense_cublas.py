"""The GEMMs of large-batch dense layers on cuBLAS (through PyTorch), with Warp epilogues.

cuBLAS multiplies the planner's layers several times faster than Warp's tile GEMMs (measured:
docs/planner_results.md). This module runs ``x @ W^T`` (or ``g @ W``) with ``torch.mm`` on Warp's
current stream, so that the products land in the same CUDA graph as the Warp kernels around them,
and leaves bias, activation and tangent scaling to the epilogue kernels of :mod:`.dense_epilogue`.
On the CPU the same code runs ``torch.mm`` on Warp's CPU arrays (zero-copy).

With ``float16`` the products are half (cuBLAS sums in float32 and rounds the result) and hidden
operands arrive and leave in half (:func:`~.mlp.hidden_dtype`), so no conversion pass runs between
layers; float32 outputs are written from the half product.

Widths that are not whole 16-byte rows (18 joint coordinates, the 171 mass-factor entries, value
heads of 1) are padded to :data:`ALIGN_BYTES`, which keeps cuBLAS on its fast kernels: weights
once, with zeros; operands either arrive as :func:`zero_padded_view` s (the planner's input
kernels, seeds and unit seeds write them so, in the GEMM dtype) or are copied into zero-padded
buffers.

Nothing is allocated while a graph is captured: the operand copies and products live in buffers
of the caller's :class:`~.mlp.Scratch` (the planner's workspaces, freed with them), created on the
first (eager) call; direct calls without one use a process-wide cache per (stream, role, shape,
dtype).
"""

from __future__ import annotations

import contextlib
import weakref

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


def _temp(device, role: str, shape: tuple[int, int], dtype, temps=None, zeroed: bool = False):
    """A torch buffer for ``role``; ``zeroed`` ones start at zero (see :func:`_padded_operand`)."""
    if temps is not None:
        return temps.torch_buffer(role, shape, dtype, zeroed=zeroed)
    torch = _torch()
    stream = wp.get_stream(device).cuda_stream if device.is_cuda else 0
    key = (str(device), stream, role, shape, dtype)
    buf = _TEMPS.get(key)
    if buf is None:
        _check_not_capturing(device, f"dense_cublas: buffer {role} {shape}")
        make = torch.zeros if zeroed else torch.empty
        buf = _TEMPS[key] = make(shape, dtype=dtype, device=wp.device_to_torch(device))
    return buf


def _check_not_capturing(device, what: str) -> None:
    if device.is_cuda and wp.get_stream(device).is_capturing:
        raise RuntimeError(f"{what} first needed during graph capture; run eagerly first")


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


# --------------------------------------------------------------------------------------------
# Padding to 16-byte rows

ALIGN_BYTES = 16
"""Row alignment cuBLAS's fast tensor-core kernels need: with a reduction or output width that is
not a multiple of 16 bytes (the 18 joint coordinates, the 171 entries of the mass factor, the 1 of
a value head) it falls back to CUTLASS ``align1``/``align2`` kernels, which the planner's kernel
profile shows several times slower than its aligned ``nvjet`` kernels on the same rows."""

_PADDED_WEIGHTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def aligned_width(n: int, dtype) -> int:
    """``n`` rounded up to whole :data:`ALIGN_BYTES` rows of ``dtype`` (a torch or Warp dtype)."""
    size = _torch().empty((), dtype=dtype).element_size() if not isinstance(dtype, type) else None
    if size is None:
        size = wp.types.type_size_in_bytes(dtype)
    per = ALIGN_BYTES // size
    return -(-n // per) * per


_PAD_BASE = "zero_padded_base"
"""Attribute of the views made by :func:`zero_padded_view`: the zero-padded buffer behind them."""


def zero_padded_view(buffer: wp.array, rows: int, cols: int, start: int = 0) -> wp.array:
    """``buffer[start:start + rows, :cols]`` of a zero buffer ``(R, aligned_width(cols))`` whose pad
    columns nothing writes: a product reads it as its padded operand directly, without a copy."""
    if buffer.shape[1] != aligned_width(cols, buffer.dtype) or start + rows > buffer.shape[0]:
        raise ValueError(f"buffer {buffer.shape} does not hold ({rows}, {cols}) from row {start} with aligned rows")
    base = buffer[start : start + rows]
    view = base[:, :cols]
    setattr(view, _PAD_BASE, base)
    return view


def _padded_weight(b: wp.array, kp: int, np_: int):
    """``b`` (k, n) in a zero (kp, np_) torch tensor, made once per weight array. Zero rows meet the
    operand's zero pad columns and zero columns give products that nothing reads, so the padded
    product equals the unpadded one."""
    w = _PADDED_WEIGHTS.get(b)
    if w is None or tuple(w.shape) != (kp, np_):
        _check_not_capturing(b.device, f"dense_cublas: padded weight {b.shape} -> {(kp, np_)}")
        tb = wp.to_torch(b)
        w = _torch().zeros((kp, np_), dtype=tb.dtype, device=tb.device)
        w[: b.shape[0], : b.shape[1]] = tb
        _PADDED_WEIGHTS[b] = w
    return w


def _operand(a: wp.array, dtype, kp: int, role: str, temps):
    """``a`` (rows, k) as a torch tensor of ``dtype`` with ``kp >= k`` columns: itself when it
    already is one, else a copy (rounded to half for float16) into a buffer whose pad columns are
    zero (written once: the copies fill only the first ``k``)."""
    ta = wp.to_torch(a)
    rows, k = ta.shape
    if kp == k and ta.dtype == dtype:
        return ta
    base = getattr(a, _PAD_BASE, None)
    if base is not None and base.dtype == a.dtype and ta.dtype == dtype and base.shape[1] == kp:
        return wp.to_torch(base)[:rows]  # a zero_padded_view: the product reads its pad columns
    name = f"{role}_a{k}to{kp}" if kp != k else f"{role}_a16"
    buf = _temp(a.device, name, (rows, kp), dtype, temps, zeroed=kp != k)
    (buf[:, :k] if kp != k else buf).copy_(ta)
    return buf


def _product(a: wp.array, b_full: wp.array, b_half: wp.array, precision: str, role: str, temps, out=None):
    """``a @ b``, returned as a torch tensor. float16 multiplies half operands (``a`` rounded to
    half unless stored so) with float32 sums and a half result; otherwise ``a`` and the result
    are float32. The result lands in ``out`` when given (in place when it has the product's dtype and
    ``n`` or the padded width columns, else converted), else in a
    buffer of ``role`` (returned as a view of its first ``n`` columns when the width is padded)."""
    torch = _torch()
    b = b_half if precision == "float16" else b_full
    k, n = b.shape
    op_dtype = torch.float16 if precision == "float16" else torch.float32
    kp, np_ = aligned_width(k, op_dtype), aligned_width(n, op_dtype)
    if out is not None and out.dtype == op_dtype and out.shape[1] != np_:
        np_ = n  # written in place: a padded product would need a copy into ``out``
    rows = a.shape[0]
    with _math(precision):
        ta = _operand(a, op_dtype, kp, role, temps)
        tb = wp.to_torch(b) if (kp, np_) == (k, n) else _padded_weight(b, kp, np_)
        if out is not None and out.dtype == op_dtype and out.shape[1] == np_:  # in place (padded rows or not)
            torch.mm(ta, tb, out=out)
            return out
        z = _temp(a.device, role + "_z", (rows, np_), op_dtype, temps)
        torch.mm(ta, tb, out=z)
        z = z[:, :n] if np_ != n else z
        if out is None:
            return z
        out.copy_(z)
        return out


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
        z = _product(x, layer.weight_t, layer.weight_t_h, precision, "x", temps)
        dense_epilogue.forward_epilogue(wp.from_torch(z), layer.bias, activation, y, s)


def forward_product(layer, x, precision: str, temps=None) -> wp.array:
    """``x W^T`` without the bias or activation, as a Warp view of the product buffer (half with
    ``float16``, else float32), for a consumer that applies them itself (see
    :func:`~.mlp.mlp_features`'s ``pending``). The view stays valid until the next product of the
    same role and shape in ``temps``."""
    _check_storage(precision, x)
    with _stream_scope(x.device):
        return wp.from_torch(_product(x, layer.weight_t, layer.weight_t_h, precision, "x", temps))


def _stacked(x: wp.array, t: wp.array):
    """``[x; t]`` as one (2P, in) array when ``t`` directly follows ``x`` in memory, else None."""
    bx, bt = getattr(x, _PAD_BASE, None), getattr(t, _PAD_BASE, None)
    if bx is not None or bt is not None:  # zero_padded_views: adjacent bases make a padded pair
        both = _stacked(bx, bt) if bx is not None and bt is not None and x.shape == t.shape else None
        if both is None:
            return None
        view = both[:, : x.shape[1]]
        setattr(view, _PAD_BASE, both)
        return view
    if not (x.is_contiguous and t.is_contiguous and x.shape == t.shape and x.dtype == t.dtype and x.ptr):
        return None
    if t.ptr != x.ptr + x.size * wp.types.type_size_in_bytes(x.dtype):
        return None
    both = wp.array(ptr=x.ptr, dtype=x.dtype, shape=(2 * x.shape[0], x.shape[1]), device=x.device, copy=False)
    both._ref = (x, t)  # keep the owners alive
    return both


def dual_products(layer, x, t, precision: str, temps=None) -> tuple[wp.array, wp.array]:
    """``(x W^T, t W^T)`` without the bias, as Warp views of the product buffers (half with
    ``float16``, else float32; one GEMM over ``[x; t]`` when the two are adjacent in memory, as the
    Lagrangian workspaces lay them out). The views stay valid until the next product of the same
    role, shape and buffers (``temps``)."""
    _check_storage(precision, x, t)
    with _stream_scope(x.device):
        both = _stacked(x, t)
        if both is not None:
            rows = x.shape[0]
            zz = _product(both, layer.weight_t, layer.weight_t_h, precision, "xt", temps)
            return wp.from_torch(zz[:rows]), wp.from_torch(zz[rows:])
        z = _product(x, layer.weight_t, layer.weight_t_h, precision, "x", temps)
        zt = _product(t, layer.weight_t, layer.weight_t_h, precision, "t", temps)
        return wp.from_torch(z), wp.from_torch(zt)


def dual(layer, activation: str, x, t, y, s, t_out, precision: str, temps=None) -> None:
    """Primal and tangent with both products on cuBLAS (:func:`dual_products`), then one epilogue."""
    _check_storage(precision, y, s, t_out)
    z, zt = dual_products(layer, x, t, precision, temps)
    with _stream_scope(x.device):
        if activation == "linear":  # s = 1: y = z + b, t_out = zt
            dense_epilogue.dual_linear_epilogue(z, zt, layer.bias, y, t_out)
            return
        dense_epilogue.dual_epilogue(z, zt, layer.bias, activation, y, s, t_out)


def reverse(layer, g, g_out, s, precision: str, temps=None) -> None:
    """Adjoint ``g_out = (g W) * s`` with the product on cuBLAS."""
    _check_storage(precision, g, g_out, s)
    with _stream_scope(g.device):
        if s is None:
            base = getattr(g_out, _PAD_BASE, None)  # a zero_padded_view in the product's dtype: into its rows
            out = wp.to_torch(g_out)
            if base is not None and base.dtype == (wp.float16 if precision == "float16" else wp.float32):
                out = wp.to_torch(base)[: g_out.shape[0]]
            _product(g, layer.weight, layer.weight_h, precision, "g", temps, out=out)
            return
        z = _product(g, layer.weight, layer.weight_h, precision, "g", temps)
        dense_epilogue.scale_epilogue(wp.from_torch(z), s, g_out)
