"""Lagrangian (DeLaN) dynamics terms, inverse and forward dynamics, batched over points.

For points ``(q, qdot)`` (rows of (P, 18) arrays) this module evaluates, with the networks of
:mod:`pepc_warp.models.lagrangian` copied into :class:`LagrangianWeights`:

- the mass network and its tangent along ``qdot`` (forward mode), giving ``Mdot qdot``;
- the adjoint of ``K = 1/2 qdot^T M(q) qdot`` through the mass network, giving ``dK/dq``;
- the adjoint of the potential network, giving ``G = dV/dq``;
- the force network ``H(q, qdot)``;

so that ``c = C(q, qdot) qdot = Mdot qdot - dK/dq`` and

- inverse dynamics: ``tau = M qddot + c + G - H`` (:func:`inverse_dynamics`);
- forward dynamics (paper eq. 3) from the same terms: :mod:`.forward_dynamics`.

Mass matrix: ``full`` takes the first 18 outputs as ``diag(L)`` through softplus and the next 153
as the strictly lower entries of ``L`` in ``torch.tril_indices(18, 18, -1)`` order, with
``M = L L^T + eps I``; ``diagonal`` takes ``M_ii = softplus(out_i) + eps``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import warp as wp

from pepc_warp.robots import go1

from . import dense_cublas
from .fused_mlp import FusedMLP, FusedShape
from .mlp import (
    MLPWeights,
    Scratch,
    dense_dual,
    dense_forward,
    dense_reverse,
    hidden_dtype,
    mlp_forward,
    mlp_weights_from_torch,
    on_cublas,
    sigmoid,
    softplus,
)

NQ, NU, NROOT = go1.NQ, go1.NU, go1.NROOT
"""The Go1's generalized coordinates, actuated joints and root coordinates (:mod:`pepc_warp.robots.go1`)."""
N_LOWER = NQ * (NQ - 1) // 2
"""Strictly lower entries of the full mass factor L."""

MASS_KINDS = ("full", "diagonal")


@dataclasses.dataclass(frozen=True)
class LagrangianWeights:
    """The Warp copy of a ``LagrangianDynamics`` model."""

    mass: MLPWeights
    """Mass network, 18 -> 171 (full) or 18 -> 18 (diagonal)."""
    potential: MLPWeights
    """Potential network V(q), 18 -> 1."""
    force: MLPWeights
    """External/dissipative force network H(q, qdot) on cat([q, qdot]), 36 -> 18."""
    mass_kind: str
    """``"full"`` or ``"diagonal"``."""
    eps: float
    """Diagonal added to the mass matrix."""

    @property
    def max_hidden(self) -> int:
        return max(self.mass.max_hidden, self.potential.max_hidden, self.force.max_hidden)

    @property
    def max_depth(self) -> int:
        return max(len(n.layers) for n in (self.mass, self.potential, self.force)) - 1


def lagrangian_weights_from_torch(mass_net, potential_net, force_net, mass_kind: str, eps: float, device=None):
    """Copy the three networks of a Lagrangian model into :class:`LagrangianWeights`."""
    if mass_kind not in MASS_KINDS:
        raise ValueError(f"mass_kind must be one of {MASS_KINDS}, got {mass_kind!r}")
    mass = mlp_weights_from_torch(mass_net, device)
    expected = NQ + N_LOWER if mass_kind == "full" else NQ
    if mass.dims[0] != NQ or mass.out_dim != expected:
        raise ValueError(f"{mass_kind} mass network must map {NQ} -> {expected}, got {mass.dims}")
    potential = mlp_weights_from_torch(potential_net, device)
    force = mlp_weights_from_torch(force_net, device)
    if potential.dims[0] != NQ or potential.out_dim != 1:
        raise ValueError(f"potential network must map {NQ} -> 1, got {potential.dims}")
    if force.dims[0] != 2 * NQ or force.out_dim != NQ:
        raise ValueError(f"force network must map {2 * NQ} -> {NQ}, got {force.dims}")
    for net in (mass, potential):
        if len(net.layers) < 2:
            raise ValueError("mass and potential networks need at least one hidden layer")
    return LagrangianWeights(mass=mass, potential=potential, force=force, mass_kind=mass_kind, eps=float(eps))


# --------------------------------------------------------------------------------------------
# Kernels


@wp.struct
class InputStats:
    """Input standardisation (mean, std) of the mass, potential and force networks."""

    mass_mean: wp.array[float]
    mass_std: wp.array[float]
    pot_mean: wp.array[float]
    pot_std: wp.array[float]
    force_mean: wp.array[float]
    force_std: wp.array[float]


def input_stats(weights: LagrangianWeights) -> InputStats:
    """The :class:`InputStats` of ``weights`` (views of their arrays, no copies)."""
    st = InputStats()
    st.mass_mean, st.mass_std = weights.mass.in_mean, weights.mass.in_std
    st.pot_mean, st.pot_std = weights.potential.in_mean, weights.potential.in_std
    st.force_mean, st.force_std = weights.force.in_mean, weights.force.in_std
    return st


@wp.func
def store_inputs(
    p: int,
    i: int,
    q: float,
    v: float,
    st: InputStats,
    x_mass_out: wp.array2d(dtype=Any),
    t_mass_out: wp.array2d(dtype=Any),
    x_pot_out: wp.array2d(dtype=Any),
    x_force_out: wp.array2d(dtype=Any),
):
    """Coordinate ``i`` of point ``p`` (q_i, qdot_i) into the three networks' standardised inputs
    (and the mass input's tangent), float32 or float16 (the float16 cuBLAS path's first GEMMs read
    them as they are)."""
    x_mass_out[p, i] = x_mass_out.dtype((q - st.mass_mean[i]) / st.mass_std[i])
    t_mass_out[p, i] = t_mass_out.dtype(v / st.mass_std[i])
    x_pot_out[p, i] = x_pot_out.dtype((q - st.pot_mean[i]) / st.pot_std[i])
    x_force_out[p, i] = x_force_out.dtype((q - st.force_mean[i]) / st.force_std[i])
    x_force_out[p, NQ + i] = x_force_out.dtype((v - st.force_mean[NQ + i]) / st.force_std[NQ + i])


@wp.kernel(enable_backward=False)
def lagrangian_inputs_kernel(
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    st: InputStats,
    # outputs
    x_mass_out: wp.array2d(dtype=Any),
    t_mass_out: wp.array2d(dtype=Any),
    x_pot_out: wp.array2d(dtype=Any),
    x_force_out: wp.array2d(dtype=Any),
):
    """The three networks' standardised inputs (:func:`store_inputs`) of points (q, qdot)."""
    p, i = wp.tid()
    store_inputs(p, i, q_in[p, i], qdot_in[p, i], st, x_mass_out, t_mass_out, x_pot_out, x_force_out)


@wp.func
def _lower(i: int, j: int) -> int:
    """Column of L[i, j] (i > j) in the mass network output."""
    return NQ + i * (i - 1) // 2 + j


@wp.func
def seed_scale(qdot_in: wp.array2d[float], p: int) -> float:
    """The power of two at or above ``1 + |qdot|^2`` that the adjoint seed of ``K = 1/2 v^T M v``
    (quadratic in ``v``) is divided by, and ``dK/dx`` multiplied by afterwards: the reverse pass is
    linear, so its half-precision storage sees O(|M|) values instead of O(|M| |v|^2) ones (which
    overflow float16 at the planner's finite-difference velocities). A power of two, so float32
    results are unchanged bit for bit."""
    c = wp.float32(1.0)
    for i in range(NQ):
        c += qdot_in[p, i] * qdot_in[p, i]
    s = wp.float32(1.0)
    while s < c and s < 1.0e30:
        s *= 2.0
    return s


@wp.func
def _out(o: wp.array2d(dtype=Any), bias: wp.array[float], p: int, m: int) -> float:
    """Mass network output ``m`` of point ``p``: ``o + bias``, with ``o`` the last layer's raw
    product (float32 or float16, ``bias`` the layer's) or its finished output (``bias`` zero)."""
    return wp.float32(o[p, m]) + bias[m]


@wp.kernel(enable_backward=False)
def mass_tangent_w_kernel(
    o_in: wp.array2d(dtype=Any),
    do_in: wp.array2d(dtype=Any),
    bias_in: wp.array[float],
    qdot_in: wp.array2d[float],
    qddot_in: wp.array2d[float],
    with_qddot: int,
    # outputs
    w_out: wp.array2d[float],
    wd_out: wp.array2d[float],
    y_out: wp.array2d[float],
    seed_out: wp.array2d(dtype=Any),
    scale_out: wp.array[float],
):
    """Full mass, first half, one thread per (point, column j), so that neighbouring threads read
    and write neighbouring entries of the point's L rows: ``w = L^T v``, ``wdot = Ldot^T v``, with
    ``with_qddot`` also ``y = L^T qddot`` (for ``M qddot``), and column j of the adjoint seed
    ``dK/dL_ij = v_i w_j`` of ``K = 1/2 v^T M v`` on the network outputs, divided by
    :func:`seed_scale` (written to ``scale_out``). The seed is all that the mass network's
    adjoint needs, so it can start while :func:`mass_tangent_full_kernel` runs beside it.

    The network output is ``o_in + bias_in`` and its tangent ``do_in`` (:func:`_out`)."""
    p, j = wp.tid()
    oj = _out(o_in, bias_in, p, j)
    vj = qdot_in[p, j]
    gj = sigmoid(oj)
    lj = softplus(oj)
    sw = lj * vj
    swd = gj * wp.float32(do_in[p, j]) * vj
    sy = wp.float32(0.0)
    if with_qddot != 0:
        sy = lj * qddot_in[p, j]
    for i in range(NQ):  # rows below j; a fixed trip count, so that the compiler can unroll it
        if i > j:
            m = _lower(i, j)
            vi = qdot_in[p, i]
            lij = _out(o_in, bias_in, p, m)
            sw += lij * vi
            swd += wp.float32(do_in[p, m]) * vi
            if with_qddot != 0:
                sy += lij * qddot_in[p, i]
    w_out[p, j] = sw
    wd_out[p, j] = swd
    if with_qddot != 0:
        y_out[p, j] = sy
    inv = 1.0 / seed_scale(qdot_in, p)
    seed_out[p, j] = seed_out.dtype(vj * sw * gj * inv)
    for i in range(NQ):
        if i > j:
            seed_out[p, _lower(i, j)] = seed_out.dtype(qdot_in[p, i] * sw * inv)
    if j == 0:
        scale_out[p] = 1.0 / inv


@wp.kernel(enable_backward=False)
def mass_tangent_full_kernel(
    o_in: wp.array2d(dtype=Any),
    do_in: wp.array2d(dtype=Any),
    bias_in: wp.array[float],
    w_in: wp.array2d[float],
    wd_in: wp.array2d[float],
    y_in: wp.array2d[float],
    qddot_in: wp.array2d[float],
    with_qddot: int,
    eps: float,
    # outputs
    mdv_out: wp.array2d[float],
    mq_out: wp.array2d[float],
):
    """Full mass, second half, one thread per (point, row i): ``Mdot qdot = Ldot w + L wdot``, and
    with ``with_qddot`` also ``M qddot = L y + eps qddot`` from ``y = L^T qddot`` (the same
    entries of L, read once). Outputs as in :func:`mass_tangent_w_kernel`."""
    p, i = wp.tid()
    oi = _out(o_in, bias_in, p, i)
    li = softplus(oi)
    wi = w_in[p, i]
    acc = sigmoid(oi) * wp.float32(do_in[p, i]) * wi + li * wd_in[p, i]
    mq = wp.float32(0.0)
    if with_qddot != 0:
        mq = li * y_in[p, i] + eps * qddot_in[p, i]
    for j in range(NQ):  # columns left of i (a fixed trip count, as in mass_tangent_w_kernel)
        if j < i:
            m = _lower(i, j)
            lij = _out(o_in, bias_in, p, m)
            acc += wp.float32(do_in[p, m]) * w_in[p, j] + lij * wd_in[p, j]
            if with_qddot != 0:
                mq += lij * y_in[p, j]
    mdv_out[p, i] = acc
    if with_qddot != 0:
        mq_out[p, i] = mq


# the dtypes they launch with, declared so that the module compiles once with all of them: the
# finished float32 output with a float32 or half seed, or the raw products of float16 / float32 GEMMs
for _o, _seed in ((wp.float32, wp.float32), (wp.float32, wp.float16), (wp.float16, wp.float16)):
    wp.overload(mass_tangent_w_kernel, {"o_in": wp.array2d(dtype=_o), "do_in": wp.array2d(dtype=_o),
                                        "seed_out": wp.array2d(dtype=_seed)})  # fmt: skip
for _o in (wp.float32, wp.float16):
    wp.overload(mass_tangent_full_kernel, {"o_in": wp.array2d(dtype=_o), "do_in": wp.array2d(dtype=_o)})


@wp.kernel(enable_backward=False)
def mass_tangent_diagonal_kernel(
    o_in: wp.array2d[float],
    do_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    # outputs
    mdv_out: wp.array2d[float],
    seed_out: wp.array2d(dtype=Any),
    scale_out: wp.array[float],
):
    """Diagonal mass: ``(Mdot v)_i = sigmoid(o_i) do_i v_i``, seed ``1/2 v_i^2 sigmoid(o_i)``
    divided by :func:`seed_scale` (written to ``scale_out``)."""
    p, i = wp.tid()
    scale = seed_scale(qdot_in, p)
    v = qdot_in[p, i]
    g = sigmoid(o_in[p, i])
    mdv_out[p, i] = g * do_in[p, i] * v
    seed_out[p, i] = seed_out.dtype(0.5 * v * v * g / scale)
    if i == 0:
        scale_out[p] = scale


@wp.func
def head_torque(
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
    p: int,
    i: int,
) -> float:
    """``tau_i = M qddot + (Mdot qdot - dK/dq) + dV/dq - H`` at point ``p`` (:func:`inverse_head_kernel`)."""
    mq = wp.float32(0.0)
    if full != 0:
        mq = mq_in[p, i]
    else:
        mq = (softplus(o_in[p, i]) + eps) * qddot_in[p, i]
    c = mdv_in[p, i] - float(gk_in[p, i]) * gk_scale_in[p] / st.mass_std[i]
    return mq + c + float(gv_in[p, i]) / st.pot_std[i] - h_in[p, i]


@wp.kernel(enable_backward=False)
def inverse_head_kernel(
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
    # outputs
    tau_out: wp.array2d[float],
):
    """``tau = M qddot + (Mdot qdot - dK/dq) + dV/dq - H``, one thread per (point, i); for the full
    mass ``mq_in = M qddot`` (from :func:`mass_tangent_full_kernel`), for the diagonal one
    ``M qddot = (softplus(o) + eps) qddot`` here. The adjoints ``gk_in``/``gv_in`` are float32 or
    float16 (as the float16 cuBLAS path's last GEMMs leave them)."""
    p, i = wp.tid()
    tau_out[p, i] = head_torque(o_in, qddot_in, mq_in, mdv_in, gk_in, gk_scale_in, gv_in, h_in, st, full, eps, p, i)


# --------------------------------------------------------------------------------------------
# Workspace and launchers


class _Slots:
    """Views for one network's passes: ``s`` of hidden layer l -> buffer l of ``scratch``; the
    ``h`` ping-pong -> buffers ``depth``, ``depth + 1``, or with ``pairs`` (a :class:`Scratch` of
    two double-size buffers, for a network with a tangent) the first halves of pair 0, 1 and the
    ``t`` (tangent) ping-pong the second halves, so that each layer's primal and tangent inputs
    are one contiguous block."""

    def __init__(self, scratch: Scratch, depth: int, pairs: Scratch | None = None):
        self.scratch, self.depth, self.pairs = scratch, depth, pairs

    def s(self, layer: int, rows: int, cols: int, dtype=wp.float32):
        return self.scratch.view(layer, rows, cols, dtype)

    def h(self, layer: int, rows: int, cols: int, dtype=wp.float32):
        if self.pairs is not None:
            return self.pairs.pair(layer % 2, rows, cols, dtype)[0]
        return self.scratch.view(self.depth + layer % 2, rows, cols, dtype)

    def t(self, layer: int, rows: int, cols: int, dtype=wp.float32):
        if self.pairs is None:
            raise RuntimeError("these slots have no tangent buffers")
        return self.pairs.pair(layer % 2, rows, cols, dtype)[1]


class FusedBuffers:
    """The three networks as :class:`~.fused_mlp.FusedMLP` s and the arrays their kernels read
    and write: float16 inputs, float32 outputs, float16 seeds, all with rows padded to whole
    blocks and widths to the kernels' (the padding stays zero)."""

    def __init__(self, weights: LagrangianWeights, rows: int, shape: FusedShape, device):
        shape = shape.on(device)
        try:
            self.mass, self.potential, self.force = (FusedMLP(n, shape) for n in (weights.mass, weights.potential,
                                                                                   weights.force))  # fmt: skip
        except ValueError as exc:
            raise ValueError(f"the fused path takes mass, potential and force networks of two equal tanh hidden "
                             f"layers: {exc}") from exc  # fmt: skip
        self.mass.check_fits("dual", "vjp")
        self.potential.check_fits("vjp")
        self.force.check_fits("forward")
        padded = self.mass.padded_rows(rows)

        def z(cols, dtype=float):
            return wp.zeros((padded, cols), dtype=dtype, device=device)

        self.x_mass, self.t_mass = z(self.mass.k_in, wp.float16), z(self.mass.k_in, wp.float16)
        self.x_pot, self.x_force = z(self.potential.k_in, wp.float16), z(self.force.k_in, wp.float16)
        self.o, self.do, self.y_mass = z(self.mass.k_out), z(self.mass.k_out), z(self.mass.k_out)
        self.seed = z(self.mass.k_out, wp.float16)
        self.ones, self.y_pot = z(self.potential.k_out, wp.float16), z(self.potential.k_out)
        self.ones[:, :1].fill_(1.0)
        self.gk, self.gv, self.h = z(self.mass.k_in), z(self.potential.k_in), z(self.force.k_out)

    def padded_rows(self, rows: int) -> int:
        return self.mass.padded_rows(rows)


class LagrangianWorkspace:
    """Buffers for evaluating the Lagrangian terms on up to ``rows`` points.

    ``hidden``/``depth`` enlarge the scratch so that other networks (reward, value, policy) can
    be evaluated in it between uses.

    On CUDA devices (unless ``concurrent`` is False) the potential and force networks get their
    own scratch and streams, so that :func:`lagrangian_terms` runs the three networks as
    concurrent branches (of the CUDA graph when captured); on the CPU they share one scratch and
    run in turn.

    With ``fused`` (a :class:`~.fused_mlp.FusedShape`) each network is one launch of the fused
    kernels (:class:`FusedBuffers`, float16 activations in shared memory, float32 sums) whatever
    the ``precision``; the attributes below are then views of their padded arrays (``seed``
    float16).

    Attributes (shape (rows, ...), float32): ``o``/``do`` mass network output and tangent,
    ``seed`` adjoint seed on the mass outputs (divided by :func:`seed_scale`), ``mdv`` = Mdot qdot,
    ``gk`` = dK/dx / ``gk_scale`` (``gk * gk_scale[:, None]`` is dK/dx of the standardised mass
    input; ``gk_scale`` (P,) per point), ``gv`` = dV/dx (standardised potential input), ``h`` = H(q, qdot), ``tau``
    inverse-dynamics result, ``qddot`` forward-dynamics result.
    """

    def __init__(
        self,
        weights: LagrangianWeights,
        rows: int,
        device=None,
        hidden: int = 0,
        depth: int = 0,
        concurrent: bool = True,
        fused: FusedShape | None = None,
    ):
        self.rows = int(rows)
        self.weights = weights
        self._device = wp.get_device(device)
        n_out = weights.mass.out_dim
        depth = max(weights.max_depth, int(depth))
        size = self.rows * max(weights.max_hidden, int(hidden))
        self.scratch = Scratch(max(depth, 2), size, device)  # s of each layer; slots (0, 1) of mlp_forward
        self.depth = depth
        self.mass_slots = _Slots(self.scratch, depth, pairs=Scratch(2, 2 * self.rows * weights.max_hidden, device))
        self.streams = ()
        self.side_stream = None
        """Stream of the work beside a :func:`forward_step` (its ``beside``), on CUDA when concurrent."""
        if self._device.is_cuda and concurrent:
            self.side_stream = wp.Stream(self._device)
            own = self.rows * weights.max_hidden
            self.pot_slots = _Slots(Scratch(weights.max_depth + 2, own, device), weights.max_depth)
            self.force_scratch = Scratch(2, own, device)
            self.streams = (wp.Stream(self._device), wp.Stream(self._device))
        else:
            self.pot_slots = self.mass_slots
            self.force_scratch = self.scratch

        def z(cols):
            return wp.zeros((self.rows, cols), dtype=float, device=device)

        self._mass_inputs = Scratch(1, 2 * self.rows * NQ, device)  # x and its tangent, adjacent
        self.x_pot = z(NQ)
        self.x_force = z(2 * NQ)
        self.o, self.do, self.seed = z(n_out), z(n_out), z(n_out)
        self.zero_bias = wp.zeros(n_out, dtype=float, device=device)
        """Bias the tangent kernels add to ``o``, which already includes the layer's."""
        self.mdv, self.gk, self.gv, self.h = z(NQ), z(NQ), z(NQ), z(NQ)
        self.gk_scale = wp.ones(self.rows, dtype=float, device=device)
        self.w, self.wd, self.y, self.mq = z(NQ), z(NQ), z(NQ), z(NQ)
        self.tau, self.qddot = z(NQ), z(NQ)
        self.ones = wp.ones((self.rows, 1), dtype=float, device=device)
        self.stats = input_stats(weights)
        """The three networks' input standardisation (:class:`InputStats`)."""
        self._system = None  # (M, rhs) of the block solve, allocated on first use
        self._padded_buffers = {}  # (name, dtype) -> zero buffer with 16-byte rows (see _padded)
        self.fused = None if fused is None else FusedBuffers(weights, self.rows, fused, device)
        """The fused path's networks and arrays (:class:`FusedBuffers`), or None."""
        if self.fused is not None:  # the terms as views of the fused kernels' arrays
            f, r = self.fused, self.rows
            self.o, self.do, self.seed = f.o[:r, :n_out], f.do[:r, :n_out], f.seed[:r, :n_out]
            self.gk, self.gv, self.h = f.gk[:r, :NQ], f.gv[:r, :NQ], f.h[:r, :NQ]

    def seed_view(self, rows: int, dtype, padded: bool = False):
        """``seed[:rows]`` as ``dtype`` (float16 unpadded: the first half of the buffer's bytes);
        ``padded`` seeds (the cuBLAS path's) live in a zero buffer of their own with rows padded to
        16 bytes (:func:`~.dense_cublas.zero_padded_view`), which the adjoint's first GEMM reads as
        is."""
        if dtype not in (wp.float32, wp.float16):
            raise TypeError(f"seeds are float32 or float16, got {dtype.__name__}")
        cols = self.seed.shape[1]
        if padded:
            return dense_cublas.zero_padded_view(self._padded("seed", cols, dtype), rows, cols)
        if dtype == wp.float32:
            return self.seed[:rows]
        view = wp.array(ptr=self.seed.ptr, dtype=dtype, shape=(rows, cols), device=self._device, copy=False)
        view._ref = self.seed
        return view

    def ones_view(self, rows: int, dtype, padded: bool = False):
        """The potential's unit adjoint seed ``(rows, 1)``: ``ones[:rows]`` (float32), or with
        ``padded`` a :func:`~.dense_cublas.zero_padded_view` of ``dtype``."""
        if not padded:
            return self.ones[:rows]
        buf = self._padded("ones", 1, dtype)
        return dense_cublas.zero_padded_view(buf, rows, 1)

    def _padded(self, name: str, cols: int, dtype, rows: int | None = None) -> wp.array2d:
        """Zero buffer ``name`` of ``rows`` (default: the workspace's) x ``cols`` padded to 16-byte
        rows, made on first use (the ``ones`` seed gets its first column set to one)."""
        key = (name, dtype)
        buf = self._padded_buffers.get(key)
        if buf is None:
            width = dense_cublas.aligned_width(cols, dtype)
            buf = wp.zeros((self.rows if rows is None else rows, width), dtype=dtype, device=self._device)
            if name == "ones":
                buf[:, :1].fill_(1.0)
            self._padded_buffers[key] = buf
        return buf

    def inputs(self, rows: int, dtype, padded: bool = False):
        """``(x_mass, t_mass, x_pot, x_force)`` of ``rows`` points, ``t_mass`` right after
        ``x_mass`` in memory (one GEMM multiplies both). Unpadded: float32 arrays. ``padded``
        (the cuBLAS path, :func:`~.mlp.on_cublas`): :func:`~.dense_cublas.zero_padded_view` s
        of ``dtype`` (float32 or float16), which its first GEMMs read without a copy."""
        if not padded:
            if dtype != wp.float32:
                raise TypeError(f"unpadded network inputs are float32, got {dtype.__name__}")
            x_mass, t_mass = self._mass_inputs.pair(0, rows, NQ)
            return x_mass, t_mass, self.x_pot[:rows], self.x_force[:rows]
        bufs = (self._padded("x_mass", NQ, dtype, 2 * self.rows), self._padded("x_pot", NQ, dtype),
                self._padded("x_force", 2 * NQ, dtype))  # fmt: skip
        mass, pot, force = bufs
        return (
            dense_cublas.zero_padded_view(mass, rows, NQ),
            dense_cublas.zero_padded_view(mass, rows, NQ, start=rows),
            dense_cublas.zero_padded_view(pot, rows, NQ),
            dense_cublas.zero_padded_view(force, rows, 2 * NQ),
        )

    def point_inputs(self, rows: int, precision: str):
        """The :meth:`inputs` that :func:`lagrangian_terms` reads for ``rows`` points at this
        precision (where a caller writes them itself, see ``inputs_ready``); on the fused path
        float16 views of :class:`FusedBuffers`' inputs."""
        if self.fused is not None:
            f = self.fused
            return f.x_mass[:rows, :NQ], f.t_mass[:rows, :NQ], f.x_pot[:rows, :NQ], f.x_force[:rows, : 2 * NQ]
        return self.inputs(rows, hidden_dtype(precision, rows), on_cublas(rows))

    def system(self, rows: int):
        """``(M, rhs)`` buffers of the block solve, views of (rows, 18, 18) and (rows, 18)."""
        if self._system is None:
            self._system = (
                wp.zeros((self.rows, NQ, NQ), dtype=float, device=self._device),
                wp.zeros((self.rows, NQ), dtype=float, device=self._device),
            )
        return self._system[0][:rows], self._system[1][:rows]


class StreamBranch:
    """Launches inside run on ``stream`` (forked from the current stream) when one is given."""

    def __init__(self, stream):
        self.scope = wp.ScopedStream(stream, sync_enter=True) if stream is not None else None

    def __enter__(self):
        if self.scope is not None:
            self.scope.__enter__()

    def __exit__(self, *exc):
        if self.scope is not None:
            self.scope.__exit__(*exc)


def lagrangian_terms(
    ws: LagrangianWorkspace,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    *,
    precision: str = "tf32",
    qddot: wp.array2d[float] | None = None,
    inputs_ready: bool = False,
    hidden_adjoints: bool = False,
) -> tuple[wp.array2d, wp.array2d]:
    """Fill ``ws.o``, ``ws.mdv``, ``ws.gk``, ``ws.gv`` and ``ws.h`` for points (q, qdot) of shape (P, 18);
    with ``qddot`` (full mass) also ``ws.y = L^T qddot`` (in the kernel that computes ``L^T qdot``)
    and ``ws.mq = M qddot``. With ``qddot``, the full mass and cuBLAS products, ``ws.o``/``ws.do``
    are not written: the tangent kernels read the output layer's raw products.

    ``inputs_ready``: the caller has already written the networks' standardised inputs into
    :meth:`LagrangianWorkspace.point_inputs` (as :func:`store_inputs` does), so that no launch
    here does. ``hidden_adjoints``: ``dK/dx`` and ``dV/dx`` stay in the hidden dtype (half on the
    float16 cuBLAS path, in zero-padded rows that the last GEMMs write in place; otherwise
    ``ws.gk``/``ws.gv``). Returns the ``(gk, gv)`` views written. On the fused path
    (:class:`FusedBuffers`) ``precision`` and ``hidden_adjoints`` do not apply."""
    w = ws.weights
    rows = q.shape[0]
    if rows > ws.rows or q.shape[1] != NQ or qdot.shape != q.shape:
        raise ValueError(f"q, qdot must be (P <= {ws.rows}, {NQ}); got {q.shape}, {qdot.shape}")
    if ws.fused is not None:
        return _fused_terms(ws, q, qdot, qddot, inputs_ready)
    hd = hidden_dtype(precision, rows)  # hidden activations, tangents and adjoints
    padded = on_cublas(rows)  # inputs and seeds in zero-padded rows, read by the first GEMMs as they are
    x_mass, t_mass, x_pot, x_force = ws.point_inputs(rows, precision)
    gk, gv = ws.gk[:rows], ws.gv[:rows]
    if hidden_adjoints and padded and hd == wp.float16:
        gk = dense_cublas.zero_padded_view(ws._padded("gk", NQ, hd), rows, NQ)
        gv = dense_cublas.zero_padded_view(ws._padded("gv", NQ, hd), rows, NQ)
    o, do, seed = ws.o[:rows], ws.do[:rows], ws.seed[:rows]
    if not inputs_ready:
        wp.launch(lagrangian_inputs_kernel, dim=(rows, NQ), inputs=[q, qdot, ws.stats],
                  outputs=[x_mass, t_mass, x_pot, x_force], device=q.device)  # fmt: skip
    pot_stream, force_stream = ws.streams if ws.streams else (None, None)
    # potential network (own branch): hidden forward storing act', then the adjoint of V from a unit seed
    with StreamBranch(pot_stream):
        net, slots = w.potential, ws.pot_slots
        h = x_pot
        for li, layer in enumerate(net.layers[:-1]):
            dims = (net.dims[li], net.dims[li + 1])
            hn, sn = slots.h(li, rows, dims[1], hd), slots.s(li, rows, dims[1], hd)
            dense_forward(layer, dims, net.activation, h, hn, sn, precision=precision, temps=slots.scratch)
            h = hn
        _reverse(net, slots, ws.ones_view(rows, hd, padded), gv, precision, hd)
    # force network (own branch)
    with StreamBranch(force_stream):
        mlp_forward(w.force, x_force, ws.h[:rows], ws.force_scratch, precision=precision)
    # mass network on the current stream: primal + tangent along qdot, Mdot qdot, adjoint of K
    net, slots = w.mass, ws.mass_slots
    n = len(net.layers)
    h, t = x_mass, t_mass
    full = w.mass_kind == "full"
    # inverse dynamics with the full mass on cuBLAS: the tangent kernels read the output layer's raw
    # products and add its bias (no epilogue launch; ws.o / ws.do are then not written)
    raw = full and qddot is not None and on_cublas(rows)
    o_src, do_src, bias = o, do, ws.zero_bias
    for li, layer in enumerate(net.layers):
        dims = (net.dims[li], net.dims[li + 1])
        if li == n - 1 and raw:
            o_src, do_src = dense_cublas.dual_products(layer, h, t, precision, slots.scratch)
            bias = layer.bias
        elif li == n - 1:
            dense_dual(layer, dims, "linear", h, t, o, seed, do, precision=precision, temps=slots.scratch)
        else:
            hn, sn, tn = (v(li, rows, dims[1], hd) for v in (slots.h, slots.s, slots.t))
            dense_dual(layer, dims, net.activation, h, t, hn, sn, tn, precision=precision, temps=slots.scratch)
            h, t = hn, tn
    seed_h = ws.seed_view(rows, hd, padded)  # the seed in the hidden dtype: the adjoint's first GEMM reads it as is
    _mass_tangents(ws, o_src, do_src, bias, qdot, qddot, seed_h)
    _reverse(net, slots, seed_h, gk, precision, hd)
    _join_branches(ws)
    return gk, gv


def _mass_tangents(ws: LagrangianWorkspace, o, do, bias, qdot, qddot, seed) -> None:
    """From the mass network's output ``o + bias`` and tangent ``do``: ``ws.mdv`` (and with
    ``qddot`` and the full mass ``ws.mq``), the adjoint ``seed`` and ``ws.gk_scale``."""
    rows, dev = qdot.shape[0], qdot.device
    if ws.weights.mass_kind == "full":
        wv, wdv, y = ws.w[:rows], ws.wd[:rows], ws.y[:rows]
        with_qddot = int(qddot is not None)
        qdd = qdot if qddot is None else qddot  # (an unread stand-in without qddot)
        wp.launch(mass_tangent_w_kernel, dim=(rows, NQ), inputs=[o, do, bias, qdot, qdd, with_qddot],
                  outputs=[wv, wdv, y, seed, ws.gk_scale[:rows]], device=dev)  # fmt: skip
        # Mdot qdot and M qddot on the force branch (done by now), beside the adjoint, which needs only the seed
        with StreamBranch(ws.streams[1] if ws.streams else None):
            wp.launch(mass_tangent_full_kernel, dim=(rows, NQ),
                      inputs=[o, do, bias, wv, wdv, y, qdd, with_qddot, ws.weights.eps],
                      outputs=[ws.mdv[:rows], ws.mq[:rows]], device=dev)  # fmt: skip
    else:
        wp.launch(mass_tangent_diagonal_kernel, dim=(rows, NQ), inputs=[o, do, qdot],
                  outputs=[ws.mdv[:rows], seed, ws.gk_scale[:rows]], device=dev)  # fmt: skip


def _join_branches(ws: LagrangianWorkspace) -> None:
    for stream in ws.streams:
        wp.get_stream(ws._device).wait_stream(stream)


def _fused_terms(ws: LagrangianWorkspace, q, qdot, qddot, inputs_ready: bool):
    """:func:`lagrangian_terms` on the fused kernels: the potential's reverse mode and the force
    network's forward pass on their branches, the mass network's forward mode, the tangent
    kernels, then its reverse mode from their seed (which recomputes its forward pass)."""
    f, rows = ws.fused, q.shape[0]
    p = f.padded_rows(rows)
    if not inputs_ready:
        wp.launch(lagrangian_inputs_kernel, dim=(rows, NQ), inputs=[q, qdot, ws.stats],
                  outputs=list(ws.point_inputs(rows, "float16")), device=q.device)  # fmt: skip
    pot_stream, force_stream = ws.streams if ws.streams else (None, None)
    with StreamBranch(pot_stream):
        f.potential.vjp(f.x_pot[:p], f.ones[:p], f.y_pot[:p], f.gv[:p])
    with StreamBranch(force_stream):
        f.force.forward(f.x_force[:p], f.h[:p])
    f.mass.dual(f.x_mass[:p], f.t_mass[:p], f.o[:p], f.do[:p])
    _mass_tangents(ws, ws.o[:rows], ws.do[:rows], ws.zero_bias, qdot, qddot, ws.seed[:rows])
    f.mass.vjp(f.x_mass[:p], f.seed[:p], f.y_mass[:p], f.gk[:p])
    _join_branches(ws)
    return ws.gk[:rows], ws.gv[:rows]


def _reverse(net: MLPWeights, slots: _Slots, seed, g_x, precision: str, dtype) -> None:
    """Adjoint from the network output seed (P, out) to its standardised input (P, in), the
    hidden adjoints stored as ``dtype``."""
    rows = seed.shape[0]
    g = seed
    for li in range(len(net.layers) - 1, -1, -1):
        dims = (net.dims[li], net.dims[li + 1])
        if li == 0:
            dense_reverse(net.layers[li], dims, g, g_x, precision=precision, temps=slots.scratch)
        else:
            gn = slots.h(li, rows, dims[0], dtype)
            s_prev = slots.s(li - 1, rows, dims[0], dtype)
            dense_reverse(net.layers[li], dims, g, gn, s_prev, precision=precision, temps=slots.scratch)
            g = gn


def inverse_terms(
    ws: LagrangianWorkspace,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    qddot: wp.array2d[float],
    *,
    precision: str = "tf32",
    inputs_ready: bool = False,
) -> list:
    """Everything of :func:`inverse_dynamics` but its last launch: the terms of ``tau``, returned
    as the inputs of :func:`inverse_head_kernel` (and of :func:`head_torque`, for a kernel that
    computes the torques where it needs them)."""
    if qddot.shape != q.shape:
        raise ValueError(f"qddot must have the shape of q {q.shape}, got {qddot.shape}")
    rows = q.shape[0]
    # also ws.y = L^T qddot (full mass)
    gk, gv = lagrangian_terms(ws, q, qdot, precision=precision, qddot=qddot, inputs_ready=inputs_ready,
                              hidden_adjoints=True)  # fmt: skip
    w = ws.weights
    terms = [ws.o[:rows], qddot, ws.mq[:rows], ws.mdv[:rows], gk, ws.gk_scale[:rows], gv, ws.h[:rows], ws.stats]
    return terms + [int(w.mass_kind == "full"), w.eps]


def inverse_dynamics(
    ws: LagrangianWorkspace,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    qddot: wp.array2d[float],
    *,
    precision: str = "tf32",
    inputs_ready: bool = False,
) -> wp.array2d[float]:
    """``tau = M qddot + C qdot + G - H`` for (P, 18) points; returns the view ``ws.tau[:P]``.

    ``inputs_ready``: as in :func:`lagrangian_terms`."""
    terms = inverse_terms(ws, q, qdot, qddot, precision=precision, inputs_ready=inputs_ready)
    tau = ws.tau[: q.shape[0]]
    wp.launch(inverse_head_kernel, dim=tau.shape, inputs=terms, outputs=[tau], device=q.device)
    return tau
