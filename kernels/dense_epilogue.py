"""Elementwise epilogues of the cuBLAS dense layers (:mod:`.dense_cublas`): bias, activation,
activation derivative, tangent and adjoint scaling, over (rows, width) products.

At the planner's large batches these passes, not the GEMMs, set the time: at B = 4096 robots
(524k trajectory points of 256 features) one epilogue moves 1-2.7 GB. Launched over a 2D grid,
every thread unravels its index with 64-bit divisions and a 2D address, which kept them at
0.6-1.3 TB/s on an H200 (``scripts/bench_planner.py`` kernel profile). Here the operands are
viewed as flat arrays: 16-byte ``vec4`` groups (one 128-bit load per operand and thread) when
the width is a multiple of 4 and every operand is contiguous and 16-byte aligned, else flat
float32 elements; the column of an element (its bias) is ``index % width`` in 32-bit integers.
Strided operands (or more than 2^31 elements) take the 2D kernels. The choice is made per call
on the host (:func:`layout`); every layout computes the same values.

Measured on an H200 (kernel profile of one B = 4096 planner step): the forward, dual and scale
epilogues took 79, 28 and 30 ms in the 2D layout and 40, 15 and 18 ms in vec4, i.e. still only
~1.1 TB/s of the 4.8. Warp declares ``vec4`` without 16-byte alignment (``native/vec.h``), so
the compiler cannot turn a group into one 128-bit access (a likely cause, not yet measured);
closing the rest of the gap is open. Derivatives reuse the
activation's value where they can (:func:`~.activations.activate_grad_from`).
"""

from __future__ import annotations

import warp as wp

from .activations import ACTIVATION_IDS, activate, activate_grad_from

VEC = 4
"""Floats per vectorised element (one 128-bit load)."""

_INT32_MAX = 2**31 - 1


@wp.func
def _act4(act: int, z: wp.vec4):
    return wp.vec4(activate(act, z[0]), activate(act, z[1]), activate(act, z[2]), activate(act, z[3]))


@wp.func
def _grad4(act: int, z: wp.vec4, y: wp.vec4):
    return wp.vec4(
        activate_grad_from(act, z[0], y[0]),
        activate_grad_from(act, z[1], y[1]),
        activate_grad_from(act, z[2], y[2]),
        activate_grad_from(act, z[3], y[3]),
    )


# --------------------------------------------------------------------------------------------
# vec4 layout: operands as (rows * width / 4,) arrays of wp.vec4, bias as (width / 4,)


@wp.kernel(enable_backward=False)
def forward_epilogue_vec4_kernel(
    z_in: wp.array[wp.vec4],
    bias_in: wp.array[wp.vec4],
    act: int,
    store_grad: int,
    # outputs
    y_out: wp.array[wp.vec4],
    s_out: wp.array[wp.vec4],
):
    """``y = act(z + b)`` (and ``s = act'(z + b)``), four features per thread."""
    i = wp.tid()
    z = z_in[i] + bias_in[i % bias_in.shape[0]]
    y = _act4(act, z)
    y_out[i] = y
    if store_grad != 0:
        s_out[i] = _grad4(act, z, y)


@wp.kernel(enable_backward=False)
def dual_epilogue_vec4_kernel(
    z_in: wp.array[wp.vec4],
    zt_in: wp.array[wp.vec4],
    bias_in: wp.array[wp.vec4],
    act: int,
    # outputs
    y_out: wp.array[wp.vec4],
    s_out: wp.array[wp.vec4],
    t_out: wp.array[wp.vec4],
):
    """``y = act(z + b)``, ``s = act'(z + b)``, ``t_out = zt * s``, four features per thread."""
    i = wp.tid()
    z = z_in[i] + bias_in[i % bias_in.shape[0]]
    y = _act4(act, z)
    s = _grad4(act, z, y)
    y_out[i] = y
    s_out[i] = s
    t_out[i] = wp.cw_mul(zt_in[i], s)


@wp.kernel(enable_backward=False)
def scale_epilogue_vec4_kernel(
    z_in: wp.array[wp.vec4],
    s_in: wp.array[wp.vec4],
    # outputs
    g_out: wp.array[wp.vec4],
):
    """``g_out = z * s``, four features per thread."""
    i = wp.tid()
    g_out[i] = wp.cw_mul(z_in[i], s_in[i])


# --------------------------------------------------------------------------------------------
# flat layout: contiguous operands as (rows * width,) float32 arrays


@wp.kernel(enable_backward=False)
def forward_epilogue_flat_kernel(
    z_in: wp.array[float],
    bias_in: wp.array[float],
    act: int,
    store_grad: int,
    # outputs
    y_out: wp.array[float],
    s_out: wp.array[float],
):
    i = wp.tid()
    z = z_in[i] + bias_in[i % bias_in.shape[0]]
    y = activate(act, z)
    y_out[i] = y
    if store_grad != 0:
        s_out[i] = activate_grad_from(act, z, y)


@wp.kernel(enable_backward=False)
def dual_epilogue_flat_kernel(
    z_in: wp.array[float],
    zt_in: wp.array[float],
    bias_in: wp.array[float],
    act: int,
    # outputs
    y_out: wp.array[float],
    s_out: wp.array[float],
    t_out: wp.array[float],
):
    i = wp.tid()
    z = z_in[i] + bias_in[i % bias_in.shape[0]]
    y = activate(act, z)
    s = activate_grad_from(act, z, y)
    y_out[i] = y
    s_out[i] = s
    t_out[i] = zt_in[i] * s


@wp.kernel(enable_backward=False)
def scale_epilogue_flat_kernel(
    z_in: wp.array[float],
    s_in: wp.array[float],
    # outputs
    g_out: wp.array[float],
):
    i = wp.tid()
    g_out[i] = z_in[i] * s_in[i]


# --------------------------------------------------------------------------------------------
# 2D layout: any strides


@wp.kernel(enable_backward=False)
def forward_epilogue_2d_kernel(
    z_in: wp.array2d[float],
    bias_in: wp.array[float],
    act: int,
    store_grad: int,
    # outputs
    y_out: wp.array2d[float],
    s_out: wp.array2d[float],
):
    p, j = wp.tid()
    z = z_in[p, j] + bias_in[j]
    y = activate(act, z)
    y_out[p, j] = y
    if store_grad != 0:
        s_out[p, j] = activate_grad_from(act, z, y)


@wp.kernel(enable_backward=False)
def dual_epilogue_2d_kernel(
    z_in: wp.array2d[float],
    zt_in: wp.array2d[float],
    bias_in: wp.array[float],
    act: int,
    # outputs
    y_out: wp.array2d[float],
    s_out: wp.array2d[float],
    t_out: wp.array2d[float],
):
    p, j = wp.tid()
    z = z_in[p, j] + bias_in[j]
    y = activate(act, z)
    s = activate_grad_from(act, z, y)
    y_out[p, j] = y
    s_out[p, j] = s
    t_out[p, j] = zt_in[p, j] * s


@wp.kernel(enable_backward=False)
def scale_epilogue_2d_kernel(
    z_in: wp.array2d[float],
    s_in: wp.array2d[float],
    # outputs
    g_out: wp.array2d[float],
):
    p, k = wp.tid()
    g_out[p, k] = z_in[p, k] * s_in[p, k]


# --------------------------------------------------------------------------------------------
# Launchers

LAYOUTS = ("vec4", "flat", "2d")
"""Operand layouts of the epilogues, fastest first."""

_FORCED = [None]


def force_layout(name: str | None) -> None:
    """Run every epilogue in layout ``name`` where its operands allow it (``None``: the fastest
    they allow); for benchmarks and tests."""
    if name is not None and name not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS} or None, got {name!r}")
    _FORCED[0] = name


def layout(*arrays: wp.array) -> str:
    """The fastest layout all of ``arrays`` (the (rows, width) operands) allow."""
    rows, cols = arrays[0].shape
    contiguous = all(a.is_contiguous for a in arrays) and rows * cols <= _INT32_MAX
    aligned = contiguous and cols % VEC == 0 and all(a.ptr % (4 * VEC) == 0 for a in arrays if a.ptr)
    best = "vec4" if aligned else "flat" if contiguous else "2d"
    forced = _FORCED[0]
    if forced is not None and LAYOUTS.index(forced) > LAYOUTS.index(best):
        return forced
    return best


def _views(kind: str, *arrays: wp.array):
    if kind == "vec4":
        return [a.flatten().reshape((a.size // VEC, VEC)).view(wp.vec4) for a in arrays]
    return [a.flatten() for a in arrays]


def _bias(kind: str, bias: wp.array) -> wp.array:
    if kind == "vec4":
        return bias.reshape((bias.shape[0] // VEC, VEC)).view(wp.vec4)
    return bias


def forward_epilogue(z, bias, activation: str, y, s) -> None:
    """``y = act(z + b)`` (and ``s = act'(z + b)`` when given) from the product ``z``; shapes
    (rows, width), bias (width,)."""
    ops = [z, y] + ([s] if s is not None else [])
    kind = layout(*ops, bias.reshape((1, bias.shape[0])))
    args = (ACTIVATION_IDS[activation], int(s is not None))
    if kind == "2d":
        kernel, (zv, yv), bv = forward_epilogue_2d_kernel, (z, y), bias
    else:
        kernel = forward_epilogue_vec4_kernel if kind == "vec4" else forward_epilogue_flat_kernel
        zv, yv = _views(kind, z, y)
        bv = _bias(kind, bias)
    sv = yv if s is None else (s if kind == "2d" else _views(kind, s)[0])
    wp.launch(kernel, dim=zv.shape, inputs=[zv, bv, *args], outputs=[yv, sv], device=y.device)


def dual_epilogue(z, zt, bias, activation: str, y, s, t_out) -> None:
    """``y = act(z + b)``, ``s = act'(z + b)``, ``t_out = zt * s``; shapes (rows, width)."""
    kind = layout(z, zt, y, s, t_out, bias.reshape((1, bias.shape[0])))
    if kind == "2d":
        kernel, ops, bv = dual_epilogue_2d_kernel, (z, zt, y, s, t_out), bias
    else:
        kernel = dual_epilogue_vec4_kernel if kind == "vec4" else dual_epilogue_flat_kernel
        ops, bv = _views(kind, z, zt, y, s, t_out), _bias(kind, bias)
    wp.launch(kernel, dim=ops[0].shape, inputs=[ops[0], ops[1], bv, ACTIVATION_IDS[activation]],
              outputs=list(ops[2:]), device=y.device)  # fmt: skip


def scale_epilogue(z, s, g_out) -> None:
    """``g_out = z * s``; shapes (rows, width)."""
    kind = layout(z, s, g_out)
    if kind == "2d":
        kernel, ops = scale_epilogue_2d_kernel, (z, s, g_out)
    else:
        kernel = scale_epilogue_vec4_kernel if kind == "vec4" else scale_epilogue_flat_kernel
        ops = _views(kind, z, s, g_out)
    wp.launch(kernel, dim=ops[0].shape, inputs=[ops[0], ops[1]], outputs=[ops[2]], device=g_out.device)
