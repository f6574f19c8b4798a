"""The reward network's first layer split by its inputs (:class:`SplitInputLayer`): the states'
part as a dense product beside the inverse dynamics, the joint torques' part added after them
(:func:`torque_layer`), or fused with the inverse dynamics' last launch (:func:`head_torque_layer`).
Each kernel beside its launcher; points are the rows of (P, ...) arrays as in :mod:`.trajectory`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import warp as wp

from . import dense_cublas
from .activations import ACTIVATION_IDS, activate
from .block_mlp import block_sync
from .lagrangian import NQ, NROOT, NU, InputStats, head_torque, inverse_head_kernel
from .mlp import DenseLayer, MLPWeights, dense_forward, dense_layer, on_cublas


@dataclasses.dataclass(frozen=True)
class SplitInputLayer:
    """A network's first layer ``act(W [z; u_std] + b)`` over the states ``z`` (36) and the
    standardised joint torques ``u_std = (u - mean) / std`` (12), split by its input columns: the
    ``state`` part (a product with the bias, :func:`~.mlp.dense_forward`) runs as soon as ``z`` is
    known, beside the inverse dynamics; :func:`torque_layer` adds the torques' part afterwards,
    with their standardisation folded in: ``W_u u_std = (W_u / std) u - W_u (mean / std)``."""

    state: DenseLayer
    """The layer on ``z`` alone (weight columns ``[:36]``, the bias)."""
    w_u: wp.array2d
    """``W_u / std``, transposed, in vec4 columns (12, ceil(out / 4)), zero past ``out``."""
    shift: wp.array
    """``-W_u (mean / std)``, (ceil(out / 4),) vec4."""
    width: int
    """Outputs of the layer."""
    activation: str
    bias4: wp.array
    """The state part's bias in vec4 columns, zero past ``out`` (for a bare product)."""
    zero4: wp.array
    """Zeros of ``bias4``'s shape (for a state part that holds its bias)."""


def split_input_layer(net: MLPWeights, n_state: int = 2 * NQ) -> SplitInputLayer:
    """:class:`SplitInputLayer` of ``net``'s first layer, whose inputs are ``n_state`` state
    columns then :data:`~.lagrangian.NU` torques (the reward network: 36 + 12)."""
    if net.in_dim != n_state + NU or len(net.layers) < 2:
        raise ValueError(f"split_input_layer needs {n_state} + {NU} inputs and a hidden layer, got dims {net.dims}")
    layer, dev = net.layers[0], net.in_mean.device
    w = layer.weight.numpy().astype(np.float64)  # (out, in)
    mean, std = net.in_mean.numpy()[n_state:].astype(np.float64), net.in_std.numpy()[n_state:].astype(np.float64)
    width = w.shape[0]
    cols = -(-width // 4)
    w_u = np.zeros((NU, 4 * cols))
    w_u[:, :width] = (w[:, n_state:] / std).T
    shift = np.zeros(4 * cols)
    shift[:width] = -(w[:, n_state:] @ (mean / std))
    bias4 = np.zeros(4 * cols, dtype=np.float32)
    bias4[:width] = layer.bias.numpy()
    return SplitInputLayer(
        state=dense_layer(w[:, :n_state], layer.bias, dev),
        w_u=wp.array(w_u.reshape(NU, cols, 4).astype(np.float32), dtype=wp.vec4, device=dev),
        shift=wp.array(shift.reshape(cols, 4).astype(np.float32), dtype=wp.vec4, device=dev),
        width=width,
        activation=net.activation,
        bias4=wp.array(bias4.reshape(cols, 4), dtype=wp.vec4, device=dev),
        zero4=wp.zeros(cols, dtype=wp.vec4, device=dev),
    )


def torque_layer_pre(layer: SplitInputLayer, rows: int, device) -> wp.array2d[float]:
    """A zero float32 buffer for the state part of ``layer`` over ``rows`` points, its columns
    padded to whole vec4 (what :func:`torque_layer` reads), returned as the (rows, out) view the
    product writes."""
    base = wp.zeros((rows, 4 * layer.w_u.shape[1]), dtype=float, device=device)
    view = base[:, : layer.width]
    view._pre_base = base
    return view


def torque_layer_state(
    layer: SplitInputLayer, z: wp.array2d, pre: wp.array2d[float] | None, *, precision: str = "tf32", temps=None
) -> tuple[wp.array2d, bool]:
    """The state part of ``layer`` over the states ``z`` (P, 36), for :func:`head_torque_layer`:
    where the product runs on cuBLAS, its bare product (the GEMM's buffer, half with ``float16``;
    :func:`~.dense_cublas.forward_product`), so that no elementwise launch adds the bias; else
    ``pre = z W_z^T + b`` into ``pre`` (:func:`torque_layer_pre`). Returns ``(state part,
    product)``."""
    if on_cublas(z.shape[0]):
        return dense_cublas.forward_product(layer.state, z, precision, temps=temps), True
    if pre is None:
        raise ValueError("torque_layer_state: off cuBLAS the state part needs a torque_layer_pre buffer")
    dense_forward(layer.state, (z.shape[1], layer.width), "linear", z, pre, precision=precision, temps=temps)
    return pre, False


@wp.kernel(enable_backward=False)
def torque_layer_kernel(
    pre_in: wp.array2d[wp.vec4],
    tau_in: wp.array2d[float],
    w_u_in: wp.array2d[wp.vec4],
    shift_in: wp.array[wp.vec4],
    act: int,
    width: int,
    # outputs
    y_out: wp.array2d(dtype=Any),
):
    """The rest of a :class:`SplitInputLayer`: ``y = act(pre + W_u' u + shift)`` with the joint
    torques ``u = tau[:, 6:]``, four outputs per thread (``pre``, ``W_u'`` and ``shift`` in
    zero-padded vec4 columns; outputs past ``width`` are not written)."""
    p, c = wp.tid()
    acc = pre_in[p, c] + shift_in[c]
    for j in range(NU):
        acc += w_u_in[j, c] * tau_in[p, NROOT + j]
    o = 4 * c
    for e in range(4):
        if o + e < width:
            y_out[p, o + e] = y_out.dtype(activate(act, acc[e]))


def _pre_vec4(layer: SplitInputLayer, pre: wp.array2d[float], tau: wp.array2d[float], y: wp.array2d, who: str):
    """``pre`` as the vec4 array of its zero-padded base, after checking the shapes."""
    rows, cols = pre.shape[0], layer.w_u.shape[1]
    base = getattr(pre, "_pre_base", None)
    if base is None or base.shape != (rows, 4 * cols) or y.shape != (rows, layer.width) or tau.shape != (rows, NQ):
        raise ValueError(f"{who}: pre must be a torque_layer_pre view of ({rows}, {layer.width}), y the same "
                         f"shape, tau ({rows}, {NQ}); got pre {pre.shape}, y {y.shape}, tau {tau.shape}")  # fmt: skip
    pre4 = wp.array(ptr=base.ptr, dtype=wp.vec4, shape=(rows, cols), device=base.device, copy=False)
    pre4._ref = base
    return pre4


def torque_layer(layer: SplitInputLayer, pre: wp.array2d[float], tau: wp.array2d[float], y: wp.array2d) -> None:
    """``y = act(pre + W_u u_std)`` (P, out) from ``pre`` = the state part with its bias (P, out),
    a view of a zero-padded (P, 4 ceil(out / 4)) float32 buffer (:func:`torque_layer_pre`), and
    the torques ``tau`` (P, 18); ``y`` float32 or float16."""
    pre4 = _pre_vec4(layer, pre, tau, y, "torque_layer")
    wp.launch(torque_layer_kernel, dim=pre4.shape,
              inputs=[pre4, tau, layer.w_u, layer.shift, ACTIVATION_IDS[layer.activation], layer.width],
              outputs=[y], device=y.device)  # fmt: skip


@wp.struct
class TorqueLayer:
    """What :func:`head_torque_layer_kernel` needs of a :class:`SplitInputLayer` and its state part."""

    pre_bias: wp.array[wp.vec4]
    """Added to the state part: its bias where that is a bare product (:func:`torque_layer_state`),
    else zeros (ceil(out / 4),)."""
    w_u: wp.array2d[wp.vec4]
    """:attr:`SplitInputLayer.w_u`."""
    shift: wp.array[wp.vec4]
    """:attr:`SplitInputLayer.shift`."""
    act: int
    """Activation id (:data:`~.activations.ACTIVATION_IDS`)."""
    width: int
    """Outputs of the layer."""


TORQUE_THREADS = 64
"""Threads per block of :func:`head_torque_layer` on CUDA (one on the CPU): they compute the block's
points' torques into shared memory, then each takes vec4 columns of the layer (64 at width 256)."""


TORQUE_POINTS = 4
"""Points per block of :func:`head_torque_layer` from :data:`TORQUE_POINTS_FROM` points on: each
thread loads its column's 12 torque weights once for all of them rather than once per point (L1
traffic over a large batch; not yet timed on a GPU)."""


TORQUE_POINTS_FROM = 1 << 16
"""Points from which :func:`head_torque_layer` blocks take :data:`TORQUE_POINTS` points; below it (B = 1:
8480 at H = 16) a block per point, so that every point's loads are in flight at once."""


TORQUE_MAX_POINTS = 8
"""Most points per block (the block's shared torques, ``8 * 18`` floats)."""


_TORQUE_ROWS = """
#if defined(__CUDA_ARCH__)
__shared__ float u[8 * 18];
return wp::array_t<float>(u, 8 * 18);
#else
return wp::array_t<float>(tau.data + (size_t)p * tau.shape[1], (int)(tau.shape[0] - p) * 18);
#endif
"""


_WU = wp.types.matrix(shape=(NU, 4), dtype=wp.float32)
"""A column's torque weights, row ``j`` the vec4 of joint torque ``j`` (kept in registers)."""


@wp.func_native(_TORQUE_ROWS)
def _torque_rows(tau: wp.array2d[float], p: int) -> wp.array[float]:
    """The block's torques of points ``p, p + 1, ...`` (18 each, point after point): shared memory
    on CUDA, rows ``p:`` of ``tau`` (which the kernel writes anyway; contiguous) on the CPU, where
    the block is one thread."""
    ...


@wp.func
def _state_part(pre_in: wp.array2d(dtype=Any), layer: TorqueLayer, p: int, c: int) -> wp.vec4:
    """vec4 column ``c`` of point ``p``'s state part plus ``layer.pre_bias`` and the shift (zero
    past the layer's width)."""
    o = 4 * c
    z = wp.vec4(0.0)
    for e in range(4):
        if o + e < layer.width:
            z[e] = float(pre_in[p, o + e])
    return (z + layer.pre_bias[c]) + layer.shift[c]


@wp.func
def _store_column(y_out: wp.array2d(dtype=Any), layer: TorqueLayer, p: int, c: int, acc: wp.vec4):
    """``act(acc)`` into vec4 column ``c`` of point ``p`` (not past the layer's width)."""
    o = 4 * c
    for e in range(4):
        if o + e < layer.width:
            y_out[p, o + e] = y_out.dtype(activate(layer.act, acc[e]))


@wp.kernel(enable_backward=False)
def head_torque_layer_kernel(
    o_in: wp.array2d[float],
    qddot_in: wp.array2d[float],
    mq_in: wp.array2d[float],
    mdv_in: wp.array2d[float],
    gk_in: wp.array2d(dtype=Any),
    gk_scale_in: wp.array[float],
    gv_in: wp.array2d(dtype=Any),
    h_in: wp.array2d[float],
    st: InputStats,
    full: int,
    eps: float,
    pre_in: wp.array2d(dtype=Any),
    layer: TorqueLayer,
    # outputs
    tau_out: wp.array2d[float],
    y_out: wp.array2d(dtype=Any),
):
    """:func:`~.lagrangian.inverse_head_kernel` and :func:`torque_layer_kernel` in one launch, a
    block of :data:`TORQUE_THREADS` per point: its threads compute the point's 18 torques
    (:func:`~.lagrangian.head_torque`) into shared memory and ``tau_out``, then, after a block
    barrier, the layer's vec4 columns from the joint torques there and the state part ``pre_in``
    (P, out; float32 or half) plus ``layer.pre_bias``. Each column's torque weights load as it
    goes (few registers: the most blocks resident where points are few)."""
    p, t = wp.tid()
    n_t = wp.block_dim()
    u = _torque_rows(tau_out, p)
    i = t
    while i < NQ:
        v = head_torque(o_in, qddot_in, mq_in, mdv_in, gk_in, gk_scale_in, gv_in, h_in, st, full, eps, p, i)
        u[i] = v
        tau_out[p, i] = v
        i += n_t
    block_sync()
    c = t
    while c < layer.w_u.shape[1]:
        acc = _state_part(pre_in, layer, p, c)
        for j in range(NU):
            acc += layer.w_u[j, c] * u[NROOT + j]
        _store_column(y_out, layer, p, c, acc)
        c += n_t
    block_sync()  # the torques are read: safe to rewrite (where a block strides over points)


@wp.kernel(enable_backward=False)
def head_torque_points_kernel(
    o_in: wp.array2d[float],
    qddot_in: wp.array2d[float],
    mq_in: wp.array2d[float],
    mdv_in: wp.array2d[float],
    gk_in: wp.array2d(dtype=Any),
    gk_scale_in: wp.array[float],
    gv_in: wp.array2d(dtype=Any),
    h_in: wp.array2d[float],
    st: InputStats,
    full: int,
    eps: float,
    pre_in: wp.array2d(dtype=Any),
    layer: TorqueLayer,
    points: int,
    # outputs
    tau_out: wp.array2d[float],
    y_out: wp.array2d(dtype=Any),
):
    """:func:`head_torque_layer_kernel` with a block per ``points`` points: its threads compute
    those points' torques into shared memory, then each thread loads the torque weights of a vec4
    column into registers once and computes that column of every point of the block."""
    blk, t = wp.tid()
    n_t = wp.block_dim()
    p0 = blk * points
    here = wp.min(points, tau_out.shape[0] - p0)
    u = _torque_rows(tau_out, p0)
    i = t
    while i < here * NQ:
        q = i // NQ
        r = i - q * NQ
        v = head_torque(o_in, qddot_in, mq_in, mdv_in, gk_in, gk_scale_in, gv_in, h_in, st, full, eps, p0 + q, r)
        u[i] = v
        tau_out[p0 + q, r] = v
        i += n_t
    block_sync()
    c = t
    while c < layer.w_u.shape[1]:
        w = _WU()
        for j in range(NU):
            w[j] = layer.w_u[j, c]
        for q in range(here):
            acc = _state_part(pre_in, layer, p0 + q, c)
            for j in range(NU):
                acc += w[j] * u[q * NQ + NROOT + j]
            _store_column(y_out, layer, p0 + q, c, acc)
        c += n_t
    block_sync()  # the torques are read: safe to rewrite (where a block strides over blocks of points)


def torque_points(rows: int) -> int:
    """Points per block of :func:`head_torque_layer` over ``rows`` points (:data:`TORQUE_POINTS_FROM`)."""
    return TORQUE_POINTS if rows >= TORQUE_POINTS_FROM else 1


def head_torque_layer(
    layer: SplitInputLayer,
    pre: wp.array2d,
    terms: list,
    tau: wp.array2d[float],
    y: wp.array2d,
    points: int | None = None,
    product: bool = False,
) -> None:
    """The inverse dynamics' last launch and :func:`torque_layer` in one: from ``terms`` (the
    inverse dynamics' terms, :func:`~.lagrangian.inverse_terms`) writes the torques ``tau``
    (P, 18) and ``y = act(pre + W_u u_std)`` (P, out) (:func:`head_torque_layer_kernel`, a block per
    point, or :func:`head_torque_points_kernel`, a block per ``points`` points, 2 to
    :data:`TORQUE_MAX_POINTS`; default :func:`torque_points`). ``pre`` is
    the state part with its bias (:func:`torque_layer_pre`, float32) or, with ``product``, its bare
    product (float32 or half) to which the bias is added here (:func:`torque_layer_state`)."""
    if points is None:
        points = torque_points(tau.shape[0])
    if not 1 <= points <= TORQUE_MAX_POINTS:
        raise ValueError(f"head_torque_layer: points per block must be 1..{TORQUE_MAX_POINTS}, got {points}")
    if len(terms) != len(inverse_head_kernel.adj.args) - 1:
        raise ValueError(f"head_torque_layer: terms must be the {len(inverse_head_kernel.adj.args) - 1} inputs of "
                         f"inverse_terms, got {len(terms)}")  # fmt: skip
    if not tau.is_contiguous:
        raise ValueError("head_torque_layer: tau must be contiguous (the CPU keeps each point's torques in its row)")
    rows = tau.shape[0]
    if product:
        if pre.shape != (rows, layer.width) or pre.dtype not in (wp.float32, wp.float16):
            raise ValueError(f"head_torque_layer: the state product must be float32 or half ({rows}, {layer.width}), "
                             f"got {pre.dtype.__name__} {pre.shape}")  # fmt: skip
        if y.shape != (rows, layer.width) or tau.shape != (rows, NQ):
            raise ValueError(f"head_torque_layer: y must be ({rows}, {layer.width}), tau ({rows}, {NQ}); "
                             f"got y {y.shape}, tau {tau.shape}")  # fmt: skip
    else:
        _pre_vec4(layer, pre, tau, y, "head_torque_layer")  # the shape checks
    tl = TorqueLayer()
    tl.pre_bias = layer.bias4 if product else layer.zero4
    tl.w_u, tl.shift = layer.w_u, layer.shift
    tl.act, tl.width = ACTIVATION_IDS[layer.activation], layer.width
    if points == 1:
        wp.launch_tiled(head_torque_layer_kernel, dim=(rows,), inputs=[*terms, pre, tl], outputs=[tau, y],
                        block_dim=TORQUE_THREADS, device=y.device)  # fmt: skip
        return
    blocks = (rows + points - 1) // points
    wp.launch_tiled(head_torque_points_kernel, dim=(blocks,), inputs=[*terms, pre, tl, int(points)], outputs=[tau, y],
                    block_dim=TORQUE_THREADS, device=y.device)  # fmt: skip
