"""Packed MLP weights and the block primitives of :mod:`.dreamer_grid`'s kernels.

A network's layers are packed into flat arrays (:class:`PackedMLP`, :func:`pack_mlp`) so that one
kernel loops over any depth at run time; :func:`block_sync`, :func:`warp_sum8` and
:func:`shared_row` are the block barrier, the warp sum and the block's scratch row on CUDA (on the
CPU, where a block is one thread, no-ops and a row of a plain array).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .activations import ACTIVATION_IDS
from .mlp import MLPWeights

WARP_SIZE = 32
"""Lanes of a CUDA warp: the lanes that share one output's products."""
ROWS = 8
"""Outputs a warp computes at once (independent loads in flight)."""

vec8 = wp.types.vector(length=ROWS, dtype=float)
UNROLL = 8
"""Products each lane loads per loop trip and output (a 256-wide input is one trip)."""
LINEAR = ACTIVATION_IDS["linear"]

_BLOCK_SYNC = """
#if defined(__CUDA_ARCH__)
__syncthreads();
#endif
return 0;
"""

_WARP_SUM8 = """
#if defined(__CUDA_ARCH__)
wp::vec_t<8, float> r = v;
for (int o = 16; o > 0; o >>= 1) {
    for (int c = 0; c < 8; ++c) r.c[c] += __shfl_xor_sync(0xffffffffu, r.c[c], o);
}
return r;
#else
return v;
#endif
"""


SHARED_FLOATS = 8192
"""Floats of the block's shared-memory scratch row on CUDA (32 KiB)."""

_SHARED_ROW = f"""
#if defined(__CUDA_ARCH__)
__shared__ float row[{SHARED_FLOATS}];
return wp::array_t<float>(row, n);
#else
return wp::array_t<float>(buf.data + (size_t)r * buf.shape[1], n);
#endif
"""


@wp.func_native(_SHARED_ROW)
def shared_row(buf: wp.array2d[float], r: int, n: int) -> wp.array[float]:
    """The block's scratch row of ``n`` floats: shared memory on CUDA (one per block: call it once
    per kernel), row ``r`` of ``buf`` on the CPU."""
    ...


@wp.func_native(_BLOCK_SYNC)
def block_sync() -> int:
    """Barrier of the block (``__syncthreads``, which also orders its global-memory accesses); a
    no-op on the CPU, where a block is one thread."""
    ...


@wp.func_native(_WARP_SUM8)
def warp_sum8(v: vec8) -> vec8:
    """Sum of ``v`` over the 32 lanes of the warp (every lane gets it); ``v`` on the CPU."""
    ...


@wp.struct
class PackedMLP:
    """One MLP's layers in flat arrays, for kernels that loop over the layers at run time."""

    w: wp.array[float]
    """Every layer's weight (out, in), row-major, concatenated, float32."""
    wt: wp.array[float]
    """Every layer's transposed weight (in, out), row-major, concatenated (the adjoint reads it)."""
    b: wp.array[float]
    """Every layer's bias, concatenated."""
    dims: wp.array[int]
    """Widths (in, hidden..., out), shape (n_layers + 1,)."""
    w_off: wp.array[int]
    """Offset of layer l in ``w`` and ``wt``, shape (n_layers,)."""
    b_off: wp.array[int]
    """Offset of layer l in ``b``, shape (n_layers,)."""
    n_layers: int
    act: int
    """Activation id (:data:`~.activations.ACTIVATION_IDS`) after every layer but the last."""
    in_mean: wp.array[float]
    """Input standardisation mean, shape (in,)."""
    in_std: wp.array[float]
    """Input standardisation std, shape (in,)."""


def pack_mlp(net: MLPWeights) -> PackedMLP:
    """Copy the layers of ``net`` into one :class:`PackedMLP` on the same device."""
    device = net.in_mean.device
    ws, wts, bs, w_off, b_off = [], [], [], [], []
    wo = bo = 0
    for layer in net.layers:
        w = layer.weight.numpy()
        ws.append(w.ravel())
        wts.append(np.ascontiguousarray(w.T).ravel())
        bs.append(layer.bias.numpy())
        w_off.append(wo)
        b_off.append(bo)
        wo += w.size
        bo += w.shape[0]
    p = PackedMLP()
    p.w = wp.array(np.concatenate(ws), dtype=float, device=device)
    p.wt = wp.array(np.concatenate(wts), dtype=float, device=device)
    p.b = wp.array(np.concatenate(bs), dtype=float, device=device)
    p.dims = wp.array(np.asarray(net.dims, dtype=np.int32), dtype=int, device=device)
    p.w_off = wp.array(np.asarray(w_off, dtype=np.int32), dtype=int, device=device)
    p.b_off = wp.array(np.asarray(b_off, dtype=np.int32), dtype=int, device=device)
    p.n_layers = len(net.layers)
    p.act = ACTIVATION_IDS[net.activation]
    p.in_mean = net.in_mean
    p.in_std = net.in_std
    return p
