"""Dense layers for small batches as plain SIMT kernels.

A layer over a few rows (the Dreamer rollout and the command for a handful of robots) is
latency-bound: a GEMM spends it on tiles that are almost empty, and one thread per output running
the whole K loop waits on K dependent loads (measured: docs/planner_results.md). Here one warp
(:data:`SIMT_LANES` threads) owns each output element: every lane sums a strided, coalesced slice
of the K products, the block reduces them (``wp.tile_sum``), and lane 0 adds the bias and applies
the activation; a 256-wide layer spreads over 256 blocks. Sums are float32 whatever the precision.
"""

from __future__ import annotations

import warp as wp

from .activations import ACTIVATION_IDS, activate, activate_grad

SIMT_LANES = 32
"""Threads that share one output element of a small-batch layer on CUDA (one warp: each sums a
strided slice of the K products, then the block reduces); 1 on the CPU."""


@wp.kernel(enable_backward=False)
def dense_forward_simt_kernel(
    x_in: wp.array2d[float],
    weight_in: wp.array2d[float],
    bias_in: wp.array[float],
    act: int,
    store_grad: int,
    lanes: int,
    # outputs
    y_out: wp.array2d[float],
    s_out: wp.array2d[float],
):
    """``y = act(x W^T + b)`` (and ``s = act'(...)``), one block of ``lanes`` threads per (row,
    output); lane l reads ``W[j, l::lanes]`` (coalesced)."""
    p, j, lane = wp.tid()
    part = wp.float32(0.0)
    k = lane
    while k < x_in.shape[1]:
        part += x_in[p, k] * weight_in[j, k]
        k += lanes
    z = wp.tile_extract(wp.tile_sum(wp.tile(part)), 0) + bias_in[j]
    if lane == 0:
        y_out[p, j] = activate(act, z)
        if store_grad != 0:
            s_out[p, j] = activate_grad(act, z)


@wp.kernel(enable_backward=False)
def dense_dual_simt_kernel(
    x_in: wp.array2d[float],
    t_in: wp.array2d[float],
    weight_in: wp.array2d[float],
    bias_in: wp.array[float],
    act: int,
    lanes: int,
    # outputs
    y_out: wp.array2d[float],
    s_out: wp.array2d[float],
    t_out: wp.array2d[float],
):
    """Primal and tangent of one layer, one block of ``lanes`` threads per (row, output)."""
    p, j, lane = wp.tid()
    part = wp.float32(0.0)
    part_t = wp.float32(0.0)
    k = lane
    while k < x_in.shape[1]:
        w = weight_in[j, k]
        part += x_in[p, k] * w
        part_t += t_in[p, k] * w
        k += lanes
    z = wp.tile_extract(wp.tile_sum(wp.tile(part)), 0) + bias_in[j]
    zt = wp.tile_extract(wp.tile_sum(wp.tile(part_t)), 0)
    if lane == 0:
        s = activate_grad(act, z)
        y_out[p, j] = activate(act, z)
        s_out[p, j] = s
        t_out[p, j] = zt * s


@wp.kernel(enable_backward=False)
def dense_reverse_simt_kernel(
    g_in: wp.array2d[float],
    weight_t_in: wp.array2d[float],
    s_in: wp.array2d[float],
    scale: int,
    lanes: int,
    # outputs
    g_out: wp.array2d[float],
):
    """``g_out = (g W) * s`` (``* s`` when ``scale``), one block of ``lanes`` threads per (row,
    input); lane l reads ``W^T[k, l::lanes]`` (coalesced)."""
    p, k, lane = wp.tid()
    part = wp.float32(0.0)
    j = lane
    while j < g_in.shape[1]:
        part += g_in[p, j] * weight_t_in[k, j]
        j += lanes
    acc = wp.tile_extract(wp.tile_sum(wp.tile(part)), 0)
    if lane == 0:
        if scale != 0:
            acc *= s_in[p, k]
        g_out[p, k] = acc


# --------------------------------------------------------------------------------------------
# Launchers (arguments already checked by the callers in :mod:`.mlp`)


def _lanes(device) -> int:
    return SIMT_LANES if device.is_cuda else 1


def forward(layer, activation: str, x, y, s) -> None:
    """Small-batch ``y = act(x W^T + b)``; ``s`` optional."""
    lanes = _lanes(x.device)
    wp.launch(
        dense_forward_simt_kernel,
        dim=(*y.shape, lanes),
        inputs=[x, layer.weight, layer.bias, ACTIVATION_IDS[activation], int(s is not None), lanes],
        outputs=[y, s if s is not None else y],
        block_dim=lanes,
        device=x.device,
    )


def dual(layer, activation: str, x, t, y, s, t_out) -> None:
    """Small-batch primal and tangent."""
    lanes = _lanes(x.device)
    wp.launch(
        dense_dual_simt_kernel,
        dim=(*y.shape, lanes),
        inputs=[x, t, layer.weight, layer.bias, ACTIVATION_IDS[activation], lanes],
        outputs=[y, s, t_out],
        block_dim=lanes,
        device=x.device,
    )


def reverse(layer, g, g_out, s) -> None:
    """Small-batch adjoint ``g_out = (g W) * s``; ``s`` optional."""
    lanes = _lanes(g.device)
    wp.launch(
        dense_reverse_simt_kernel,
        dim=(*g_out.shape, lanes),
        inputs=[g, layer.weight_t, s if s is not None else g_out, int(s is not None), lanes],
        outputs=[g_out],
        block_dim=lanes,
        device=g.device,
    )
