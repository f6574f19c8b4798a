"""The GEMMs of large-batch dense layers on cuBLAS (through PyTorch), with Warp epilogues.

On an H100, cuBLAS runs the planner's 256 x 256 layer over 8480 rows in 8 us with float16
operands and 20 us with TF32, against 62 us for the best Warp tile GEMM (float32; Warp's
float16/TF32 tiles are no faster), measured side by side by ``scripts/bench_dense.py``. This
module runs ``x @ W^T`` (or ``g @ W``) with ``torch.mm`` on Warp's current stream, so that the
products land in the same CUDA graph as the Warp kernels around them, and leaves bias, activation
and tangent scaling to the epilogue kernels of :mod:`.dense_epilogue`.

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


def _product(a: wp.array, b_full: wp.array, b_half: wp.array, out, precision: str, role: str, temps):
    """``out = a @ b`` (torch tensor ``out``, float32); float16 rounds both operands to half."""
    torch = _torch()
    device = a.device
    ta = wp.to_torch(a)
    with _math(precision):
        if precision == "float16":
            ah = _temp(device, role + "_a16", tuple(a.shape), torch.float16, temps)
            ah.copy_(ta)
            zh = _temp(device, role + "_z16", tuple(out.shape), torch.float16, temps)
            torch.mm(ah, wp.to_torch(b_half), out=zh)
            out.copy_(zh)
        else:
            torch.mm(ta, wp.to_torch(b_full), out=out)


def forward(layer, activation: str, x, y, s, precision: str, temps=None) -> None:
    """``y = act(x W^T + b)`` (and ``s``) with the product on cuBLAS."""
    torch = _torch()
    with _stream_scope(x.device):
        if activation == "linear" and s is None and precision != "float16":
            with _math(precision):
                torch.addmm(wp.to_torch(layer.bias), wp.to_torch(x), wp.to_torch(layer.weight_t), out=wp.to_torch(y))
            return
        z = _temp(x.device, "z", tuple(y.shape), torch.float32, temps)
        _product(x, layer.weight_t, layer.weight_t_h, z, precision, "x", temps)
        dense_epilogue.forward_epilogue(wp.from_torch(z), layer.bias, activation, y, s)


def _stacked(x: wp.array, t: wp.array):
    """``[x; t]`` as one (2P, in) array when ``t`` directly follows ``x`` in memory, else None."""
    if not (x.is_contiguous and t.is_contiguous and x.shape == t.shape and x.ptr):
        return None
    if t.ptr != x.ptr + x.size * 4:
        return None
    both = wp.array(ptr=x.ptr, dtype=float, shape=(2 * x.shape[0], x.shape[1]), device=x.device, copy=False)
    both._ref = (x, t)  # keep the owners alive
    return both


def dual(layer, activation: str, x, t, y, s, t_out, precision: str, temps=None) -> None:
    """Primal and tangent with both products on cuBLAS (one GEMM over ``[x; t]`` when the two
    are adjacent in memory, as the Lagrangian workspaces lay them out)."""
    torch = _torch()
    with _stream_scope(x.device):
        both = _stacked(x, t)
        if both is not None:
            rows = x.shape[0]
            zz = _temp(x.device, "zz", (2 * rows, y.shape[1]), torch.float32, temps)
            _product(both, layer.weight_t, layer.weight_t_h, zz, precision, "xt", temps)
            z, zt = zz[:rows], zz[rows:]
        else:
            z = _temp(x.device, "z", tuple(y.shape), torch.float32, temps)
            zt = _temp(x.device, "zt", tuple(y.shape), torch.float32, temps)
            _product(x, layer.weight_t, layer.weight_t_h, z, precision, "x", temps)
            _product(t, layer.weight_t, layer.weight_t_h, zt, precision, "t", temps)
        if activation == "linear":  # s = 1: y = z + b, t_out = zt
            dense_epilogue.forward_epilogue(wp.from_torch(z), layer.bias, activation, y, None)
            wp.copy(t_out, wp.from_torch(zt))
            return
        dense_epilogue.dual_epilogue(wp.from_torch(z), wp.from_torch(zt), layer.bias, activation, y, s, t_out)


def reverse(layer, g, g_out, s, precision: str, temps=None) -> None:
    """Adjoint ``g_out = (g W) * s`` with the product on cuBLAS."""
    torch = _torch()
    with _stream_scope(g.device):
        if s is None:
            _product(g, layer.weight, layer.weight_h, wp.to_torch(g_out), precision, "g", temps)
            return
        z = _temp(g.device, "zg", tuple(g_out.shape), torch.float32, temps)
        _product(g, layer.weight, layer.weight_h, z, precision, "g", temps)
        dense_epilogue.scale_epilogue(wp.from_torch(z), s, g_out)
