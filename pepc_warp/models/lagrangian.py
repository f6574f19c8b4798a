"""Lagrangian dynamics networks (paper section III-A; DeLaN and LNN baselines of section IV).

The equations of motion in generalized coordinates ``q`` (nq), velocities ``qdot = dq/dt``::

    M(q) qddot + C(q, qdot) qdot + G(q) = B u + H(q, qdot)

with three networks: ``mass_net`` (q -> the mass matrix M, SPD by construction), ``potential_net``
(q -> V, G = dV/dq) and ``force_net`` ((q, qdot) -> the external / contact generalized force H).
``B u = cat([zeros(nq - nu), u])``: the first ``nq - nu`` coordinates (the floating base of the
Go1) are unactuated.

Mass structures (the ``mass`` field of :class:`LagrangianConfig`):

* ``"full"``: ``mass_net`` has ``nq + nq (nq - 1) / 2`` outputs; the first ``nq`` give the
  diagonal of a lower-triangular ``L`` through ``softplus``, the rest its strictly-lower entries
  in ``torch.tril_indices(nq, nq, offset=-1)`` order; ``M = L L^T + eps I``.
* ``"diagonal"``: ``mass_net`` has ``nq`` outputs, ``M = diag(softplus(out) + eps)``.
* ``"arrow"``: dense rows and columns for the ``nb = nq - nu`` root coordinates, a diagonal joint
  block: ``M = L L^T + eps I`` with ``L = [[S, W], [0, diag(l)]]`` (``S`` lower-triangular nb x nb,
  ``W`` nb x nu). ``mass_net`` has ``nq + nb (nb - 1) / 2 + nb nu`` outputs: the diagonal of ``L``
  through ``softplus`` (``S``'s, then ``l``), ``S``'s strictly-lower entries, then ``W`` row by row.
  It keeps the coupling of base and legs (zero in ``"diagonal"``, where joint torques cannot move
  the base within a step) at near-diagonal cost: ``M^-1`` is a solve with the nb x nb Schur
  complement.

The Coriolis term ``c = C qdot = Mdot qdot - 1/2 d/dq (qdot^T M qdot)`` and ``G`` come from analytic
layer-by-layer derivatives of the MLPs (:mod:`pepc_warp.models.derivatives`): one forward-mode
tangent along ``qdot`` for ``Mdot``, one reverse pass each for the two gradients, no Jacobians.

Discrete update (paper eq. 3, semi-implicit Euler)::

    q'    = q + qdot dt + qddot dt^2
    qdot' = qdot + qddot dt

so that ``qdot' = (q' - q) / dt`` and, with ``q_prev = q - qdot dt``, the planner's finite
differences (:func:`positions_to_rates`) recover exactly the ``qddot`` of :meth:`LagrangianDynamics.step`.
That is the default; ``LagrangianConfig.substeps`` and ``.integrator`` split the control step into
smaller steps of that or a second-order scheme (:mod:`pepc_warp.models.integration`), the torque held.
Those have no closed-form inverse, so the inverse objective and the planners refuse them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from pepc_warp.models._checks import check_input, check_same_batch, masked_mean, require_keys
from pepc_warp.models.derivatives import mlp_jvp, mlp_vjp
from pepc_warp.models.integration import check_integration, integrate, is_single_euler_step
from pepc_warp.models.mlp import MLP

MASS_STRUCTURES = ("full", "diagonal", "arrow")
ROOT_LOSSES = ("squared", "relative")
OBJECTIVES = ("forward", "inverse", "both")


@dataclass(frozen=True)
class LagrangianConfig:
    """Configuration of a :class:`LagrangianDynamics`."""

    mass: Literal["full", "diagonal", "arrow"] = "diagonal"
    """Mass-matrix structure: ``"full"`` (``L L^T + eps I``), ``"diagonal"`` (DeLaN-diagonal) or
    ``"arrow"`` (dense root rows and columns, diagonal joint block; see the module docstring)."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of the three networks (paper: Dreamer MLP [256, 256])."""
    activation: str = "tanh"
    """Activation of the three networks."""
    eps: float = 1e-3
    """Added to the mass-matrix diagonal, in the units of M ([kg] or [kg m^2]); keeps M SPD."""
    dt: float = 0.02
    """Step of the discrete update [s] (the 50 Hz policy / planner step)."""
    nq: int = 18
    """Generalized coordinates (Go1: base position 3, roll-pitch-yaw 3, joints 12)."""
    nu: int = 12
    """Actuated coordinates, the last ``nu`` of ``q``."""
    objective: Literal["forward", "inverse", "both"] = "forward"
    """Training loss: ``"forward"`` (next state through f), ``"inverse"`` (torques and root forces
    through g) or ``"both"`` (their sum; no paper variant uses it)."""
    root_weight: float = 1.0
    """Weight of the root-force term of the inverse loss."""
    root_loss: Literal["squared", "relative"] = "squared"
    """The inverse loss's root-force term: ``"squared"``, ``mean((f_root / root scale)^2)``; or
    ``"relative"``, ``|f_root|^2 / (|M_r qddot|^2 + |c_r|^2 + |G_r|^2 + |H_r|^2)`` over the root rows,
    which scaling those rows of M, V and H together leaves unchanged, so that shrinking them (the
    root-block collapse) no longer lowers it."""
    force_reg: float = 0.0
    """Weight of a penalty on the scaled external force ``H``, ``mean((H / tau scale)^2)``, added to
    either loss: it makes the model explain what it can through ``M`` and ``V`` (0: off)."""
    total_mass: float | None = None
    """The system's known total mass [kg], for the mass prior (Go1: ``go1.TOTAL_MASS``)."""
    mass_prior_weight: float = 0.0
    """Weight of the mass prior added to either loss: the mean squared relative deviation of the
    translational block of M from ``total_mass * I`` (exact for world-frame base coordinates, where
    that block is the total mass whatever the joints do). It fixes the scale of the unactuated rows,
    which the inverse loss alone leaves free (0: off)."""
    translational: int = 3
    """Leading coordinates of ``q`` that are the base's world-frame position (the prior's block)."""
    force_sees_torques: bool = False
    """The force network reads ``(q, qdot, u)`` instead of ``(q, qdot)``: ground-contact forces on a
    legged robot's base follow from what the legs push with, which the state alone does not tell.
    The inverse map then needs the torques too (teacher-forced in the inverse loss); the Warp
    planners do not support it."""
    integrator: Literal["euler", "midpoint"] = "euler"
    """Scheme of the forward map inside the control step (:mod:`pepc_warp.models.integration`):
    ``"euler"``, semi-implicit Euler (paper eq. 3), or ``"midpoint"``, the explicit midpoint rule
    (second order, two accelerations per substep)."""
    substeps: int = 1
    """Steps of ``dt / substeps`` each inside one control step ``dt``, the torque held. Anything but
    one ``"euler"`` step has no closed-form inverse: the inverse objective and the Warp planners
    refuse it."""

    def __post_init__(self) -> None:
        if self.mass not in MASS_STRUCTURES:
            raise ValueError(f"mass must be one of {MASS_STRUCTURES}, got {self.mass!r}")
        if self.root_loss not in ROOT_LOSSES:
            raise ValueError(f"root_loss must be one of {ROOT_LOSSES}, got {self.root_loss!r}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.nq <= 0 or not 0 <= self.nu <= self.nq:
            raise ValueError(f"need nq > 0 and 0 <= nu <= nq, got nq={self.nq}, nu={self.nu}")
        if self.eps <= 0 or self.dt <= 0:
            raise ValueError(f"eps and dt must be positive, got eps={self.eps}, dt={self.dt}")
        check_integration(self.integrator, self.substeps)
        if self.objective != "forward" and not self.single_euler_step:
            raise ValueError(f"objective={self.objective!r} inverts one semi-implicit Euler step in closed form; it "
                             f"needs integrator='euler' and substeps=1, got integrator={self.integrator!r}, "
                             f"substeps={self.substeps} (LagrangianConfig.integrator / .substeps)")  # fmt: skip
        if not 0.0 <= self.mass_prior_weight < math.inf:
            raise ValueError(f"mass_prior_weight must be finite and >= 0, got {self.mass_prior_weight}")
        if self.mass_prior_weight > 0.0:
            if self.total_mass is None or not 0.0 < self.total_mass < math.inf:
                raise ValueError(f"a mass_prior_weight needs a finite total_mass > 0 [kg], got {self.total_mass}")
            if not 0 < self.translational <= self.nq - self.nu:
                raise ValueError(f"the mass prior's translational block must be 1..{self.nq - self.nu} unactuated "
                                 f"coordinates, got {self.translational}")  # fmt: skip

    @property
    def single_euler_step(self) -> bool:
        """Whether the forward map is one semi-implicit Euler step (paper eq. 3, the default)."""
        return is_single_euler_step(self.integrator, self.substeps)


def positions_to_rates(
    q_prev: torch.Tensor, q: torch.Tensor, q_next: torch.Tensor, dt: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The planner's operator F: ``(qdot, qddot) = ((q - q_prev)/dt, (q_next - 2 q + q_prev)/dt^2)``."""
    return (q - q_prev) / dt, (q_next - 2.0 * q + q_prev) / (dt * dt)


def _mass_outputs(mass: str, nq: int, nb: int) -> int:
    """Outputs of the mass network for each structure (see the module docstring)."""
    return {"diagonal": nq, "full": nq + nq * (nq - 1) // 2, "arrow": nq + nb * (nb - 1) // 2 + nb * (nq - nb)}[mass]


def spd_solve(A: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``A^-1 b`` for SPD ``A`` (N, n, n), ``b`` (N, n). ``cholesky_ex`` skips the info check (a read
    back to the host), and two triangular solves replace ``cholesky_solve`` (MAGMA on batched CUDA
    input, which allocates): both would break a CUDA-graph capture of the dream."""
    chol = torch.linalg.cholesky_ex(A).L
    y = torch.linalg.solve_triangular(chol, b[..., None], upper=False)
    return torch.linalg.solve_triangular(chol.mT, y, upper=True)[..., 0]


def _arrow_t_times(blocks, x: torch.Tensor, nb: int) -> torch.Tensor:
    """``L^T x`` for the arrow factor ``L = [[S, W], [0, diag(l)]]`` given as ``blocks = (S, W, l)``."""
    S, W, l = blocks
    x_r = x[:, :nb]
    return torch.cat([torch.einsum("nji,nj->ni", S, x_r), torch.einsum("nji,nj->ni", W, x_r) + l * x[:, nb:]], -1)


def _arrow_times(blocks, x: torch.Tensor, nb: int) -> torch.Tensor:
    """``L x`` for the arrow factor ``L = [[S, W], [0, diag(l)]]`` given as ``blocks = (S, W, l)``."""
    S, W, l = blocks
    x_j = x[:, nb:]
    return torch.cat([torch.einsum("nij,nj->ni", S, x[:, :nb]) + torch.einsum("nij,nj->ni", W, x_j), l * x_j], -1)


def _inv_softplus(y: float) -> float:
    return y + math.log(-math.expm1(-y))


class LagrangianDynamics(nn.Module):
    """A Lagrangian (DeLaN / LNN) dynamics model: forward map f and inverse map g.

    All methods are batched over a leading dimension; ``q``, ``qdot``, ``qddot`` have shape
    (N, nq), ``u`` (N, nu), ``z = cat([q, qdot])`` (N, 2 nq).

    Attributes:
        planner: ``"forward"`` or ``"inverse"``, set by :func:`~pepc_warp.models.variants.make_dynamics`
            (which planner the variant is meant for).
        z_scale: Per-coordinate scale of the forward loss, shape (2 nq,) (ones: the paper's plain MSE).
        torque_scale: Per-joint scale of the inverse loss [N m], shape (nu,).
        root_scale: Scale of the root-force term, shape (nq - nu,).
    """

    def __init__(self, cfg: LagrangianConfig = LagrangianConfig()):
        super().__init__()
        self.cfg = cfg
        self.nq, self.nu, self.nz = cfg.nq, cfg.nu, 2 * cfg.nq
        self.nb = cfg.nq - cfg.nu
        self.name = f"lagrangian_{cfg.mass}"
        self.planner = "forward"
        nq = cfg.nq
        self.mass_net = MLP(nq, _mass_outputs(cfg.mass, nq, self.nb), cfg.hidden, cfg.activation)
        self.potential_net = MLP(nq, 1, cfg.hidden, cfg.activation)
        self.force_net = MLP(2 * nq + (cfg.nu if cfg.force_sees_torques else 0), nq, cfg.hidden, cfg.activation)
        rows, cols = torch.tril_indices(nq, nq, offset=-1)
        self.register_buffer("_tril_flat", rows * nq + cols, persistent=False)
        rows, cols = torch.tril_indices(self.nb, self.nb, offset=-1)
        self.register_buffer("_root_low_flat", rows * self.nb + cols, persistent=False)
        self.register_buffer("_root_diag_flat", torch.arange(self.nb) * (self.nb + 1), persistent=False)
        self.register_buffer("_diag_flat", torch.arange(nq) * (nq + 1), persistent=False)
        self.register_buffer("z_scale", torch.ones(2 * nq))
        self.register_buffer("torque_scale", torch.ones(cfg.nu))
        self.register_buffer("root_scale", torch.ones(self.nb))
        with torch.no_grad():  # start near M = I (diagonal of L and M = softplus(out) = 1)
            self.mass_net.layers[-1].bias[:nq].fill_(_inv_softplus(1.0))

    # ------------------------------------------------------------------ mass matrix pieces
    def _tril(self, diag: torch.Tensor, lower: torch.Tensor) -> torch.Tensor:
        n, nq = diag.shape[0], self.nq
        L = diag.new_zeros(n, nq * nq)
        L = L.index_copy(1, self._diag_flat, diag).index_copy(1, self._tril_flat, lower)
        return L.view(n, nq, nq)

    def _arrow_blocks(self, out: torch.Tensor, raw: torch.Tensor | None = None):
        """``(S (N, nb, nb), W (N, nb, nu), l (N, nu))`` of an arrow factor from the mass outputs; with
        ``raw`` (the outputs) ``out`` is their tangent and the blocks are the factor's tangent."""
        nq, nb, nu = self.nq, self.nb, self.nu
        diag = nn.functional.softplus(out[:, :nq]) if raw is None else torch.sigmoid(raw[:, :nq]) * out[:, :nq]
        n, n_low = out.shape[0], self._root_low_flat.numel()
        S = diag.new_zeros(n, nb * nb)
        S = S.index_copy(1, self._root_diag_flat, diag[:, :nb])
        S = S.index_copy(1, self._root_low_flat, out[:, nq : nq + n_low])
        return S.view(n, nb, nb), out[:, nq + n_low :].reshape(n, nb, nu), diag[:, nb:]

    def _mass_parts(self, q: torch.Tensor, qdot: torch.Tensor | None):
        """Compact mass representation: (M-or-L, Mdot-or-Ldot, raw outputs, derivs); for arrow M the
        factor's blocks ``(S, W, l)`` and their tangents."""
        nq = self.nq
        out, dout, derivs = mlp_jvp(self.mass_net, q, qdot)
        if self.cfg.mass == "diagonal":
            m = nn.functional.softplus(out) + self.cfg.eps
            mdot = None if dout is None else torch.sigmoid(out) * dout
            return m, mdot, out, derivs
        if self.cfg.mass == "arrow":
            return self._arrow_blocks(out), None if dout is None else self._arrow_blocks(dout, out), out, derivs
        diag = nn.functional.softplus(out[:, :nq])
        L = self._tril(diag, out[:, nq:])
        Ldot = None
        if dout is not None:
            Ldot = self._tril(torch.sigmoid(out[:, :nq]) * dout[:, :nq], dout[:, nq:])
        return L, Ldot, out, derivs

    def _mass_times(self, mass: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """``M x`` from the compact representation."""
        if self.cfg.mass == "diagonal":
            return mass * x
        if self.cfg.mass == "arrow":
            return _arrow_times(mass, _arrow_t_times(mass, x, self.nb), self.nb) + self.cfg.eps * x
        Ltx = torch.einsum("nji,nj->ni", mass, x)
        return torch.einsum("nij,nj->ni", mass, Ltx) + self.cfg.eps * x

    def _dense(self, mass: torch.Tensor) -> torch.Tensor:
        if self.cfg.mass == "diagonal":
            return torch.diag_embed(mass)
        if self.cfg.mass == "arrow":
            S, W, l = mass
            top = torch.cat([S, W], dim=-1)
            bottom = torch.cat([torch.zeros_like(W.mT), torch.diag_embed(l)], dim=-1)
            mass = torch.cat([top, bottom], dim=-2)  # the dense factor L
        eye = torch.eye(self.nq, dtype=mass.dtype, device=mass.device)
        llt = mass @ mass.transpose(-1, -2)
        # L L^T from a BLAS product need not be bitwise symmetric; the mean with its transpose is
        return 0.5 * (llt + llt.transpose(-1, -2)) + self.cfg.eps * eye

    def _flatten(self, q: torch.Tensor, *more: torch.Tensor):
        lead = q.shape[:-1]
        return lead, [t.reshape(-1, t.shape[-1]) for t in (q, *more)]

    # ------------------------------------------------------------------ public API
    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """The mass matrix ``M(q)``, dense, shape (N, nq, nq) (diagonal structure included)."""
        check_input(q, "q", self.nq)
        lead, (qf,) = self._flatten(q)
        mass, _, _, _ = self._mass_parts(qf, None)
        return self._dense(mass).reshape(*lead, self.nq, self.nq)

    def _external_force(self, q: torch.Tensor, qdot: torch.Tensor, u: torch.Tensor | None) -> torch.Tensor:
        if not self.cfg.force_sees_torques:
            return self.force_net(torch.cat([q, qdot], dim=-1))
        if u is None:
            raise ValueError("this model's force network reads the torques (force_sees_torques): pass u")
        return self.force_net(torch.cat([q, qdot, u], dim=-1))

    def _terms_compact(self, q: torch.Tensor, qdot: torch.Tensor, u: torch.Tensor | None = None):
        nq = self.nq
        mass, mass_dot, out, derivs = self._mass_parts(q, qdot)
        if self.cfg.mass == "diagonal":
            mdot_qdot = mass_dot * qdot
            g_out = 0.5 * qdot * qdot * torch.sigmoid(out)  # d(1/2 qdot^T M qdot)/d out
        elif self.cfg.mass == "arrow":  # the full branch below, on the factor's blocks
            nb = self.nb
            y, ydot = _arrow_t_times(mass, qdot, nb), _arrow_t_times(mass_dot, qdot, nb)  # L^T qdot, Ldot^T qdot
            mdot_qdot = _arrow_times(mass_dot, y, nb) + _arrow_times(mass, ydot, nb)
            v, y_r, y_j = qdot[:, :nb], y[:, :nb], y[:, nb:]
            d_s = v[:, :, None] * y_r[:, None, :]  # dKE/dS_ij = v_i y_i
            g_diag = torch.cat([torch.diagonal(d_s, dim1=-2, dim2=-1), qdot[:, nb:] * y_j], dim=-1)
            g_diag = g_diag * torch.sigmoid(out[:, :nq])
            d_w = (v[:, :, None] * y_j[:, None, :]).flatten(1)  # dKE/dW_ij = v_i y_j
            g_out = torch.cat([g_diag, d_s.flatten(1)[:, self._root_low_flat], d_w], dim=-1)
        else:
            L, Ldot = mass, mass_dot
            w = torch.einsum("nji,nj->ni", L, qdot)  # L^T qdot
            wdot = torch.einsum("nji,nj->ni", Ldot, qdot)  # Ldot^T qdot
            mdot_qdot = torch.einsum("nij,nj->ni", Ldot, w) + torch.einsum("nij,nj->ni", L, wdot)
            outer = (qdot[:, :, None] * w[:, None, :]).reshape(-1, nq * nq)  # dKE/dL_ij = qdot_i w_j
            g_diag = outer[:, self._diag_flat] * torch.sigmoid(out[:, :nq])
            g_out = torch.cat([g_diag, outer[:, self._tril_flat]], dim=-1)
        dke_dq = mlp_vjp(self.mass_net, derivs, g_out)
        c = mdot_qdot - dke_dq
        v, _, v_derivs = mlp_jvp(self.potential_net, q)
        G = mlp_vjp(self.potential_net, v_derivs, torch.ones_like(v))
        H = self._external_force(q, qdot, u)
        return mass, c, G, H

    def terms(self, q: torch.Tensor, qdot: torch.Tensor, u: torch.Tensor | None = None):
        """``(M, c, G, H)``: dense M (N, nq, nq), ``c = C(q, qdot) qdot``, ``G = dV/dq``, ``H`` (N, nq)
        (``u`` (N, nu) only where the force network reads the torques)."""
        self._check_q_qdot(q, qdot)
        lead, (qf, qdf) = self._flatten(q, qdot)
        uf = None if u is None else u.reshape(-1, u.shape[-1])
        mass, c, G, H = self._terms_compact(qf, qdf, uf)
        nq = self.nq
        M = self._dense(mass).reshape(*lead, nq, nq)
        return M, c.reshape(*lead, nq), G.reshape(*lead, nq), H.reshape(*lead, nq)

    def potential(self, q: torch.Tensor) -> torch.Tensor:
        """The potential energy ``V(q)``, shape (N,)."""
        check_input(q, "q", self.nq)
        return self.potential_net(q)[..., 0]

    def actuation(self, u: torch.Tensor) -> torch.Tensor:
        """``B u = cat([zeros(nq - nu), u])``, shape (N, nq)."""
        return nn.functional.pad(u, (self.nb, 0))

    def forward_accel(self, q: torch.Tensor, qdot: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``qddot = M^-1 (B u + H - c - G)`` (Cholesky solve for full M, a division for diagonal)."""
        self._check_q_qdot(q, qdot)
        check_input(u, "u", self.nu)
        check_same_batch(q=q, u=u)
        lead, (qf, qdf, uf) = self._flatten(q, qdot, u)
        return self._accel(qf, qdf, uf)[0].reshape(*lead, self.nq)

    def _accel(self, q, qdot, u):
        mass, c, G, H = self._terms_compact(q, qdot, u)
        rhs = self.actuation(u) + H - c - G
        if self.cfg.mass == "diagonal":
            return rhs / mass, H
        if self.cfg.mass == "arrow":
            return self._arrow_solve(*mass, rhs), H
        return spd_solve(self._dense(mass), rhs), H  # M = L L^T + eps I is SPD by construction

    def _arrow_solve(self, S: torch.Tensor, W: torch.Tensor, l: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
        """``M^-1 rhs`` for arrow M through its nb x nb Schur complement: with ``M = [[A, C], [C^T, D]]``,
        ``D = diag(l^2) + eps``, ``x_r = (A - C D^-1 C^T)^-1 (r_r - C D^-1 r_j)``, ``x_j = D^-1 (r_j - C^T x_r)``."""
        nb, eps = self.nb, self.cfg.eps
        d = l * l + eps
        if nb == 0:
            return rhs / d  # the joint block's diagonal
        # A - C D^-1 C^T = S S^T + eps I + W diag(eps / d) W^T, with C = W diag(l)
        schur = S @ S.mT + (W * (eps / d)[:, None, :]) @ W.mT
        schur = 0.5 * (schur + schur.mT) + eps * torch.eye(nb, dtype=S.dtype, device=S.device)
        r_r, r_j = rhs[:, :nb], rhs[:, nb:]
        b = r_r - torch.einsum("nij,nj->ni", W, l * r_j / d)
        x_r = spd_solve(schur, b)
        x_j = (r_j - l * torch.einsum("nji,nj->ni", W, x_r)) / d
        return torch.cat([x_r, x_j], dim=-1)

    def step(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The forward map f: ``z_next`` (N, 2 nq) from ``z`` (N, 2 nq) and ``u`` (N, nu), by paper eq. 3
        or the configured ``integrator`` and ``substeps``."""
        return self._step(z, u)[0]

    def _step(self, z: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_input(z, "z", self.nz)
        check_input(u, "u", self.nu)
        check_same_batch(z=z, u=u)
        lead, (zf, uf) = self._flatten(z, u)
        q, qdot = zf[:, : self.nq], zf[:, self.nq :]
        qddot, H = self._accel(q, qdot, uf)  # H at the start: the force regulariser's

        def accel(q_k: torch.Tensor, qdot_k: torch.Tensor) -> torch.Tensor:
            return self._accel(q_k, qdot_k, uf)[0]

        cfg = self.cfg
        q_next, qdot_next = integrate(accel, q, qdot, cfg.dt, cfg.substeps, cfg.integrator, qddot0=qddot)
        z_next = torch.cat([q_next, qdot_next], dim=-1)
        return z_next.reshape(*lead, self.nz), H

    def forward(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.step(z, u)

    def inverse(
        self, q: torch.Tensor, qdot: torch.Tensor, qddot: torch.Tensor, u: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The inverse map g: generalized force ``tau = B u = M qddot + c + G - H``, shape (N, nq).
        Where the force network reads the torques, ``u`` (N, nu) goes into ``H``."""
        self._check_q_qdot(q, qdot)
        check_input(qddot, "qddot", self.nq)
        check_same_batch(q=q, qddot=qddot)
        if u is not None:
            check_input(u, "u", self.nu)
            check_same_batch(q=q, u=u)
        return self._inverse(q, qdot, qddot, u)[0]

    def _inverse(self, q, qdot, qddot, u=None):
        lead, (m_qddot, c, G, H) = self._inverse_parts(q, qdot, qddot, u)
        return (m_qddot + c + G - H).reshape(*lead, self.nq), H

    def _inverse_parts(self, q, qdot, qddot, u=None):
        """``lead`` and the flat terms ``(M qddot, c, G, H)`` (N, nq) whose ``M qddot + c + G - H`` is tau."""
        lead, (qf, qdf, qddf) = self._flatten(q, qdot, qddot)
        uf = None if u is None else u.reshape(-1, u.shape[-1])
        mass, c, G, H = self._terms_compact(qf, qdf, uf)
        return lead, (self._mass_times(mass, qddf), c, G, H)

    def root_force(self, tau: torch.Tensor) -> torch.Tensor:
        """The unactuated (root / base) part of a generalized force, ``tau[..., :nq - nu]``."""
        return tau[..., : self.nb]

    def joint_torques(self, tau: torch.Tensor) -> torch.Tensor:
        """The actuated part of a generalized force, ``tau[..., nq - nu:]`` (the joint torques u)."""
        return tau[..., self.nb :]

    def accelerations_from_transition(self, z: torch.Tensor, z_next: torch.Tensor) -> torch.Tensor:
        """``qddot = (qdot_next - qdot) / dt``, the acceleration eq. 3 implies for a transition (only
        one Euler step implies one acceleration: other integration raises ``ValueError``)."""
        if not self.cfg.single_euler_step:
            raise ValueError(f"a transition implies one acceleration only for one semi-implicit Euler step; this "
                             f"model integrates with integrator={self.cfg.integrator!r}, "
                             f"substeps={self.cfg.substeps} (LagrangianConfig.integrator / .substeps)")  # fmt: skip
        return (z_next[..., self.nq :] - z[..., self.nq :]) / self.cfg.dt

    def mass_prior(self, q: torch.Tensor) -> torch.Tensor:
        """Per-sample mass prior, ``mean_ij ((M_ij(q) - total_mass delta_ij) / total_mass)^2`` over the
        translational block (its diagonal for diagonal M), shape (N,)."""
        if self.cfg.total_mass is None:
            raise ValueError("mass_prior needs LagrangianConfig.total_mass")
        check_input(q, "q", self.nq)
        lead, (qf,) = self._flatten(q)
        mass, _, _, _ = self._mass_parts(qf, None)
        t, m = self.cfg.translational, float(self.cfg.total_mass)
        if self.cfg.mass == "diagonal":
            dev = mass[:, :t] / m - 1.0
        else:
            block = self._dense(mass)[:, :t, :t] / m
            dev = (block - torch.eye(t, dtype=block.dtype, device=block.device)).flatten(1)
        return dev.pow(2).mean(-1).reshape(lead)

    # ------------------------------------------------------------------ training
    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Training loss on a batch (keys ``z``, ``torques``, ``z_next``, optional ``dones``).

        ``objective="forward"``: scaled MSE of ``step(z, u)`` against ``z_next``.
        ``objective="inverse"``: scaled MSE of the joint part of ``inverse`` against the torques plus
        ``root_weight`` times the scaled squared root force. ``"both"``: the sum. The force
        regulariser and the mass prior are added where their weights are > 0. Done transitions are
        masked out.
        """
        require_keys(batch, ("z", "torques", "z_next"), type(self).__name__ + ".loss")
        z, u, z_next, dones = batch["z"], batch["torques"], batch["z_next"], batch.get("dones")
        check_input(z, "z", self.nz)
        check_input(u, "u", self.nu)
        check_input(z_next, "z_next", self.nz)
        check_same_batch(z=z, u=u, z_next=z_next)
        per = z.new_zeros(z.shape[:-1])
        if self.cfg.objective in ("forward", "both"):
            pred, H = self._step(z, u)
            per = per + ((pred - z_next) / self.z_scale).pow(2).mean(-1)
        if self.cfg.objective in ("inverse", "both"):
            inverse_per, H = self._inverse_loss(z, u, z_next)
            per = per + inverse_per
        if self.cfg.force_reg > 0:
            scale = torch.cat([self.root_scale, self.torque_scale])
            per = per + self.cfg.force_reg * (H.reshape(per.shape + H.shape[-1:]) / scale).pow(2).mean(-1)
        if self.cfg.mass_prior_weight > 0:
            per = per + self.cfg.mass_prior_weight * self.mass_prior(z[..., : self.nq])
        return masked_mean(per, dones)

    def inverse_loss(
        self,
        z: torch.Tensor,
        u: torch.Tensor,
        z_next: torch.Tensor,
        root_weight: float | None = None,
        root_loss: str | None = None,
    ) -> torch.Tensor:
        """Per-transition inverse objective, shape (N,): the scaled squared error of g's joint torques
        against ``u`` plus ``root_weight`` times the ``root_loss`` term (default: the config's
        :attr:`~LagrangianConfig.root_weight` / :attr:`~LagrangianConfig.root_loss`), whatever objective
        the model trains with (one Euler step only)."""
        check_input(z, "z", self.nz)
        check_input(u, "u", self.nu)
        check_input(z_next, "z_next", self.nz)
        check_same_batch(z=z, u=u, z_next=z_next)
        if root_loss is not None and root_loss not in ROOT_LOSSES:
            raise ValueError(f"root_loss must be one of {ROOT_LOSSES}, got {root_loss!r}")
        if root_weight is not None and not 0.0 <= root_weight < math.inf:
            raise ValueError(f"root_weight must be finite and >= 0, got {root_weight}")
        return self._inverse_loss(z, u, z_next, root_weight, root_loss)[0]

    def _inverse_loss(self, z, u, z_next, root_weight=None, root_loss=None):
        root_weight = self.cfg.root_weight if root_weight is None else root_weight
        root_loss = self.cfg.root_loss if root_loss is None else root_loss
        qddot = self.accelerations_from_transition(z, z_next)
        lead, parts = self._inverse_parts(z[..., : self.nq], z[..., self.nq :], qddot, u)
        m_qddot, c, G, H = parts
        tau = (m_qddot + c + G - H).reshape(*lead, self.nq)
        per = ((self.joint_torques(tau) - u) / self.torque_scale).pow(2).mean(-1)
        if self.nb > 0 and root_weight > 0.0:
            if root_loss == "relative":
                root_term = self._relative_root_term(parts).reshape(lead)
            else:
                root_term = (self.root_force(tau) / self.root_scale).pow(2).mean(-1)
            per = per + root_weight * root_term
        return per, H

    def _relative_root_term(self, parts: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """The root-force term of :attr:`LagrangianConfig.root_loss` ``"relative"``, (N,), from the
        flat terms ``(M qddot, c, G, H)`` of :meth:`_inverse_parts`."""
        m_qddot, c, G, H = (t[:, : self.nb] for t in parts)
        scale = sum(t.pow(2).sum(-1) for t in (m_qddot, c, G, H))
        tiny = torch.finfo(scale.dtype).tiny  # 0/0 only where every root term is exactly 0
        return (m_qddot + c + G - H).pow(2).sum(-1) / (scale + tiny)

    @torch.no_grad()
    def fit_normalization(self, z: torch.Tensor, u: torch.Tensor, z_next: torch.Tensor) -> None:
        """Set the networks' input standardisation and the loss scales from a data set.

        Inputs of the three networks are standardised with the data's mean / std; the forward loss is
        scaled per coordinate by the std of ``z_next - z``; the inverse loss by the std of the torques
        (root forces by their median).
        """
        z, u, z_next = (t.reshape(-1, t.shape[-1]) for t in (z, u, z_next))
        mean, std = z.mean(0), z.std(0)
        self.mass_net.set_input_normalization(mean[: self.nq], std[: self.nq])
        self.potential_net.set_input_normalization(mean[: self.nq], std[: self.nq])
        if self.cfg.force_sees_torques:
            self.force_net.set_input_normalization(torch.cat([mean, u.mean(0)]), torch.cat([std, u.std(0)]))
        else:
            self.force_net.set_input_normalization(mean, std)
        self.z_scale.copy_((z_next - z).std(0).clamp_min(1e-6))
        t_std = u.std(0).clamp_min(1e-3)
        self.torque_scale.copy_(t_std)
        self.root_scale.fill_(float(t_std.median()))

    def _check_q_qdot(self, q: torch.Tensor, qdot: torch.Tensor) -> None:
        check_input(q, "q", self.nq)
        check_input(qdot, "qdot", self.nq)
        check_same_batch(q=q, qdot=qdot)
