"""The input layers of the Lagrangian networks, fused with their input standardisation.

The mass, potential and force networks read the state ``(q, qdot)`` (18 + 18 values) and start
with a narrow layer (18 or 36 inputs, 256 outputs). As a GEMM it would first need the
standardised inputs written to memory, then write its product for an epilogue to read back; for
K = 18 that is mostly traffic and three launches (standardisation, product, epilogue) on the
critical path. Here one thread per (point, output) standardises the point's inputs on the fly,
sums the K products in float32 and applies bias and activation, writing only the layer's outputs:

- :func:`input_forward`: ``y = act(W x + b)`` (and ``s = act'``) with
  ``x = ([q, qdot][:in] - mean) / std``;
- :func:`input_dual`: also the tangent along ``qdot``, ``t = (W (qdot / std)) * s``: the mass
  network's forward-mode pass (its input is ``q`` only).

Neighbouring threads own neighbouring outputs of one point, so they read neighbouring entries of
``W^T`` (coalesced) and the same inputs (broadcast). Outputs may be float32 or float16 (the
hidden storage of float16 layers, :func:`~.mlp.hidden_dtype`); the arithmetic is float32 either
way (this layer's product is exact float32 at every precision).
"""

from __future__ import annotations

from typing import Any

import warp as wp

from .activations import ACTIVATION_IDS, activate, activate_grad_from

NQ = 18
"""Generalised coordinates: ``q`` and ``qdot`` are (P, 18)."""


@wp.kernel(enable_backward=False)
def input_forward_kernel(
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    mean_in: wp.array[float],
    std_in: wp.array[float],
    weight_t_in: wp.array2d[float],
    bias_in: wp.array[float],
    act: int,
    store_grad: int,
    # outputs
    y_out: wp.array2d(dtype=Any),
    s_out: wp.array2d(dtype=Any),
):
    """``y = act(W x + b)``, ``x = ([q, qdot] - mean) / std`` over the layer's first ``in``
    inputs (18: q; 36: q then qdot), one thread per (point, output)."""
    p, j = wp.tid()
    z = bias_in[j]
    for k in range(weight_t_in.shape[0]):
        v = wp.float32(0.0)
        if k < NQ:
            v = q_in[p, k]
        else:
            v = qdot_in[p, k - NQ]
        z += weight_t_in[k, j] * ((v - mean_in[k]) / std_in[k])
    y = activate(act, z)
    y_out[p, j] = y_out.dtype(y)
    if store_grad != 0:
        s_out[p, j] = s_out.dtype(activate_grad_from(act, z, y))


@wp.kernel(enable_backward=False)
def input_dual_kernel(
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    mean_in: wp.array[float],
    std_in: wp.array[float],
    weight_t_in: wp.array2d[float],
    bias_in: wp.array[float],
    act: int,
    # outputs
    y_out: wp.array2d(dtype=Any),
    s_out: wp.array2d(dtype=Any),
    t_out: wp.array2d(dtype=Any),
):
    """``y = act(W x + b)``, ``s = act'``, ``t = (W (qdot / std)) * s`` with ``x = (q - mean) /
    std``, one thread per (point, output)."""
    p, j = wp.tid()
    z = bias_in[j]
    zt = wp.float32(0.0)
    for k in range(NQ):
        w = weight_t_in[k, j]
        inv = 1.0 / std_in[k]
        z += w * ((q_in[p, k] - mean_in[k]) * inv)
        zt += w * (qdot_in[p, k] * inv)
    y = activate(act, z)
    s = activate_grad_from(act, z, y)
    y_out[p, j] = y_out.dtype(y)
    s_out[p, j] = s_out.dtype(s)
    t_out[p, j] = t_out.dtype(zt * s)


@wp.kernel(enable_backward=False)
def reward_input_kernel(
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    u_in: wp.array2d[float],
    u_offset: int,
    mean_in: wp.array[float],
    std_in: wp.array[float],
    weight_t_in: wp.array2d[float],
    bias_in: wp.array[float],
    act: int,
    # outputs
    y_out: wp.array2d(dtype=Any),
    root_out: wp.array[float],
):
    """The reward network's first layer on ``x = ([q, qdot, u[:, u_offset:]] - mean) / std``, one
    thread per (point, output); the thread of output 0 also writes the point's root-force norm
    ``||u[:, :u_offset]||`` (the rest of the reward's input row, used by the return)."""
    p, j = wp.tid()
    z = bias_in[j]
    for k in range(weight_t_in.shape[0]):
        v = wp.float32(0.0)
        if k < NQ:
            v = q_in[p, k]
        elif k < 2 * NQ:
            v = qdot_in[p, k - NQ]
        else:
            v = u_in[p, u_offset + k - 2 * NQ]
        z += weight_t_in[k, j] * ((v - mean_in[k]) / std_in[k])
    y_out[p, j] = y_out.dtype(activate(act, z))
    if j == 0:
        acc = wp.float32(0.0)
        for c in range(u_offset):
            acc += u_in[p, c] * u_in[p, c]
        root_out[p] = wp.sqrt(acc)


@wp.kernel(enable_backward=False)
def input_reverse_kernel(
    g_in: wp.array2d(dtype=Any),
    weight_in: wp.array2d[float],
    # outputs
    g_out: wp.array2d[float],
):
    """Adjoint of an input layer, ``g_out = g W`` (to the standardised inputs), one thread per
    (point, input): the threads of a point read the same row of ``g`` and neighbouring entries of
    each row of ``W``."""
    p, i = wp.tid()
    acc = wp.float32(0.0)
    for j in range(weight_in.shape[0]):
        acc += wp.float32(g_in[p, j]) * weight_in[j, i]
    g_out[p, i] = acc


# --------------------------------------------------------------------------------------------
# Launchers


def _check(net, q, qdot, outputs, n_in_allowed) -> None:
    rows = q.shape[0]
    if q.shape != (rows, NQ) or qdot.shape != (rows, NQ):
        raise ValueError(f"q and qdot must be (P, {NQ}), got {q.shape} and {qdot.shape}")
    if net.in_dim not in n_in_allowed:
        raise ValueError(f"an input layer reads {n_in_allowed} state values, the network takes {net.in_dim}")
    for name, arr in outputs.items():
        if arr is not None and arr.shape != (rows, net.dims[1]):
            raise ValueError(f"{name} must have shape {(rows, net.dims[1])}, got {arr.shape}")


def input_forward(net, q, qdot, y, s=None, activation: str | None = None) -> None:
    """First layer of ``net`` (an :class:`~.mlp.MLPWeights` on ``q`` (18 inputs) or ``[q, qdot]``
    (36)) with its standardisation: ``y`` (P, hidden) and optionally ``s = act'``; the activation
    is the network's unless ``activation`` is given."""
    _check(net, q, qdot, {"y": y, "s": s}, (NQ, 2 * NQ))
    layer = net.layers[0]
    wp.launch(
        input_forward_kernel,
        dim=y.shape,
        inputs=[q, qdot, net.in_mean, net.in_std, layer.weight_t, layer.bias]
        + [ACTIVATION_IDS[activation or net.activation], int(s is not None)],
        outputs=[y, s if s is not None else y],
        device=q.device,
    )


def input_dual(net, q, qdot, y, s, t) -> None:
    """First layer of ``net`` (on ``q``, 18 inputs) with its standardisation and its tangent along
    ``qdot``: ``y``, ``s``, ``t`` (P, hidden)."""
    _check(net, q, qdot, {"y": y, "s": s, "t": t}, (NQ,))
    layer = net.layers[0]
    wp.launch(
        input_dual_kernel,
        dim=y.shape,
        inputs=[q, qdot, net.in_mean, net.in_std, layer.weight_t, layer.bias, ACTIVATION_IDS[net.activation]],
        outputs=[y, s, t],
        device=q.device,
    )


def reward_input(net, q, qdot, u, u_offset: int, y, root) -> None:
    """First layer of the reward network ``net`` on ``[q, qdot, u[:, u_offset:]]`` (standardised
    here) into ``y`` (P, hidden), and ``root[p] = ||u[p, :u_offset]||`` (P,)."""
    rows = q.shape[0]
    if q.shape != (rows, NQ) or qdot.shape != (rows, NQ) or u.shape[0] != rows:
        raise ValueError(f"q, qdot must be (P, {NQ}) and u (P, .), got {q.shape}, {qdot.shape}, {u.shape}")
    if net.in_dim != 2 * NQ + u.shape[1] - u_offset:
        raise ValueError(f"the reward network takes {net.in_dim} inputs, [q, qdot, u[:, {u_offset}:]] has "
                         f"{2 * NQ + u.shape[1] - u_offset}")  # fmt: skip
    if y.shape != (rows, net.dims[1]) or root.shape != (rows,):
        raise ValueError(f"y must be {(rows, net.dims[1])} and root ({rows},), got {y.shape} and {root.shape}")
    layer = net.layers[0]
    activation = net.activation if len(net.layers) > 1 else "linear"
    wp.launch(
        reward_input_kernel,
        dim=y.shape,
        inputs=[q, qdot, u, int(u_offset), net.in_mean, net.in_std, layer.weight_t, layer.bias]
        + [ACTIVATION_IDS[activation]],
        outputs=[y, root],
        device=q.device,
    )


def input_reverse(net, g, g_x) -> None:
    """Adjoint of ``net``'s input layer: ``g_x = g W`` (P, in) from the adjoint ``g`` (P, hidden) of
    its output (float32 or float16), in float32. A K = hidden, N = 18 product: one launch, where a
    GEMM would write a product to convert or copy."""
    rows = g.shape[0]
    if g.shape != (rows, net.dims[1]) or g_x.shape != (rows, net.in_dim):
        raise ValueError(f"g must be {(rows, net.dims[1])} and g_x {(rows, net.in_dim)}, got {g.shape}, {g_x.shape}")
    wp.launch(input_reverse_kernel, dim=g_x.shape, inputs=[g, net.layers[0].weight], outputs=[g_x], device=g.device)
