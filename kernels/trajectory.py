"""Trajectory kernels of the planners: finite differences, actuator, reward/value inputs,
discounted returns with the root-force penalty, and the applied command.

Point layout: the trajectory points of all robots and samples form the rows of (P, ...) arrays
with ``P = H * B * S`` and row ``p = k * (B * S) + b * S + s`` (step-major, so one step of every
rollout is a contiguous block, as the forward rollout produces them).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import warp as wp

from . import dense_cublas
from .activations import ACTIVATION_IDS, activate
from .block_mlp import block_sync
from .cem import DISCARDED, GaussianDraw, draw_sample
from .lagrangian import NQ, NROOT, NU, InputStats, head_torque, inverse_head_kernel, store_inputs
from .mlp import DenseLayer, MLPWeights, dense_forward, on_cublas

PENALTIES = ("norm", "squared")
"""Root-force penalty per step: ``||tau[:6]||`` or ``||tau[:6]||^2``."""


@wp.func
def _sample_at(samples_in: wp.array4d[float], g: GaussianDraw, drawn: int, b: int, s: int, k: int, d: int) -> float:
    """``q_{k+1}`` of sample ``s``: read, or with ``drawn`` drawn here (:func:`~.cem.draw_sample`)."""
    if drawn != 0:
        return draw_sample(g, b, s, k, d)
    return samples_in[b, s, k, d]


@wp.kernel(enable_backward=False)
def inverse_points_kernel(
    samples_in: wp.array4d[float],
    g: GaussianDraw,
    drawn: int,
    q0_in: wp.array2d[float],
    qdot0_in: wp.array2d[float],
    dt: float,
    st: InputStats,
    z_mean_in: wp.array[float],
    z_std_in: wp.array[float],
    value_mean_in: wp.array[float],
    value_std_in: wp.array[float],
    # outputs
    samples_out: wp.array4d[float],
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
    qddot_out: wp.array2d[float],
    x_mass_out: wp.array2d(dtype=Any),
    t_mass_out: wp.array2d(dtype=Any),
    x_pot_out: wp.array2d(dtype=Any),
    x_force_out: wp.array2d(dtype=Any),
    x_z_out: wp.array2d(dtype=Any),
    x_value_out: wp.array2d(dtype=Any),
):
    """Operator F on sampled ``q_{1:H}`` with ``q_0`` and ``q_{-1} = q_0 - dt qdot_0``: points
    k = 0..H-1 get ``(q_k, (q_k - q_{k-1})/dt, (q_{k+1} - 2 q_k + q_{k-1})/dt^2)``, and with them
    the standardised inputs of the networks that read them: the Lagrangian networks'
    (:func:`~.lagrangian.store_inputs`) and the state columns ``z_k = [q_k, qdot_k]`` of the
    reward's (``x_z_out``, (P, 36)); the terminal state ``z_H = (q_H, (q_H - q_{H-1})/dt)``
    goes, standardised, to the value's input ``x_value_out`` (B*S, 36). One thread per (robot,
    sample, step, coordinate), so that neighbouring threads touch neighbouring floats. With
    ``drawn`` the samples are not read but drawn from ``g`` (each thread draws the three it
    needs) and written to ``samples_out``, which saves the sampling launch."""
    b, s, k, d = wp.tid()
    n_s = samples_in.shape[1]
    n_h = samples_in.shape[2]
    j = b * n_s + s
    p = k * (samples_in.shape[0] * n_s) + j
    inv_dt = 1.0 / dt
    q0 = q0_in[b, d]
    qk = q0
    qm = q0 - dt * qdot0_in[b, d]
    if k >= 1:
        qk = _sample_at(samples_in, g, drawn, b, s, k - 1, d)
        qm = q0
    if k >= 2:
        qm = _sample_at(samples_in, g, drawn, b, s, k - 2, d)
    qn = _sample_at(samples_in, g, drawn, b, s, k, d)
    if drawn != 0:
        samples_out[b, s, k, d] = qn
    vk = (qk - qm) * inv_dt
    if k == 0:
        vk = qdot0_in[b, d]
    q_out[p, d] = qk
    qdot_out[p, d] = vk
    qddot_out[p, d] = (qn - 2.0 * qk + qm) * inv_dt * inv_dt
    store_inputs(p, d, qk, vk, st, x_mass_out, t_mass_out, x_pot_out, x_force_out)
    x_z_out[p, d] = x_z_out.dtype((qk - z_mean_in[d]) / z_std_in[d])
    x_z_out[p, NQ + d] = x_z_out.dtype((vk - z_mean_in[NQ + d]) / z_std_in[NQ + d])
    if k == n_h - 1:
        vn = (qn - qk) * inv_dt
        x_value_out[j, d] = x_value_out.dtype((qn - value_mean_in[d]) / value_std_in[d])
        x_value_out[j, NQ + d] = x_value_out.dtype((vn - value_mean_in[NQ + d]) / value_std_in[NQ + d])


@wp.func
def actuator(a: float, q: float, qdot: float, q_default: float, kp: float, kd: float, scale: float, limit: float):
    """PD actuator: ``u = clip(Kp (q_default + scale a - q) - Kd qdot, +-limit)``."""
    u = kp * (q_default + scale * a - q) - kd * qdot
    return wp.clamp(u, -limit, limit)


@wp.kernel(enable_backward=False)
def sampled_actuator_kernel(
    samples_in: wp.array4d[float],
    step: int,
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    q_default_in: wp.array[float],
    limit_in: wp.array[float],
    kp: float,
    kd: float,
    scale: float,
    # outputs
    u_out: wp.array2d[float],
):
    """Torques of the sampled actions ``a_step`` of every rollout row ``j = b * S + s``."""
    j, i = wp.tid()
    n_s = samples_in.shape[1]
    b = j // n_s
    s = j - b * n_s
    a = samples_in[b, s, step, i]
    u_out[j, i] = actuator(a, q_in[j, NROOT + i], qdot_in[j, NROOT + i], q_default_in[i], kp, kd, scale, limit_in[i])


@wp.kernel(enable_backward=False)
def actuator_kernel(
    a_in: wp.array2d[float],
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    q_default_in: wp.array[float],
    limit_in: wp.array[float],
    kp: float,
    kd: float,
    scale: float,
    # outputs
    u_out: wp.array2d[float],
):
    j, i = wp.tid()
    u_out[j, i] = actuator(
        a_in[j, i], q_in[j, NROOT + i], qdot_in[j, NROOT + i], q_default_in[i], kp, kd, scale, limit_in[i]
    )


@wp.kernel(enable_backward=False)
def reward_inputs_kernel(
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    u_in: wp.array2d[float],
    u_offset: int,
    row_offset: int,
    mean_in: wp.array[float],
    std_in: wp.array[float],
    # outputs
    x_out: wp.array2d(dtype=Any),
    root_out: wp.array[float],
):
    """Standardised reward input ``cat([q, qdot, u])`` with ``u = u_in[:, u_offset:]`` into row
    ``p`` (float32 or float16 ``x_out``); ``root_out[row_offset + p] = ||u_in[p, :u_offset]||``
    (the root force when ``u_in`` is tau, zero otherwise). One thread per (row, coordinate)."""
    p, i = wp.tid()
    x_out[p, i] = x_out.dtype((q_in[p, i] - mean_in[i]) / std_in[i])
    x_out[p, NQ + i] = x_out.dtype((qdot_in[p, i] - mean_in[NQ + i]) / std_in[NQ + i])
    if i < NU:
        x_out[p, 2 * NQ + i] = x_out.dtype((u_in[p, u_offset + i] - mean_in[2 * NQ + i]) / std_in[2 * NQ + i])
    if i == 0:
        acc = wp.float32(0.0)
        for c in range(u_offset):
            acc += u_in[p, c] * u_in[p, c]
        root_out[row_offset + p] = wp.sqrt(acc)


@wp.kernel(enable_backward=False)
def state_inputs_kernel(
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    mean_in: wp.array[float],
    std_in: wp.array[float],
    # outputs
    x_out: wp.array2d(dtype=Any),
):
    """Standardised network input ``z = cat([q, qdot])`` (float32 or float16 ``x_out``)."""
    p, i = wp.tid()
    x_out[p, i] = x_out.dtype((q_in[p, i] - mean_in[i]) / std_in[i])
    x_out[p, NQ + i] = x_out.dtype((qdot_in[p, i] - mean_in[NQ + i]) / std_in[NQ + i])


@wp.kernel(enable_backward=False)
def returns_kernel(
    reward_in: wp.array2d[float],
    root_in: wp.array[float],
    value_in: wp.array2d[float],
    n_steps: int,
    gamma: float,
    root_weight: float,
    squared: int,
    root_limit: float,
    # outputs
    returns_out: wp.array2d[float],
):
    """``R = sum_k gamma^k r_k - lambda sum_k pen(||f_root,k||) + gamma^H V(z_H)``; trajectories
    with any ``||f_root,k|| > root_limit``, or whose return is not finite (a blown-up model, or
    a value past float16's range in half storage), get :data:`~pepc_warp.kernels.cem.DISCARDED`,
    so that they never become elites."""
    b, s = wp.tid()
    n_s = returns_out.shape[1]
    n_bs = returns_out.shape[0] * n_s
    j = b * n_s + s
    ret = wp.float32(0.0)
    pen = wp.float32(0.0)
    disc = wp.float32(1.0)
    worst = wp.float32(0.0)
    for k in range(n_steps):
        p = k * n_bs + j
        ret += disc * reward_in[p, 0]
        f = root_in[p]
        worst = wp.max(worst, f)
        if squared != 0:
            pen += f * f
        else:
            pen += f
        disc *= gamma
    ret += disc * value_in[j, 0] - root_weight * pen
    if worst > root_limit or not wp.isfinite(ret) or not wp.isfinite(worst):
        ret = DISCARDED
    returns_out[b, s] = ret


RETURN_THREADS = 256
"""Threads per trajectory of :func:`feature_returns` (CUDA; one on the CPU). At [256] features and
H = 16 each thread loads 16 reward features, all independent of one another."""


@wp.struct
class FeatureHead:
    """How :func:`feature_returns_kernel` reads a network's output off its last hidden features."""

    weight: wp.array2d[float]
    """The last (linear, one output) layer's weight, (1, W)."""
    bias: wp.array[float]
    """Its bias, (1,)."""
    hidden_bias: wp.array[float]
    """The last hidden layer's bias (W,), added to pending features (``act >= 0``)."""
    act: int
    """-1: the features are activations; else they are the last hidden layer's pending product
    (:func:`~.mlp.mlp_pending_features`), to which ``hidden_bias`` and this activation (an
    :data:`~.activations.ACTIVATION_IDS` value) are applied here."""


def feature_head(net: MLPWeights, pending: bool) -> FeatureHead:
    """:class:`FeatureHead` of ``net``, whose features are pending products or activations."""
    head = FeatureHead()
    head.weight, head.bias = net.layers[-1].weight, net.layers[-1].bias
    head.hidden_bias = net.layers[-2].bias if pending else head.bias
    head.act = ACTIVATION_IDS[net.activation] if pending else -1
    return head


@wp.func
def _feature(h_in: wp.array2d(dtype=Any), head: FeatureHead, row: int, c: int) -> float:
    """Column ``c`` of feature row ``row``, activated if pending (the head's weight not applied)."""
    x = float(h_in[row, c])
    if head.act >= 0:
        x = activate(head.act, x + head.hidden_bias[c])
    return x


@wp.kernel(enable_backward=False)
def feature_returns_kernel(
    reward_h_in: wp.array2d(dtype=Any),
    reward_head: FeatureHead,
    value_h_in: wp.array2d(dtype=Any),
    value_head: FeatureHead,
    tau_in: wp.array2d[float],
    n_steps: int,
    gamma: float,
    root_weight: float,
    squared: int,
    root_limit: float,
    # outputs
    returns_out: wp.array2d[float],
):
    """:func:`returns_kernel`'s return with the reward and value networks' last (linear, one
    output) layers applied here to their last hidden features, ``r_k = w . h_k + b`` (with
    pending features also the last hidden layer's bias and activation, :class:`FeatureHead`), and
    the root force ``||tau_k[:6]||`` taken from the torques: one block of :data:`RETURN_THREADS`
    threads per trajectory ``j = b * S + s``. The threads split the (step, column) products of all
    steps at once, so that each issues a few independent loads rather than a chain of one per
    step; then a block sum (and max of the root forces)."""
    j, t = wp.tid()
    n_t = wp.block_dim()
    n_s = returns_out.shape[1]
    n_bs = returns_out.shape[0] * n_s
    width_r = reward_h_in.shape[1]
    width_v = value_h_in.shape[1]
    ret = wp.float32(0.0)
    worst = wp.float32(0.0)
    # sum_k gamma^k w . h_k: each thread takes columns c and, where the width divides the block,
    # every (n_t / width)-th step of its one column, so the column's weight and bias load once and
    # gamma^k is a running product (no division or pow per term); four loads in flight
    c = t
    k0 = int(0)
    ks = int(1)
    if width_r <= n_t and n_t % width_r == 0:
        c = t % width_r
        k0 = t // width_r
        ks = n_t // width_r
    g1 = wp.pow(gamma, float(ks))
    g2 = g1 * g1
    g3 = g2 * g1
    g4 = g2 * g2
    while c < width_r:
        col = wp.float32(0.0)
        disc = wp.pow(gamma, float(k0))
        k = k0
        while k + 3 * ks < n_steps:
            h0 = _feature(reward_h_in, reward_head, k * n_bs + j, c)
            h1 = _feature(reward_h_in, reward_head, (k + ks) * n_bs + j, c)
            h2 = _feature(reward_h_in, reward_head, (k + 2 * ks) * n_bs + j, c)
            h3 = _feature(reward_h_in, reward_head, (k + 3 * ks) * n_bs + j, c)
            col += disc * ((h0 + g1 * h1) + (g2 * h2 + g3 * h3))
            disc *= g4
            k += 4 * ks
        while k < n_steps:
            col += disc * _feature(reward_h_in, reward_head, k * n_bs + j, c)
            disc *= g1
            k += ks
        ret += col * reward_head.weight[0, c]
        c += n_t
    k = t
    while k < n_steps:  # the steps' bias and root-force penalty
        p = k * n_bs + j
        f2 = wp.float32(0.0)
        for d in range(NROOT):
            f2 += tau_in[p, d] * tau_in[p, d]
        f = wp.sqrt(f2)
        worst = wp.max(worst, f)
        pen = f
        if squared != 0:
            pen = f2
        ret += wp.pow(gamma, float(k)) * reward_head.bias[0] - root_weight * pen
        k += n_t
    disc_h = wp.pow(gamma, float(n_steps))
    c = t
    while c < width_v:  # gamma^H V(z_H)
        ret += disc_h * _feature(value_h_in, value_head, j, c) * value_head.weight[0, c]
        c += n_t
    if t == 0:
        ret += disc_h * value_head.bias[0]
    total = wp.tile_sum(wp.tile(ret))
    top = wp.tile_max(wp.tile(worst))
    if t == 0:
        r = total[0]
        if top[0] > root_limit or not wp.isfinite(r):
            r = DISCARDED
        returns_out[j // n_s, j % n_s] = r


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


@wp.kernel(enable_backward=False)
def broadcast_state_kernel(
    q0_in: wp.array2d[float],
    qdot0_in: wp.array2d[float],
    n_samples: int,
    # outputs
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
):
    """Rollout rows ``j = b * S + s`` start from robot b's state."""
    j, i = wp.tid()
    b = j // n_samples
    q_out[j, i] = q0_in[b, i]
    qdot_out[j, i] = qdot0_in[b, i]


@wp.kernel(enable_backward=False)
def record_rollout_kernel(
    q_in: wp.array2d[float],
    a_in: wp.array2d[float],
    q_step: int,
    a_step: int,
    # outputs
    q_traj_out: wp.array3d[float],
    a_traj_out: wp.array3d[float],
):
    """Store a state at ``q_step`` and an action at ``a_step`` of the Dreamer rollout (a negative
    step stores nothing)."""
    b, i = wp.tid()
    if q_step >= 0:
        q_traj_out[b, q_step, i] = q_in[b, i]
    if a_step >= 0 and i < NU:
        a_traj_out[b, a_step, i] = a_in[b, i]


@wp.kernel(enable_backward=False)
def first_point_kernel(
    mu_in: wp.array3d[float],
    q0_in: wp.array2d[float],
    qdot0_in: wp.array2d[float],
    dt: float,
    # outputs
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
    qddot_out: wp.array2d[float],
):
    """Point k = 0 of the planned mean: ``(q_0, qdot_0, (q_1 - q_0 - dt qdot_0)/dt^2)``."""
    b, d = wp.tid()
    q0 = q0_in[b, d]
    v0 = qdot0_in[b, d]
    q_out[b, d] = q0
    qdot_out[b, d] = v0
    qddot_out[b, d] = (mu_in[b, 0, d] - q0 - dt * v0) / (dt * dt)


@wp.kernel(enable_backward=False)
def inverse_command_kernel(
    mu_in: wp.array3d[float],
    q0_in: wp.array2d[float],
    qdot0_in: wp.array2d[float],
    tau_in: wp.array2d[float],
    kp: float,
    kd: float,
    pd_inversion: int,
    # outputs
    target_out: wp.array2d[float],
    u_out: wp.array2d[float],
    root_out: wp.array2d[float],
):
    """Joint target of the first planned step: the planned angles ``q_1``, or the exact PD
    inversion of the planned torque, ``q + (u + Kd qdot) / Kp``."""
    b, i = wp.tid()
    u = tau_in[b, NROOT + i]
    u_out[b, i] = u
    if pd_inversion != 0:
        target_out[b, i] = q0_in[b, NROOT + i] + (u + kd * qdot0_in[b, NROOT + i]) / kp
    else:
        target_out[b, i] = mu_in[b, 0, NROOT + i]
    if i < NROOT:
        root_out[b, i] = tau_in[b, i]


@wp.kernel(enable_backward=False)
def forward_command_kernel(
    mu_in: wp.array3d[float],
    q0_in: wp.array2d[float],
    qdot0_in: wp.array2d[float],
    q_default_in: wp.array[float],
    limit_in: wp.array[float],
    kp: float,
    kd: float,
    scale: float,
    # outputs
    target_out: wp.array2d[float],
    u_out: wp.array2d[float],
):
    """Joint target ``q_default + scale a_0`` of the first planned action, and its torque."""
    b, i = wp.tid()
    a = mu_in[b, 0, i]
    target_out[b, i] = q_default_in[i] + scale * a
    u_out[b, i] = actuator(a, q0_in[b, NROOT + i], qdot0_in[b, NROOT + i], q_default_in[i], kp, kd, scale, limit_in[i])


@wp.kernel(enable_backward=False)
def split_state_kernel(
    z_in: wp.array2d[float],
    # outputs
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
):
    b, i = wp.tid()
    q_out[b, i] = z_in[b, i]
    qdot_out[b, i] = z_in[b, NQ + i]


# --------------------------------------------------------------------------------------------
# Typed launchers


@dataclasses.dataclass(frozen=True)
class PointInputs:
    """Where :func:`finite_differences` writes the networks' standardised inputs of the points
    (float32 or float16 arrays, as their first layers read them)."""

    stats: InputStats
    """The Lagrangian networks' standardisation (:func:`~.lagrangian.input_stats`)."""
    lagrangian: tuple[wp.array2d, wp.array2d, wp.array2d, wp.array2d]
    """``(x_mass, t_mass, x_pot, x_force)``, (P, 18 / 18 / 18 / 36), as
    :meth:`~.lagrangian.LagrangianWorkspace.point_inputs` hands them out."""
    reward: MLPWeights
    reward_z: wp.array2d
    """The reward's state input columns (P, 36) (the ``[:36]`` of its standardisation)."""
    value: MLPWeights
    value_x: wp.array2d
    """The value's input (B*S, 36), of the terminal states."""


def finite_differences(
    samples: wp.array4d[float],
    q0: wp.array2d[float],
    qdot0: wp.array2d[float],
    dt: float,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    qddot: wp.array2d[float],
    inputs: PointInputs,
    draw: GaussianDraw | None = None,
) -> None:
    """Operator F on samples (B, S, H, 18) from (q0, qdot0) (B, 18): points (H*B*S, 18) and the
    networks' inputs (:class:`PointInputs`), in one launch. With ``draw`` (a
    :func:`~.cem.gaussian_draw` of S samples of shape (B, H, 18)) the samples are drawn in the same
    launch and written to ``samples``: the values :func:`~.cem.sample` would draw (without
    advancing the seed)."""
    b, s, h, _ = samples.shape
    p = h * b * s
    shapes = {
        "q": (q, (p, NQ)),
        "qdot": (qdot, (p, NQ)),
        "qddot": (qddot, (p, NQ)),
        "reward_z": (inputs.reward_z, (p, 2 * NQ)),
        "value_x": (inputs.value_x, (b * s, 2 * NQ)),
    }
    for name, (a, shape) in shapes.items():
        if a.shape != shape:
            raise ValueError(f"finite_differences: {name} must have shape {shape}, got {a.shape}")
    if inputs.reward.in_dim < 2 * NQ or inputs.value.in_dim != 2 * NQ:
        raise ValueError("finite_differences: the reward's input must start with z = [q, qdot] and the value's be z")
    if draw is not None and (draw.mu.shape != (b, h, NQ) or draw.n_samples != s):
        raise ValueError(f"finite_differences: draw must be of {s} samples of shape {(b, h, NQ)}, got "
                         f"{draw.n_samples} of {draw.mu.shape}")  # fmt: skip
    wp.launch(
        inverse_points_kernel,
        dim=(b, s, h, NQ),
        inputs=[samples, GaussianDraw() if draw is None else draw, int(draw is not None), q0, qdot0, float(dt)]
        + [inputs.stats, inputs.reward.in_mean, inputs.reward.in_std, inputs.value.in_mean, inputs.value.in_std],
        outputs=[samples, q, qdot, qddot, *inputs.lagrangian, inputs.reward_z, inputs.value_x],
        device=samples.device,
    )


def actuator_torques(
    a: wp.array2d[float],
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    q_default: wp.array[float],
    limit: wp.array[float],
    kp: float,
    kd: float,
    scale: float,
    u: wp.array2d[float],
) -> None:
    """PD actuator torques u (N, 12) of actions a (N, 12) in states (q, qdot) (N, 18)."""
    wp.launch(actuator_kernel, dim=(a.shape[0], NU),
              inputs=[a, q, qdot, q_default, limit, float(kp), float(kd), float(scale)], outputs=[u],
              device=a.device)  # fmt: skip


def sampled_actuator_torques(
    samples: wp.array4d[float],
    step: int,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    q_default: wp.array[float],
    limit: wp.array[float],
    kp: float,
    kd: float,
    scale: float,
    u: wp.array2d[float],
) -> None:
    """PD torques (B*S, 12) of the sampled actions ``samples[:, :, step]`` (samples (B, S, H, 12))."""
    wp.launch(sampled_actuator_kernel, dim=(q.shape[0], NU),
              inputs=[samples, int(step), q, qdot, q_default, limit, float(kp), float(kd), float(scale)],
              outputs=[u], device=q.device)  # fmt: skip


def reward_inputs(
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    u: wp.array2d[float],
    u_offset: int,
    row_offset: int,
    mean: wp.array[float],
    std: wp.array[float],
    x: wp.array2d[float],
    root: wp.array[float],
) -> None:
    """Standardised reward-network inputs (P, 48) and root-force norms (into ``root[row_offset:]``)."""
    wp.launch(reward_inputs_kernel, dim=(q.shape[0], NQ),
              inputs=[q, qdot, u, int(u_offset), int(row_offset), mean, std], outputs=[x, root],
              device=q.device)  # fmt: skip


def state_inputs(
    q: wp.array2d[float], qdot: wp.array2d[float], mean: wp.array[float], std: wp.array[float], x: wp.array2d[float]
) -> None:
    """Standardised network inputs (N, 36) of states (q, qdot) (N, 18)."""
    wp.launch(state_inputs_kernel, dim=(q.shape[0], NQ), inputs=[q, qdot, mean, std], outputs=[x], device=q.device)


def discounted_returns(
    reward: wp.array2d[float],
    root: wp.array[float],
    value: wp.array2d[float],
    horizon: int,
    gamma: float,
    root_weight: float,
    squared: bool,
    root_limit: float,
    returns: wp.array2d[float],
) -> None:
    """Returns (B, S) from step-major rewards (H*B*S, 1), root norms (H*B*S,), values (B*S, 1)."""
    wp.launch(returns_kernel, dim=returns.shape,
              inputs=[reward, root, value, int(horizon), float(gamma), float(root_weight), int(squared),
                      float(root_limit)],
              outputs=[returns], device=returns.device)  # fmt: skip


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
    ws = w[:, :n_state].astype(np.float32)
    bias4 = np.zeros(4 * cols, dtype=np.float32)
    bias4[:width] = layer.bias.numpy()
    state = DenseLayer()
    state.weight = wp.array(np.ascontiguousarray(ws), dtype=float, device=dev)
    state.weight_t = wp.array(np.ascontiguousarray(ws.T), dtype=float, device=dev)
    state.bias = layer.bias
    state.weight_h = wp.array(np.ascontiguousarray(ws).astype(np.float16), dtype=wp.float16, device=dev)
    state.weight_t_h = wp.array(np.ascontiguousarray(ws.T).astype(np.float16), dtype=wp.float16, device=dev)
    return SplitInputLayer(
        state=state,
        w_u=wp.array(w_u.reshape(NU, cols, 4).astype(np.float32), dtype=wp.vec4, device=dev),
        shift=wp.array(shift.reshape(cols, 4).astype(np.float32), dtype=wp.vec4, device=dev),
        width=width,
        activation=net.activation,
        bias4=wp.array(bias4.reshape(cols, 4), dtype=wp.vec4, device=dev),
        zero4=wp.zeros(cols, dtype=wp.vec4, device=dev),
    )


def torque_layer(layer: SplitInputLayer, pre: wp.array2d[float], tau: wp.array2d[float], y: wp.array2d) -> None:
    """``y = act(pre + W_u u_std)`` (P, out) from ``pre`` = the state part with its bias (P, out),
    a view of a zero-padded (P, 4 ceil(out / 4)) float32 buffer (:func:`torque_layer_pre`), and
    the torques ``tau`` (P, 18); ``y`` float32 or float16."""
    pre4 = _pre_vec4(layer, pre, tau, y, "torque_layer")
    wp.launch(torque_layer_kernel, dim=pre4.shape,
              inputs=[pre4, tau, layer.w_u, layer.shift, ACTIVATION_IDS[layer.activation], layer.width],
              outputs=[y], device=y.device)  # fmt: skip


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


def torque_layer_state(
    layer: SplitInputLayer, z: wp.array2d, pre: wp.array2d[float] | None, precision: str, backend: str, temps=None
) -> tuple[wp.array2d, bool]:
    """The state part of ``layer`` over the states ``z`` (P, 36), for :func:`head_torque_layer`:
    where the product runs on cuBLAS, its bare product (the GEMM's buffer, half with ``float16``;
    :func:`~.dense_cublas.forward_product`), so that no elementwise launch adds the bias; else
    ``pre = z W_z^T + b`` into ``pre`` (:func:`torque_layer_pre`). Returns ``(state part,
    product)``."""
    if on_cublas(z.shape[0], backend):
        return dense_cublas.forward_product(layer.state, z, precision, temps=temps), True
    if pre is None:
        raise ValueError("torque_layer_state: off cuBLAS the state part needs a torque_layer_pre buffer")
    dense_forward(layer.state, (z.shape[1], layer.width), "linear", z, pre, precision=precision, backend=backend,
                  temps=temps)  # fmt: skip
    return pre, False


def torque_layer_pre(layer: SplitInputLayer, rows: int, device) -> wp.array2d[float]:
    """A zero float32 buffer for the state part of ``layer`` over ``rows`` points, its columns
    padded to whole vec4 (what :func:`torque_layer` reads), returned as the (rows, out) view the
    product writes."""
    base = wp.zeros((rows, 4 * layer.w_u.shape[1]), dtype=float, device=device)
    view = base[:, : layer.width]
    view._pre_base = base
    return view


def feature_returns(
    reward_h: wp.array2d,
    reward: MLPWeights,
    value_h: wp.array2d,
    value: MLPWeights,
    tau: wp.array2d[float],
    horizon: int,
    gamma: float,
    root_weight: float,
    squared: bool,
    root_limit: float,
    returns: wp.array2d[float],
    reward_pending: bool = False,
    value_pending: bool = False,
) -> None:
    """Returns (B, S) from the reward's last hidden features (H*B*S, W_r) (step-major), the
    value's of the terminal states (B*S, W_v) and the torques (H*B*S, 18), whose first 6 are the
    root force; the two networks' last layers are applied here (:func:`feature_returns_kernel`).
    The features are activations (:func:`~.mlp.mlp_features`), or with ``reward_pending`` /
    ``value_pending`` the last hidden layer's product without its bias and activation
    (:func:`~.mlp.mlp_pending_features`), which are applied here too."""
    n_bs = returns.shape[0] * returns.shape[1]
    for name, net, h, rows in (("reward", reward, reward_h, horizon * n_bs), ("value", value, value_h, n_bs)):
        if net.out_dim != 1 or h.shape != (rows, net.dims[-2]):
            raise ValueError(f"feature_returns: the {name} network must end in one output and its features be "
                             f"({rows}, {net.dims[-2]}); got out_dim {net.out_dim}, features {h.shape}")  # fmt: skip
    for name, net, pending in (("reward", reward, reward_pending), ("value", value, value_pending)):
        if pending and len(net.layers) < 2:
            raise ValueError(f"feature_returns: pending {name} features need a hidden layer, got dims {net.dims}")
    if tau.shape != (horizon * n_bs, NQ):
        raise ValueError(f"feature_returns: tau must be ({horizon * n_bs}, {NQ}), got {tau.shape}")
    wp.launch_tiled(
        feature_returns_kernel,
        dim=(n_bs,),
        inputs=[reward_h, feature_head(reward, reward_pending), value_h, feature_head(value, value_pending), tau]
        + [int(horizon), float(gamma), float(root_weight), int(squared), float(root_limit)],
        outputs=[returns],
        block_dim=RETURN_THREADS,
        device=returns.device,
    )


def broadcast_state(
    q0: wp.array2d[float], qdot0: wp.array2d[float], samples: int, q: wp.array2d[float], qdot: wp.array2d[float]
) -> None:
    """Rollout start states (B*S, 18) from the robots' states (B, 18)."""
    wp.launch(broadcast_state_kernel, dim=(q.shape[0], NQ), inputs=[q0, qdot0, int(samples)], outputs=[q, qdot],
              device=q.device)  # fmt: skip


def record_rollout(
    q: wp.array2d[float],
    a: wp.array2d[float],
    q_step: int,
    a_step: int,
    q_traj: wp.array3d[float],
    a_traj: wp.array3d[float],
) -> None:
    """``q_traj[:, q_step] = q`` (B, 18) and ``a_traj[:, a_step] = a`` (B, 12); a negative step
    skips that one. Steps past the horizon are an error."""
    h = q_traj.shape[1]
    if q_step >= h or a_step >= a_traj.shape[1]:
        raise ValueError(f"rollout steps ({q_step}, {a_step}) out of range for horizon {h}")
    wp.launch(record_rollout_kernel, dim=(q.shape[0], NQ), inputs=[q, a, int(q_step), int(a_step)],
              outputs=[q_traj, a_traj], device=q.device)  # fmt: skip


def first_point(
    mu: wp.array3d[float],
    q0: wp.array2d[float],
    qdot0: wp.array2d[float],
    dt: float,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    qddot: wp.array2d[float],
) -> None:
    """Point k = 0 (B, 18) of the planned joint-space mean mu (B, H, 18)."""
    wp.launch(first_point_kernel, dim=(q0.shape[0], NQ), inputs=[mu, q0, qdot0, float(dt)],
              outputs=[q, qdot, qddot], device=q0.device)  # fmt: skip


def inverse_command(
    mu: wp.array3d[float],
    q0: wp.array2d[float],
    qdot0: wp.array2d[float],
    tau: wp.array2d[float],
    kp: float,
    kd: float,
    pd_inversion: bool,
    target: wp.array2d[float],
    u: wp.array2d[float],
    root: wp.array2d[float],
) -> None:
    """Joint targets, torques (B, 12) and root forces (B, 6) of the first planned step."""
    wp.launch(inverse_command_kernel, dim=(q0.shape[0], NU),
              inputs=[mu, q0, qdot0, tau, float(kp), float(kd), int(pd_inversion)], outputs=[target, u, root],
              device=q0.device)  # fmt: skip


def forward_command(
    mu: wp.array3d[float],
    q0: wp.array2d[float],
    qdot0: wp.array2d[float],
    q_default: wp.array[float],
    limit: wp.array[float],
    kp: float,
    kd: float,
    scale: float,
    target: wp.array2d[float],
    u: wp.array2d[float],
) -> None:
    """Joint targets and torques (B, 12) of the first planned action of mu (B, H, 12)."""
    wp.launch(forward_command_kernel, dim=(q0.shape[0], NU),
              inputs=[mu, q0, qdot0, q_default, limit, float(kp), float(kd), float(scale)], outputs=[target, u],
              device=q0.device)  # fmt: skip


def split_state(z: wp.array2d[float], q: wp.array2d[float], qdot: wp.array2d[float]) -> None:
    """``(q, qdot) = (z[:, :18], z[:, 18:])``."""
    wp.launch(split_state_kernel, dim=(z.shape[0], NQ), inputs=[z], outputs=[q, qdot], device=z.device)
