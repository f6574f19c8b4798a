"""Whole MLPs inside one thread block: a network per point without a launch per layer.

The Dreamer rollout of a few robots evaluates small networks on one point per robot, step after
step; layer by layer that is a chain of launches whose latency, not their work, sets the time
(about 25 launches per step, ``scripts/bench_planner.py --stage-profile``). Here one block of
``lanes`` threads runs a whole network on one point: each warp owns groups of :data:`ROWS`
outputs, its lanes sum strided, coalesced slices of the products (unrolled by :data:`UNROLL` for
loads in flight), a shuffle reduces them, lane u applies bias and activation to output u, and a block barrier
separates the layers. Activations live in a scratch row in the block's shared memory (:func:`shared_row`).
On the CPU a block is one thread (``lanes = 1``): the same code runs serially, the barrier and
the shuffle are no-ops.

A network's layers are packed into flat arrays (:class:`PackedMLP`, :func:`pack_mlp`) so that one
kernel loops over any depth at run time. Sums are float32.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .activations import ACTIVATION_IDS, activate, activate_grad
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
"""Floats of the block's shared-memory scratch row on CUDA (32 KiB; :func:`block_layout` checks)."""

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


# --------------------------------------------------------------------------------------------
# Block primitives. ``buf`` is the block's scratch row (:func:`shared_row`); ``*_off`` index it.
# ``lane`` in [0, lanes); lanes is a multiple of WARP_SIZE on CUDA, 1 on the CPU.


@wp.func
def _lane_geometry(lane: int, lanes: int):
    """(lanes per warp, warps, this warp, lane in warp)."""
    ws = wp.min(lanes, WARP_SIZE)
    wid = lane // ws
    return ws, lanes // ws, wid, lane - wid * ws


@wp.func
def _row(a_off: int, j: int, n_rows: int, n_cols: int) -> int:
    return a_off + wp.min(j, n_rows - 1) * n_cols


@wp.func
def rows_dot(
    a: wp.array[float],
    a_off: int,
    n_rows: int,
    n_cols: int,
    j0: int,
    buf: wp.array[float],
    x_off: int,
    t_off: int,
    wl: int,
    ws: int,
):
    """``sum_k A[j0 + u, k] x[k]`` for u < :data:`ROWS` (and of ``t`` when ``t_off >= 0``) for
    row-major A (n_rows, n_cols) at ``a[a_off:]``; rows past the end repeat the last one. Returns
    the warp-reduced (primal, tangent) sums."""
    r0 = _row(a_off, j0, n_rows, n_cols)
    r1 = _row(a_off, j0 + 1, n_rows, n_cols)
    r2 = _row(a_off, j0 + 2, n_rows, n_cols)
    r3 = _row(a_off, j0 + 3, n_rows, n_cols)
    r4 = _row(a_off, j0 + 4, n_rows, n_cols)
    r5 = _row(a_off, j0 + 5, n_rows, n_cols)
    r6 = _row(a_off, j0 + 6, n_rows, n_cols)
    r7 = _row(a_off, j0 + 7, n_rows, n_cols)
    acc = vec8()
    acc_t = vec8()
    k0 = wl
    while k0 < n_cols:
        for u in range(UNROLL):  # unrolled: UNROLL * ROWS independent weight loads in flight
            k = k0 + u * ws
            if k < n_cols:
                wk = vec8(a[r0 + k], a[r1 + k], a[r2 + k], a[r3 + k], a[r4 + k], a[r5 + k], a[r6 + k], a[r7 + k])
                acc += buf[x_off + k] * wk
                if t_off >= 0:
                    acc_t += buf[t_off + k] * wk
        k0 += ws * UNROLL
    acc = warp_sum8(acc)
    if t_off >= 0:
        acc_t = warp_sum8(acc_t)
    return acc, acc_t


@wp.func
def block_layer(
    net: PackedMLP,
    li: int,
    buf: wp.array[float],
    x_off: int,
    t_off: int,
    y_off: int,
    s_off: int,
    ty_off: int,
    lane: int,
    lanes: int,
):
    """Layer ``li`` forward: ``y = act(x W^T + b)``, with ``s = act'`` when ``s_off >= 0`` and the
    tangent ``ty = (t W^T) act'`` when ``t_off >= 0``; ends with a block barrier."""
    n_in = net.dims[li]
    n_out = net.dims[li + 1]
    act = net.act
    if li == net.n_layers - 1:
        act = LINEAR
    wo = net.w_off[li]
    bo = net.b_off[li]
    ws, nw, wid, wl = _lane_geometry(lane, lanes)
    j0 = wid * ROWS
    while j0 < n_out:
        # lane u < ROWS finishes output j0 + u (one epilogue in the code, not ROWS); on the CPU
        # (one lane) the loop below takes every u
        bias = float(0.0)
        if wl < ROWS and j0 + wl < n_out:
            bias = net.b[bo + j0 + wl]  # loaded before the products: its latency hides behind theirs
        z, zt = rows_dot(net.w, wo, n_out, n_in, j0, buf, x_off, t_off, wl, ws)
        u = wl
        while u < ROWS:
            j = j0 + u
            if j < n_out:
                if u != wl:
                    bias = net.b[bo + j]
                zu = z[u] + bias
                buf[y_off + j] = activate(act, zu)
                if s_off >= 0 or t_off >= 0:
                    g = activate_grad(act, zu)
                    if s_off >= 0:
                        buf[s_off + j] = g
                    if t_off >= 0:
                        buf[ty_off + j] = zt[u] * g
            u += ws
        j0 += nw * ROWS
    block_sync()


@wp.func
def block_layer_reverse(
    net: PackedMLP,
    li: int,
    buf: wp.array[float],
    g_off: int,
    s_off: int,
    gx_off: int,
    lane: int,
    lanes: int,
):
    """Adjoint of layer ``li``: ``gx = (g W) * s`` (``s`` of the layer's input activation, none
    when ``s_off < 0``); ends with a block barrier."""
    n_in = net.dims[li]
    n_out = net.dims[li + 1]
    wo = net.w_off[li]
    ws, nw, wid, wl = _lane_geometry(lane, lanes)
    k0 = wid * ROWS
    while k0 < n_in:
        g, unused = rows_dot(net.wt, wo, n_in, n_out, k0, buf, g_off, -1, wl, ws)
        u = wl
        while u < ROWS:
            k = k0 + u
            if k < n_in:
                v = g[u]
                if s_off >= 0:
                    v *= buf[s_off + k]
                buf[gx_off + k] = v
            u += ws
        k0 += nw * ROWS
    block_sync()


@wp.struct
class BlockLayout:
    """Where a network's activations live in a block's scratch row (float offsets)."""

    x: int
    """Standardised input (and ``x + width`` its tangent)."""
    out: int
    """Output, then its tangent at ``out + width``."""
    h: int
    """Hidden activation of layer l at ``h + l * width``; act' at ``s + l * width``; tangent at
    ``t + l * width``."""
    s: int
    t: int
    g: int
    """Adjoint ping-pong: ``g`` and ``g + width``."""
    width: int
    """Widest layer (input, hidden or output)."""
    extra: int
    """:data:`EXTRA_FLOATS` floats free for the caller."""
    size: int
    """Floats of the whole row."""


EXTRA_FLOATS = 512


def block_layout(width: int, depth: int) -> tuple[BlockLayout, int]:
    """A :class:`BlockLayout` for layers up to ``width`` wide and ``depth`` hidden layers, and the
    scratch row length it needs."""
    lay = BlockLayout()
    lay.width = int(width)
    lay.x = 0
    lay.out = 2 * width
    lay.h = 4 * width
    lay.s = lay.h + depth * width
    lay.t = lay.s + depth * width
    lay.g = lay.t + depth * width
    lay.extra = lay.g + 2 * width
    n = lay.extra + EXTRA_FLOATS
    lay.size = n
    if n > SHARED_FLOATS:
        raise ValueError(f"a block scratch row of {n} floats exceeds the {SHARED_FLOATS} of shared memory "
                         f"(width {width}, depth {depth})")  # fmt: skip
    return lay, n


@wp.func
def block_mlp_forward(
    net: PackedMLP,
    lay: BlockLayout,
    buf: wp.array[float],
    hidden_only: int,
    tangent: int,
    lane: int,
    lanes: int,
):
    """The network on the input at ``lay.x`` (its tangent at ``lay.x + width`` when ``tangent``):
    hidden layers store activation and act' (and tangent), the output goes to ``lay.out`` (tangent
    ``lay.out + width``); ``hidden_only`` stops before the output layer."""
    w = lay.width
    x_off = lay.x
    t_off = -1
    if tangent != 0:
        t_off = lay.x + w
    n = net.n_layers - hidden_only
    for li in range(n):  # one call site for every layer: the unrolled layer code exists once
        y = lay.h + li * w
        s = lay.s + li * w
        ty = lay.t + li * w
        if li == net.n_layers - 1:
            y = lay.out
            s = -1
            ty = lay.out + w
        if tangent == 0:
            ty = -1
        block_layer(net, li, buf, x_off, t_off, y, s, ty, lane, lanes)
        x_off = y
        t_off = ty


@wp.func
def block_mlp_reverse(
    net: PackedMLP,
    lay: BlockLayout,
    buf: wp.array[float],
    seed_off: int,
    gx_off: int,
    lane: int,
    lanes: int,
):
    """Adjoint from the output seed at ``seed_off`` to the standardised input (at ``gx_off``),
    through the act' stored by :func:`block_mlp_forward`."""
    w = lay.width
    g_off = seed_off
    n = net.n_layers
    for i in range(n):  # one call site for every layer
        li = n - 1 - i
        out = gx_off
        s = -1
        if li > 0:
            out = lay.g + (li % 2) * w
            s = lay.s + (li - 1) * w
        block_layer_reverse(net, li, buf, g_off, s, out, lane, lanes)
        g_off = out
