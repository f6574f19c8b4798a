"""Lagrangian (DeLaN) dynamics terms, inverse and forward dynamics, batched over points.

For points ``(q, qdot)`` (rows of (P, 18) arrays) this module evaluates, with the networks of
:mod:`pepc_warp.models.lagrangian` copied into :class:`LagrangianWeights`:

- the mass network and its tangent along ``qdot`` (forward mode), giving ``Mdot qdot``;
- the adjoint of ``K = 1/2 qdot^T M(q) qdot`` through the mass network, giving ``dK/dq``;
- the adjoint of the potential network, giving ``G = dV/dq``;
- the force network ``H(q, qdot)``;

so that ``c = C(q, qdot) qdot = Mdot qdot - dK/dq`` and

- inverse dynamics: ``tau = M qddot + c + G - H`` (:func:`inverse_dynamics`);
- forward dynamics (paper eq. 3): ``qddot = M^-1 (B u + H - c - G)`` with a per-point Cholesky
  solve of the full mass matrix (or a division for the diagonal one), then
  ``q' = q + qdot dt + qddot dt^2``, ``qdot' = qdot + qddot dt`` (:func:`forward_step`).

Mass matrix: ``full`` takes the first 18 outputs as ``diag(L)`` through softplus and the next 153
as the strictly lower entries of ``L`` in ``torch.tril_indices(18, 18, -1)`` order, with
``M = L L^T + eps I``; ``diagonal`` takes ``M_ii = softplus(out_i) + eps``.
"""

from __future__ import annotations

import dataclasses

import warp as wp

from .mlp import (
    MLPWeights,
    Scratch,
    dense_dual,
    dense_forward,
    dense_reverse,
    mlp_forward,
    mlp_weights_from_torch,
    sigmoid,
    softplus,
)

NQ = 18
"""Generalised coordinates (base position 3, roll-pitch-yaw 3, joints 12)."""
NU = 12
"""Actuated joints; ``B u = [0_6, u]``."""
NROOT = NQ - NU
"""Unactuated root coordinates; ``tau[:6]`` is the root force."""
N_LOWER = NQ * (NQ - 1) // 2
"""Strictly lower entries of the full mass factor L."""

MASS_KINDS = ("full", "diagonal")

vec18 = wp.types.vector(length=NQ, dtype=float)
mat18 = wp.types.matrix(shape=(NQ, NQ), dtype=float)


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


@wp.kernel(enable_backward=False)
def lagrangian_inputs_kernel(
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    mass_mean_in: wp.array[float],
    mass_std_in: wp.array[float],
    pot_mean_in: wp.array[float],
    pot_std_in: wp.array[float],
    force_mean_in: wp.array[float],
    force_std_in: wp.array[float],
    # outputs
    x_mass_out: wp.array2d[float],
    t_mass_out: wp.array2d[float],
    x_pot_out: wp.array2d[float],
    x_force_out: wp.array2d[float],
):
    p, i = wp.tid()
    q = q_in[p, i]
    v = qdot_in[p, i]
    x_mass_out[p, i] = (q - mass_mean_in[i]) / mass_std_in[i]
    t_mass_out[p, i] = v / mass_std_in[i]
    x_pot_out[p, i] = (q - pot_mean_in[i]) / pot_std_in[i]
    x_force_out[p, i] = (q - force_mean_in[i]) / force_std_in[i]
    x_force_out[p, NQ + i] = (v - force_mean_in[NQ + i]) / force_std_in[NQ + i]


@wp.func
def _lower(i: int, j: int) -> int:
    """Column of L[i, j] (i > j) in the mass network output."""
    return NQ + i * (i - 1) // 2 + j


@wp.func
def _load18(a: wp.array2d[float], p: int) -> vec18:
    v = vec18()
    for i in range(NQ):
        v[i] = a[p, i]
    return v


@wp.func
def _lt_times(o: wp.array2d[float], p: int, x: vec18) -> vec18:
    """``L^T x`` of the full factor."""
    y = vec18()
    for j in range(NQ):
        acc = softplus(o[p, j]) * x[j]
        for i in range(j + 1, NQ):
            acc += o[p, _lower(i, j)] * x[i]
        y[j] = acc
    return y


@wp.func
def _l_times(o: wp.array2d[float], p: int, x: vec18) -> vec18:
    """``L x`` of the full factor."""
    y = vec18()
    for i in range(NQ):
        acc = softplus(o[p, i]) * x[i]
        for j in range(i):
            acc += o[p, _lower(i, j)] * x[j]
        y[i] = acc
    return y


@wp.func
def mass_times(o: wp.array2d[float], p: int, full: int, eps: float, x: vec18) -> vec18:
    """``M(q_p) x`` from the mass network output row ``p``."""
    if full != 0:
        return _l_times(o, p, _lt_times(o, p, x)) + eps * x
    y = vec18()
    for i in range(NQ):
        y[i] = (softplus(o[p, i]) + eps) * x[i]
    return y


@wp.kernel(enable_backward=False)
def mass_tangent_full_kernel(
    o_in: wp.array2d[float],
    do_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    # outputs
    mdv_out: wp.array2d[float],
    seed_out: wp.array2d[float],
):
    """``Mdot qdot = Ldot w + L wdot`` (w = L^T v, wdot = Ldot^T v) and the adjoint seed
    ``dK/dL_ij = v_i w_j`` of ``K = 1/2 v^T M v`` on the network outputs."""
    p = wp.tid()
    v = _load18(qdot_in, p)
    w = vec18()
    wd = vec18()
    for j in range(NQ):
        oj = o_in[p, j]
        sw = softplus(oj) * v[j]
        swd = sigmoid(oj) * do_in[p, j] * v[j]
        for i in range(j + 1, NQ):
            m = _lower(i, j)
            sw += o_in[p, m] * v[i]
            swd += do_in[p, m] * v[i]
        w[j] = sw
        wd[j] = swd
    for i in range(NQ):
        oi = o_in[p, i]
        gi = sigmoid(oi)
        acc = gi * do_in[p, i] * w[i] + softplus(oi) * wd[i]
        seed_out[p, i] = v[i] * w[i] * gi
        for j in range(i):
            m = _lower(i, j)
            acc += do_in[p, m] * w[j] + o_in[p, m] * wd[j]
            seed_out[p, m] = v[i] * w[j]
        mdv_out[p, i] = acc


@wp.kernel(enable_backward=False)
def mass_tangent_diagonal_kernel(
    o_in: wp.array2d[float],
    do_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    # outputs
    mdv_out: wp.array2d[float],
    seed_out: wp.array2d[float],
):
    """Diagonal mass: ``(Mdot v)_i = sigmoid(o_i) do_i v_i``, seed ``1/2 v_i^2 sigmoid(o_i)``."""
    p, i = wp.tid()
    v = qdot_in[p, i]
    g = sigmoid(o_in[p, i])
    mdv_out[p, i] = g * do_in[p, i] * v
    seed_out[p, i] = 0.5 * v * v * g


@wp.kernel(enable_backward=False)
def inverse_head_kernel(
    o_in: wp.array2d[float],
    qddot_in: wp.array2d[float],
    mdv_in: wp.array2d[float],
    gk_in: wp.array2d[float],
    gv_in: wp.array2d[float],
    h_in: wp.array2d[float],
    mass_std_in: wp.array[float],
    pot_std_in: wp.array[float],
    full: int,
    eps: float,
    # outputs
    tau_out: wp.array2d[float],
):
    """``tau = M qddot + (Mdot qdot - dK/dq) + dV/dq - H``."""
    p = wp.tid()
    mq = mass_times(o_in, p, full, eps, _load18(qddot_in, p))
    for i in range(NQ):
        c = mdv_in[p, i] - gk_in[p, i] / mass_std_in[i]
        tau_out[p, i] = mq[i] + c + gv_in[p, i] / pot_std_in[i] - h_in[p, i]


@wp.func
def _cholesky_solve(a: mat18, b: vec18) -> vec18:
    """Solve ``a x = b`` for SPD ``a`` (in-register Cholesky, lower factor)."""
    for j in range(NQ):
        d = a[j, j]
        for k in range(j):
            d -= a[j, k] * a[j, k]
        d = wp.sqrt(wp.max(d, 1.0e-20))
        a[j, j] = d
        for i in range(j + 1, NQ):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s / d
    y = vec18()
    for i in range(NQ):
        s = b[i]
        for k in range(i):
            s -= a[i, k] * y[k]
        y[i] = s / a[i, i]
    x = vec18()
    for ii in range(NQ):
        i = NQ - 1 - ii
        s = y[i]
        for k in range(i + 1, NQ):
            s -= a[k, i] * x[k]
        x[i] = s / a[i, i]
    return x


@wp.kernel(enable_backward=False)
def forward_head_kernel(
    o_in: wp.array2d[float],
    q_in: wp.array2d[float],
    qdot_in: wp.array2d[float],
    u_in: wp.array2d[float],
    mdv_in: wp.array2d[float],
    gk_in: wp.array2d[float],
    gv_in: wp.array2d[float],
    h_in: wp.array2d[float],
    mass_std_in: wp.array[float],
    pot_std_in: wp.array[float],
    full: int,
    eps: float,
    dt: float,
    # outputs
    qddot_out: wp.array2d[float],
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
):
    """``qddot = M^-1 (B u + H - c - G)`` and the semi-implicit step of paper eq. 3.

    ``q_out``/``qdot_out`` may alias ``q_in``/``qdot_in`` (each thread owns its row)."""
    p = wp.tid()
    rhs = vec18()
    for i in range(NQ):
        bu = wp.float32(0.0)
        if i >= NROOT:
            bu = u_in[p, i - NROOT]
        c = mdv_in[p, i] - gk_in[p, i] / mass_std_in[i]
        rhs[i] = bu + h_in[p, i] - c - gv_in[p, i] / pot_std_in[i]
    qdd = vec18()
    if full != 0:
        m = mat18()
        for i in range(NQ):
            for j in range(i + 1):
                # (L L^T)_ij = sum_k<=j L_ik L_jk
                acc = wp.float32(0.0)
                for k in range(j + 1):
                    lik = wp.float32(0.0)
                    ljk = wp.float32(0.0)
                    if k == i:
                        lik = softplus(o_in[p, i])
                    else:
                        lik = o_in[p, _lower(i, k)]
                    if k == j:
                        ljk = softplus(o_in[p, j])
                    else:
                        ljk = o_in[p, _lower(j, k)]
                    acc += lik * ljk
                m[i, j] = acc
                m[j, i] = acc
            m[i, i] = m[i, i] + eps
        qdd = _cholesky_solve(m, rhs)
    else:
        for i in range(NQ):
            qdd[i] = rhs[i] / (softplus(o_in[p, i]) + eps)
    for i in range(NQ):
        q = q_in[p, i]
        v = qdot_in[p, i]
        qddot_out[p, i] = qdd[i]
        q_out[p, i] = q + v * dt + qdd[i] * dt * dt
        qdot_out[p, i] = v + qdd[i] * dt


# --------------------------------------------------------------------------------------------
# Workspace and launchers


class LagrangianWorkspace:
    """Buffers for evaluating the Lagrangian terms on up to ``rows`` points.

    ``hidden``/``depth`` enlarge the scratch so that other networks (reward, value, policy) can
    be evaluated in it between uses.

    Attributes (shape (rows, ...), float32): ``o``/``do`` mass network output and tangent,
    ``seed`` adjoint seed on the mass outputs, ``mdv`` = Mdot qdot, ``gk`` = dK/dx (standardised
    mass input), ``gv`` = dV/dx (standardised potential input), ``h`` = H(q, qdot), ``tau``
    inverse-dynamics result, ``qddot`` forward-dynamics result.
    """

    def __init__(self, weights: LagrangianWeights, rows: int, device=None, hidden: int = 0, depth: int = 0):
        self.rows = int(rows)
        self.weights = weights
        n_out = weights.mass.out_dim
        depth = max(weights.max_depth, int(depth))
        self.scratch = Scratch(depth + 4, self.rows * max(weights.max_hidden, int(hidden)), device)
        self.depth = depth

        def z(cols):
            return wp.zeros((self.rows, cols), dtype=float, device=device)

        self.x_mass, self.t_mass, self.x_pot = z(NQ), z(NQ), z(NQ)
        self.x_force = z(2 * NQ)
        self.o, self.do, self.seed = z(n_out), z(n_out), z(n_out)
        self.mdv, self.gk, self.gv, self.h = z(NQ), z(NQ), z(NQ), z(NQ)
        self.tau, self.qddot = z(NQ), z(NQ)
        self.ones = wp.ones((self.rows, 1), dtype=float, device=device)

    # slots: s of hidden layer l -> l; h ping-pong -> depth, depth + 1; t ping-pong -> depth + 2, + 3
    def _s(self, layer: int, rows: int, cols: int):
        return self.scratch.view(layer, rows, cols)

    def _h(self, layer: int, rows: int, cols: int):
        return self.scratch.view(self.depth + layer % 2, rows, cols)

    def _t(self, layer: int, rows: int, cols: int):
        return self.scratch.view(self.depth + 2 + layer % 2, rows, cols)


def lagrangian_terms(
    ws: LagrangianWorkspace, q: wp.array2d[float], qdot: wp.array2d[float], precision: str = "float32"
) -> None:
    """Fill ``ws.o``, ``ws.mdv``, ``ws.gk``, ``ws.gv`` and ``ws.h`` for points (q, qdot) of shape (P, 18)."""
    w = ws.weights
    rows = q.shape[0]
    if rows > ws.rows or q.shape[1] != NQ or qdot.shape != q.shape:
        raise ValueError(f"q, qdot must be (P <= {ws.rows}, {NQ}); got {q.shape}, {qdot.shape}")
    x_mass, t_mass, x_pot = ws.x_mass[:rows], ws.t_mass[:rows], ws.x_pot[:rows]
    x_force = ws.x_force[:rows]
    o, do, seed = ws.o[:rows], ws.do[:rows], ws.seed[:rows]
    wp.launch(
        lagrangian_inputs_kernel,
        dim=(rows, NQ),
        inputs=[q, qdot, w.mass.in_mean, w.mass.in_std, w.potential.in_mean, w.potential.in_std]
        + [w.force.in_mean, w.force.in_std],
        outputs=[x_mass, t_mass, x_pot, x_force],
        device=q.device,
    )
    # mass network: primal + tangent along qdot
    net = w.mass
    n = len(net.layers)
    h, t = x_mass, t_mass
    for li, layer in enumerate(net.layers):
        dims = (net.dims[li], net.dims[li + 1])
        if li == n - 1:
            dense_dual(layer, dims, "linear", h, t, o, seed, do, precision=precision)
        else:
            hn, sn, tn = ws._h(li, rows, dims[1]), ws._s(li, rows, dims[1]), ws._t(li, rows, dims[1])
            dense_dual(layer, dims, net.activation, h, t, hn, sn, tn, precision=precision)
            h, t = hn, tn
    kernel = mass_tangent_full_kernel if w.mass_kind == "full" else mass_tangent_diagonal_kernel
    wp.launch(
        kernel,
        dim=rows if w.mass_kind == "full" else (rows, NQ),
        inputs=[o, do, qdot],
        outputs=[ws.mdv[:rows], seed],
        device=q.device,
    )
    _reverse(net, ws, seed, ws.gk[:rows], precision)
    # potential network: hidden forward storing act', then the adjoint of V from a unit seed
    net = w.potential
    h = x_pot
    for li, layer in enumerate(net.layers[:-1]):
        dims = (net.dims[li], net.dims[li + 1])
        hn, sn = ws._h(li, rows, dims[1]), ws._s(li, rows, dims[1])
        dense_forward(layer, dims, net.activation, h, hn, sn, precision=precision)
        h = hn
    _reverse(net, ws, ws.ones[:rows], ws.gv[:rows], precision)
    # force network
    mlp_forward(w.force, x_force, ws.h[:rows], ws.scratch, slots=(ws.depth, ws.depth + 1), precision=precision)


def _reverse(net: MLPWeights, ws: LagrangianWorkspace, seed, g_x, precision: str) -> None:
    """Adjoint from the network output seed (P, out) to its standardised input (P, in)."""
    rows = seed.shape[0]
    g = seed
    for li in range(len(net.layers) - 1, -1, -1):
        dims = (net.dims[li], net.dims[li + 1])
        if li == 0:
            dense_reverse(net.layers[li], dims, g, g_x, precision=precision)
        else:
            gn = ws._h(li, rows, dims[0])
            dense_reverse(net.layers[li], dims, g, gn, ws._s(li - 1, rows, dims[0]), precision=precision)
            g = gn


def inverse_dynamics(
    ws: LagrangianWorkspace,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    qddot: wp.array2d[float],
    precision: str = "float32",
) -> wp.array2d[float]:
    """``tau = M qddot + C qdot + G - H`` for (P, 18) points; returns the view ``ws.tau[:P]``."""
    lagrangian_terms(ws, q, qdot, precision)
    rows = q.shape[0]
    w = ws.weights
    tau = ws.tau[:rows]
    wp.launch(
        inverse_head_kernel,
        dim=rows,
        inputs=[ws.o[:rows], qddot, ws.mdv[:rows], ws.gk[:rows], ws.gv[:rows], ws.h[:rows]]
        + [w.mass.in_std, w.potential.in_std, int(w.mass_kind == "full"), w.eps],
        outputs=[tau],
        device=q.device,
    )
    return tau


def forward_step(
    ws: LagrangianWorkspace,
    q: wp.array2d[float],
    qdot: wp.array2d[float],
    u: wp.array2d[float],
    dt: float,
    q_out: wp.array2d[float],
    qdot_out: wp.array2d[float],
    precision: str = "float32",
) -> wp.array2d[float]:
    """One step of paper eq. 3 from (q, qdot) (P, 18) under joint torques u (P, 12).

    Writes the next state into ``q_out``/``qdot_out`` (which may be ``q``/``qdot``) and returns
    the view ``ws.qddot[:P]``."""
    if u.shape != (q.shape[0], NU):
        raise ValueError(f"u must have shape {(q.shape[0], NU)}, got {u.shape}")
    lagrangian_terms(ws, q, qdot, precision)
    rows = q.shape[0]
    w = ws.weights
    qddot = ws.qddot[:rows]
    wp.launch(
        forward_head_kernel,
        dim=rows,
        inputs=[ws.o[:rows], q, qdot, u, ws.mdv[:rows], ws.gk[:rows], ws.gv[:rows], ws.h[:rows]]
        + [w.mass.in_std, w.potential.in_std, int(w.mass_kind == "full"), w.eps, float(dt)],
        outputs=[qddot, q_out, qdot_out],
        device=q.device,
    )
    return qddot
