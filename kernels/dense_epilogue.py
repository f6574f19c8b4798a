"""Elementwise epilogues of the cuBLAS dense layers (:mod:`.dense_cublas`): bias, activation,
activation derivative, tangent and adjoint scaling, over (rows, width) products.

At the planner's large batches these passes set much of the time, and 2D-indexed kernels (64-bit
index divisions, 2D addresses) leave them well short of the memory bandwidth (measured:
docs/planner_results.md). So the operands are viewed as flat arrays: 16-byte vectors (``vec``
layout: ``vec4`` of float32 or ``vec8h`` of float16, one vector per operand and thread) when every
operand has one dtype, the width is a whole number of vectors and every operand is contiguous and
16-byte aligned; else flat elements; the column of an element (its bias) is ``index % width`` in
32-bit integers. Strided operands (or more than 2^31 elements) take the 2D kernels. The choice is
made per call on the host (:func:`layout`); every layout computes the same values.

Operands are float32 or float16 (the hidden activations, tangents and adjoints of float16 layers,
:func:`~.mlp.hidden_dtype`), in any mix in the flat and 2D layouts; the arithmetic is float32 and
each result is rounded once to its array's dtype. The bias is float32.

Each vector is one 128-bit access (:func:`load_f4`, :func:`load_h8` and their stores): Warp
aligns a vector type like its scalar, so a plain ``vec8h`` access compiles to eight 16-bit loads.
Derivatives reuse the activation's value where they can
(:func:`~.activations.activate_grad_from`).
"""

from __future__ import annotations

from typing import Any

import warp as wp

from .activations import ACTIVATION_IDS, activate, activate_grad_from

_INT32_MAX = 2**31 - 1


vec8h = wp.types.vector(length=8, dtype=wp.float16)
vec8f = wp.types.vector(length=8, dtype=float)

# 16-byte loads and stores. Warp's vector types are aligned like their scalars, so the compiler
# splits a vec4 access into four 32-bit ones and a vec8h access into eight 16-bit ones (seen in the
# PTX); these helpers issue one 128-bit access on CUDA (operands are checked 16-byte aligned by
# :func:`layout`) and a plain copy on the CPU.

_LOAD_F4 = """
#if defined(__CUDA_ARCH__)
const float4 raw = reinterpret_cast<const float4*>(a.data)[i];
return wp::vec_t<4, float>(raw.x, raw.y, raw.z, raw.w);
#else
return a.data[i];
#endif
"""

_STORE_F4 = """
#if defined(__CUDA_ARCH__)
reinterpret_cast<float4*>(a.data)[i] = make_float4(v.c[0], v.c[1], v.c[2], v.c[3]);
#else
a.data[i] = v;
#endif
"""

_LOAD_H8 = """
wp::vec_t<8, wp::half> h;
#if defined(__CUDA_ARCH__)
const uint4 raw = reinterpret_cast<const uint4*>(a.data)[i];
const unsigned int w[4] = {raw.x, raw.y, raw.z, raw.w};
for (int k = 0; k < 4; ++k) {
    h.c[2 * k].u = (unsigned short)(w[k] & 0xffffu);
    h.c[2 * k + 1].u = (unsigned short)(w[k] >> 16);
}
#else
h = a.data[i];
#endif
wp::vec_t<8, float> r;
for (int k = 0; k < 8; ++k) r.c[k] = wp::half_to_float(h.c[k]);
return r;
"""

_STORE_H8 = """
wp::vec_t<8, wp::half> h;
for (int k = 0; k < 8; ++k) h.c[k] = wp::float_to_half(v.c[k]);
#if defined(__CUDA_ARCH__)
uint4 raw;
raw.x = (unsigned int)h.c[0].u | ((unsigned int)h.c[1].u << 16);
raw.y = (unsigned int)h.c[2].u | ((unsigned int)h.c[3].u << 16);
raw.z = (unsigned int)h.c[4].u | ((unsigned int)h.c[5].u << 16);
raw.w = (unsigned int)h.c[6].u | ((unsigned int)h.c[7].u << 16);
reinterpret_cast<uint4*>(a.data)[i] = raw;
#else
a.data[i] = h;
#endif
"""


@wp.func_native(_LOAD_F4)
def load_f4(a: wp.array(dtype=wp.vec4), i: int) -> wp.vec4:
    """``a[i]`` in one 128-bit load."""
    ...


@wp.func_native(_STORE_F4)
def store_f4(a: wp.array(dtype=wp.vec4), i: int, v: wp.vec4):
    """``a[i] = v`` in one 128-bit store."""
    ...


@wp.func_native(_LOAD_H8)
def load_h8(a: wp.array(dtype=vec8h), i: int) -> vec8f:
    """``a[i]`` (eight halves) in one 128-bit load, as float32."""
    ...


@wp.func_native(_STORE_H8)
def store_h8(a: wp.array(dtype=vec8h), i: int, v: vec8f):
    """``a[i] = v`` rounded to eight halves, in one 128-bit store."""
    ...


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
    z = load_f4(z_in, i) + bias_in[i % bias_in.shape[0]]
    y = _act4(act, z)
    store_f4(y_out, i, y)
    if store_grad != 0:
        store_f4(s_out, i, _grad4(act, z, y))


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
    z = load_f4(z_in, i) + bias_in[i % bias_in.shape[0]]
    y = _act4(act, z)
    s = _grad4(act, z, y)
    store_f4(y_out, i, y)
    store_f4(s_out, i, s)
    store_f4(t_out, i, wp.cw_mul(load_f4(zt_in, i), s))


@wp.kernel(enable_backward=False)
def scale_epilogue_vec4_kernel(
    z_in: wp.array[wp.vec4],
    s_in: wp.array[wp.vec4],
    # outputs
    g_out: wp.array[wp.vec4],
):
    """``g_out = z * s``, four features per thread."""
    i = wp.tid()
    store_f4(g_out, i, wp.cw_mul(load_f4(z_in, i), load_f4(s_in, i)))


# --------------------------------------------------------------------------------------------
# vec layout, half storage: every operand float16 as (rows * width / 8,) arrays of vec8h, bias
# float32 as (width / 8,) vec8f; arithmetic in float32


@wp.kernel(enable_backward=False)
def forward_epilogue_vec8h_kernel(
    z_in: wp.array[vec8h],
    bias_in: wp.array[vec8f],
    act: int,
    store_grad: int,
    # outputs
    y_out: wp.array[vec8h],
    s_out: wp.array[vec8h],
):
    """``y = act(z + b)`` (and ``s = act'(z + b)``), eight half features per thread."""
    i = wp.tid()
    z = load_h8(z_in, i) + bias_in[i % bias_in.shape[0]]
    y = vec8f()
    s = vec8f()
    for k in range(8):
        a = activate(act, z[k])
        y[k] = a
        s[k] = activate_grad_from(act, z[k], a)
    store_h8(y_out, i, y)
    if store_grad != 0:
        store_h8(s_out, i, s)


@wp.kernel(enable_backward=False)
def dual_epilogue_vec8h_kernel(
    z_in: wp.array[vec8h],
    zt_in: wp.array[vec8h],
    bias_in: wp.array[vec8f],
    act: int,
    # outputs
    y_out: wp.array[vec8h],
    s_out: wp.array[vec8h],
    t_out: wp.array[vec8h],
):
    """``y = act(z + b)``, ``s = act'(z + b)``, ``t_out = zt * s``, eight half features per thread."""
    i = wp.tid()
    z = load_h8(z_in, i) + bias_in[i % bias_in.shape[0]]
    zt = load_h8(zt_in, i)
    y = vec8f()
    s = vec8f()
    for k in range(8):
        a = activate(act, z[k])
        y[k] = a
        s[k] = activate_grad_from(act, z[k], a)
    store_h8(y_out, i, y)
    store_h8(s_out, i, s)
    store_h8(t_out, i, wp.cw_mul(zt, s))


@wp.kernel(enable_backward=False)
def scale_epilogue_vec8h_kernel(
    z_in: wp.array[vec8h],
    s_in: wp.array[vec8h],
    # outputs
    g_out: wp.array[vec8h],
):
    """``g_out = z * s``, eight half features per thread (float32 products)."""
    i = wp.tid()
    store_h8(g_out, i, wp.cw_mul(load_h8(z_in, i), load_h8(s_in, i)))


# --------------------------------------------------------------------------------------------
# flat layout: contiguous operands as (rows * width,) arrays, float32 or float16 each (generic:
# one overload per combination); arithmetic in float32


@wp.kernel(enable_backward=False)
def forward_epilogue_flat_kernel(
    z_in: wp.array(dtype=Any),
    bias_in: wp.array[float],
    act: int,
    store_grad: int,
    # outputs
    y_out: wp.array(dtype=Any),
    s_out: wp.array(dtype=Any),
):
    i = wp.tid()
    z = wp.float32(z_in[i]) + bias_in[i % bias_in.shape[0]]
    y = activate(act, z)
    y_out[i] = y_out.dtype(y)
    if store_grad != 0:
        s_out[i] = s_out.dtype(activate_grad_from(act, z, y))


@wp.kernel(enable_backward=False)
def dual_epilogue_flat_kernel(
    z_in: wp.array(dtype=Any),
    zt_in: wp.array(dtype=Any),
    bias_in: wp.array[float],
    act: int,
    # outputs
    y_out: wp.array(dtype=Any),
    s_out: wp.array(dtype=Any),
    t_out: wp.array(dtype=Any),
):
    i = wp.tid()
    z = wp.float32(z_in[i]) + bias_in[i % bias_in.shape[0]]
    y = activate(act, z)
    s = activate_grad_from(act, z, y)
    y_out[i] = y_out.dtype(y)
    s_out[i] = s_out.dtype(s)
    t_out[i] = t_out.dtype(wp.float32(zt_in[i]) * s)


@wp.kernel(enable_backward=False)
def scale_epilogue_flat_kernel(
    z_in: wp.array(dtype=Any),
    s_in: wp.array(dtype=Any),
    # outputs
    g_out: wp.array(dtype=Any),
):
    i = wp.tid()
    g_out[i] = g_out.dtype(wp.float32(z_in[i]) * wp.float32(s_in[i]))


@wp.kernel(enable_backward=False)
def dual_linear_flat_kernel(
    z_in: wp.array(dtype=Any),
    zt_in: wp.array(dtype=Any),
    bias_in: wp.array[float],
    # outputs
    y_out: wp.array(dtype=Any),
    t_out: wp.array(dtype=Any),
):
    i = wp.tid()
    y_out[i] = y_out.dtype(wp.float32(z_in[i]) + bias_in[i % bias_in.shape[0]])
    t_out[i] = t_out.dtype(zt_in[i])


@wp.kernel(enable_backward=False)
def cast_flat_kernel(
    x_in: wp.array(dtype=Any),
    # outputs
    y_out: wp.array(dtype=Any),
):
    i = wp.tid()
    y_out[i] = y_out.dtype(x_in[i])


# --------------------------------------------------------------------------------------------
# 2D layout: any strides, float32 or float16 operands


@wp.kernel(enable_backward=False)
def forward_epilogue_2d_kernel(
    z_in: wp.array2d(dtype=Any),
    bias_in: wp.array[float],
    act: int,
    store_grad: int,
    # outputs
    y_out: wp.array2d(dtype=Any),
    s_out: wp.array2d(dtype=Any),
):
    p, j = wp.tid()
    z = wp.float32(z_in[p, j]) + bias_in[j]
    y = activate(act, z)
    y_out[p, j] = y_out.dtype(y)
    if store_grad != 0:
        s_out[p, j] = s_out.dtype(activate_grad_from(act, z, y))


@wp.kernel(enable_backward=False)
def dual_epilogue_2d_kernel(
    z_in: wp.array2d(dtype=Any),
    zt_in: wp.array2d(dtype=Any),
    bias_in: wp.array[float],
    act: int,
    # outputs
    y_out: wp.array2d(dtype=Any),
    s_out: wp.array2d(dtype=Any),
    t_out: wp.array2d(dtype=Any),
):
    p, j = wp.tid()
    z = wp.float32(z_in[p, j]) + bias_in[j]
    y = activate(act, z)
    s = activate_grad_from(act, z, y)
    y_out[p, j] = y_out.dtype(y)
    s_out[p, j] = s_out.dtype(s)
    t_out[p, j] = t_out.dtype(wp.float32(zt_in[p, j]) * s)


@wp.kernel(enable_backward=False)
def scale_epilogue_2d_kernel(
    z_in: wp.array2d(dtype=Any),
    s_in: wp.array2d(dtype=Any),
    # outputs
    g_out: wp.array2d(dtype=Any),
):
    p, k = wp.tid()
    g_out[p, k] = g_out.dtype(wp.float32(z_in[p, k]) * wp.float32(s_in[p, k]))


@wp.kernel(enable_backward=False)
def dual_linear_2d_kernel(
    z_in: wp.array2d(dtype=Any),
    zt_in: wp.array2d(dtype=Any),
    bias_in: wp.array[float],
    # outputs
    y_out: wp.array2d(dtype=Any),
    t_out: wp.array2d(dtype=Any),
):
    p, j = wp.tid()
    y_out[p, j] = y_out.dtype(wp.float32(z_in[p, j]) + bias_in[j])
    t_out[p, j] = t_out.dtype(zt_in[p, j])


@wp.kernel(enable_backward=False)
def cast_2d_kernel(
    x_in: wp.array2d(dtype=Any),
    # outputs
    y_out: wp.array2d(dtype=Any),
):
    p, k = wp.tid()
    y_out[p, k] = y_out.dtype(x_in[p, k])


# The dtype combinations the dense layers launch, declared up front so that the module compiles
# once with all of them (a generic kernel's first launch with new dtypes would rebuild the module)
# and so that ahead-of-time compilation sees them; other combinations still work, built on first use.
_F32, _F16 = wp.float32, wp.float16


def _declare(kernel, names, combos, dims: int) -> None:
    for combo in combos:
        wp.overload(kernel, {n: wp.array(dtype=t, ndim=dims) for n, t in zip(names, combo, strict=True)})


for _dims, _fwd, _dual, _scale, _lin, _cast in (
    (1, forward_epilogue_flat_kernel, dual_epilogue_flat_kernel, scale_epilogue_flat_kernel,
     dual_linear_flat_kernel, cast_flat_kernel),
    (2, forward_epilogue_2d_kernel, dual_epilogue_2d_kernel, scale_epilogue_2d_kernel,
     dual_linear_2d_kernel, cast_2d_kernel),
):  # fmt: skip
    _declare(_fwd, ("z_in", "y_out", "s_out"), ((_F32,) * 3, (_F16,) * 3, (_F16, _F32, _F32)), _dims)
    _declare(_dual, ("z_in", "zt_in", "y_out", "s_out", "t_out"), ((_F32,) * 5, (_F16,) * 5), _dims)
    _declare(_scale, ("z_in", "s_in", "g_out"), ((_F32,) * 3, (_F16,) * 3), _dims)
    _declare(_lin, ("z_in", "zt_in", "y_out", "t_out"), ((_F32,) * 4, (_F16, _F16, _F32, _F32)), _dims)
    _declare(_cast, ("x_in", "y_out"), ((_F16, _F32), (_F32, _F16)), _dims)


# --------------------------------------------------------------------------------------------
# Launchers

LAYOUTS = ("vec", "flat", "2d")
"""Operand layouts of the epilogues, fastest first: 16-byte vectors (``vec4`` of float32 or
``vec8h`` of float16; every operand of one dtype), flat elements, or 2D indexing."""

_VEC_KERNELS = {
    wp.float32: (forward_epilogue_vec4_kernel, dual_epilogue_vec4_kernel, scale_epilogue_vec4_kernel, wp.vec4),
    wp.float16: (forward_epilogue_vec8h_kernel, dual_epilogue_vec8h_kernel, scale_epilogue_vec8h_kernel, vec8h),
}


def _check_dtypes(*arrays: wp.array) -> None:
    for a in arrays:
        if a.dtype not in _VEC_KERNELS:
            raise TypeError(f"epilogue operands must be float32 or float16 arrays, got {a.dtype.__name__}")


def layout(*arrays: wp.array) -> str:
    """The fastest layout all of ``arrays`` (the (rows, width) operands) allow."""
    _check_dtypes(*arrays)
    rows, cols = arrays[0].shape
    dtype = arrays[0].dtype
    contiguous = all(a.is_contiguous for a in arrays) and rows * cols <= _INT32_MAX
    per_vec = 16 // wp.types.type_size_in_bytes(dtype)
    aligned = (
        contiguous
        and all(a.dtype == dtype for a in arrays)
        and cols % per_vec == 0
        and all(a.ptr % 16 == 0 for a in arrays if a.ptr)
    )
    return "vec" if aligned else "flat" if contiguous else "2d"


def _pick(arrays, force: str | None) -> str:
    """:func:`layout` of ``arrays``, or ``force`` where it is slower (every layout computes the
    same values; the tests run each)."""
    best = layout(*arrays)
    if force is None:
        return best
    if force not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS} or None, got {force!r}")
    return force if LAYOUTS.index(force) > LAYOUTS.index(best) else best


def _vec_view(a: wp.array, vec_type) -> wp.array:
    n = a.size // vec_type._length_
    return wp.array(ptr=a.ptr, dtype=vec_type, shape=(n,), device=a.device, copy=False)


def _views(kind: str, *arrays: wp.array):
    if kind == "vec":
        vec_type = _VEC_KERNELS[arrays[0].dtype][3]
        return [_vec_view(a, vec_type) for a in arrays]
    return [a.flatten() for a in arrays]


def _bias(kind: str, bias: wp.array, dtype) -> wp.array:
    if kind == "vec":
        return _vec_view(bias, wp.vec4 if dtype == wp.float32 else vec8f)
    return bias


def forward_epilogue(z, bias, activation: str, y, s, *, force: str | None = None) -> None:
    """``y = act(z + b)`` (and ``s = act'(z + b)`` when given) from the product ``z``; shapes
    (rows, width), bias (width,) float32; ``z``, ``y`` and ``s`` float32 or float16 each.
    ``force``: a slower layout of :data:`LAYOUTS` to run in (default: the fastest allowed)."""
    ops = [z, y] + ([s] if s is not None else [])
    kind = _pick(ops, force)
    args = (ACTIVATION_IDS[activation], int(s is not None))
    if kind == "2d":
        kernel, (zv, yv), bv = forward_epilogue_2d_kernel, (z, y), bias
    else:
        kernel = _VEC_KERNELS[z.dtype][0] if kind == "vec" else forward_epilogue_flat_kernel
        zv, yv = _views(kind, z, y)
        bv = _bias(kind, bias, z.dtype)
    sv = yv if s is None else (s if kind == "2d" else _views(kind, s)[0])
    wp.launch(kernel, dim=zv.shape, inputs=[zv, bv, *args], outputs=[yv, sv], device=y.device)


def dual_epilogue(z, zt, bias, activation: str, y, s, t_out, *, force: str | None = None) -> None:
    """``y = act(z + b)``, ``s = act'(z + b)``, ``t_out = zt * s``; shapes (rows, width)."""
    kind = _pick((z, zt, y, s, t_out), force)
    if kind == "2d":
        kernel, ops, bv = dual_epilogue_2d_kernel, (z, zt, y, s, t_out), bias
    else:
        kernel = _VEC_KERNELS[z.dtype][1] if kind == "vec" else dual_epilogue_flat_kernel
        ops, bv = _views(kind, z, zt, y, s, t_out), _bias(kind, bias, z.dtype)
    wp.launch(kernel, dim=ops[0].shape, inputs=[ops[0], ops[1], bv, ACTIVATION_IDS[activation]],
              outputs=list(ops[2:]), device=y.device)  # fmt: skip


def dual_linear_epilogue(z, zt, bias, y, t_out, *, force: str | None = None) -> None:
    """The linear output layer's dual pass in one launch: ``y = z + b`` and ``t_out = zt``;
    shapes (rows, width), any mix of float32 and float16 (flat or 2D elements)."""
    _check_dtypes(z, zt, y, t_out)
    if _pick((z, zt, y, t_out), force) == "2d":
        wp.launch(dual_linear_2d_kernel, dim=z.shape, inputs=[z, zt, bias], outputs=[y, t_out], device=y.device)
        return
    ops = _views("flat", z, zt, y, t_out)
    wp.launch(dual_linear_flat_kernel, dim=ops[0].shape, inputs=[ops[0], ops[1], bias], outputs=ops[2:],
              device=y.device)  # fmt: skip


def scale_epilogue(z, s, g_out, *, force: str | None = None) -> None:
    """``g_out = z * s``; shapes (rows, width)."""
    kind = _pick((z, s, g_out), force)
    if kind == "2d":
        kernel, ops = scale_epilogue_2d_kernel, (z, s, g_out)
    else:
        kernel = _VEC_KERNELS[z.dtype][2] if kind == "vec" else scale_epilogue_flat_kernel
        ops = _views(kind, z, s, g_out)
    wp.launch(kernel, dim=ops[0].shape, inputs=[ops[0], ops[1]], outputs=[ops[2]], device=g_out.device)


def cast(x, y) -> None:
    """``y = x`` between float32 and float16 arrays of one shape (``wp.copy`` when the dtypes match)."""
    _check_dtypes(x, y)
    if x.shape != y.shape:
        raise ValueError(f"cast needs equal shapes, got {x.shape} and {y.shape}")
    if x.dtype == y.dtype:
        wp.copy(y, x)
        return
    if layout(x, y) == "2d":
        wp.launch(cast_2d_kernel, dim=x.shape, inputs=[x], outputs=[y], device=y.device)
        return
    xv, yv = x.flatten(), y.flatten()
    wp.launch(cast_flat_kernel, dim=xv.shape, inputs=[xv], outputs=[yv], device=y.device)
