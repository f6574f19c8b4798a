"""Derivative terms of the Lagrangian models: Coriolis, gravity, skew symmetry, f/g consistency (float64)."""

from __future__ import annotations

import pytest
import torch

from pepc_warp.models.derivatives import coriolis_matrix, lagrangian_terms_autograd, mlp_jvp, mlp_vjp
from pepc_warp.models.lagrangian import LagrangianConfig, LagrangianDynamics, positions_to_rates
from pepc_warp.models.mlp import MLP

DT = torch.float64
A, B, D = 0.6, 0.125, 0.0825  # 2-link arm inertia constants (a, b, d)
K1, K2 = 7.36, 2.45  # gravity constants


def arm_mass(q):
    c2 = torch.cos(q[:, 1])
    m12 = D + B * c2
    return torch.stack([torch.stack([A + 2 * B * c2, m12], -1), torch.stack([m12, D + 0 * c2], -1)], -2)


def arm_potential(q):
    return K1 * torch.sin(q[:, 0]) + K2 * torch.sin(q[:, 0] + q[:, 1])


def arm_coriolis_matrix(q, qd):
    """The textbook Christoffel C of the 2-link arm."""
    h = -B * torch.sin(q[:, 1])
    z = torch.zeros_like(h)
    row0 = torch.stack([h * qd[:, 1], h * (qd[:, 0] + qd[:, 1])], -1)
    row1 = torch.stack([-h * qd[:, 0], z], -1)
    return torch.stack([row0, row1], -2)


def arm_gravity(q):
    c12 = torch.cos(q[:, 0] + q[:, 1])
    return torch.stack([K1 * torch.cos(q[:, 0]) + K2 * c12, K2 * c12], -1)


def generic_mass(q):
    """A hand-written 3x3 SPD mass matrix with every entry depending on q."""
    s, c = torch.sin(q), torch.cos(q)
    a = torch.stack(
        [
            torch.stack([1 + 0.3 * s[:, 1], 0 * s[:, 0], 0 * s[:, 0]], -1),
            torch.stack([0.4 * c[:, 0] * s[:, 2], 1 + 0.2 * c[:, 2], 0 * s[:, 0]], -1),
            torch.stack([0.3 * q[:, 1] ** 2, 0.5 * s[:, 0] * c[:, 1], 1.2 + 0.1 * s[:, 0]], -1),
        ],
        -2,
    )
    return a @ a.transpose(-1, -2) + 0.1 * torch.eye(3, dtype=q.dtype)


def generic_potential(q):
    return 3.0 * torch.sin(q[:, 0]) * torch.cos(q[:, 1]) + 0.5 * q[:, 2] ** 2 * torch.cos(q[:, 0])


def fd_terms(mass_fn, potential_fn, q, qd, h=1e-5):
    """(c, G) by central finite differences."""
    mdot = (mass_fn(q + h * qd) - mass_fn(q - h * qd)) / (2 * h)
    n = q.shape[-1]
    dke = torch.zeros_like(q)
    g = torch.zeros_like(q)
    for i in range(n):
        e = torch.zeros(n, dtype=q.dtype)
        e[i] = h

        def ke(x):
            return 0.5 * torch.einsum("ni,nij,nj->n", qd, mass_fn(x), qd)

        dke[:, i] = (ke(q + e) - ke(q - e)) / (2 * h)
        g[:, i] = (potential_fn(q + e) - potential_fn(q - e)) / (2 * h)
    return torch.einsum("nij,nj->ni", mdot, qd) - dke, g


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(0)


def test_arm_coriolis_and_gravity_match_christoffel_and_fd(gen):
    q = torch.randn(16, 2, generator=gen, dtype=DT) * 2
    qd = torch.randn(16, 2, generator=gen, dtype=DT) * 3
    M, c, G = lagrangian_terms_autograd(arm_mass, arm_potential, q, qd)
    c_exact = torch.einsum("nij,nj->ni", arm_coriolis_matrix(q, qd), qd)
    torch.testing.assert_close(M, arm_mass(q), atol=1e-12, rtol=0)
    torch.testing.assert_close(c, c_exact, atol=1e-10, rtol=0)
    torch.testing.assert_close(G, arm_gravity(q), atol=1e-10, rtol=0)
    torch.testing.assert_close(coriolis_matrix(arm_mass, q, qd), arm_coriolis_matrix(q, qd), atol=1e-10, rtol=0)
    c_fd, g_fd = fd_terms(arm_mass, arm_potential, q, qd)
    torch.testing.assert_close(c, c_fd, atol=1e-6, rtol=0)
    torch.testing.assert_close(G, g_fd, atol=1e-6, rtol=0)
    assert c.abs().max() > 0.1  # not vacuous


def test_generic_mass_terms_match_fd_and_christoffel(gen):
    q = torch.randn(16, 3, generator=gen, dtype=DT)
    qd = torch.randn(16, 3, generator=gen, dtype=DT) * 2
    _, c, G = lagrangian_terms_autograd(generic_mass, generic_potential, q, qd)
    c_fd, g_fd = fd_terms(generic_mass, generic_potential, q, qd)
    torch.testing.assert_close(c, c_fd, atol=1e-6, rtol=0)
    torch.testing.assert_close(G, g_fd, atol=1e-6, rtol=0)
    C = coriolis_matrix(generic_mass, q, qd)
    torch.testing.assert_close(torch.einsum("nij,nj->ni", C, qd), c, atol=1e-10, rtol=0)


@pytest.mark.parametrize("mass_fn,n", [(arm_mass, 2), (generic_mass, 3)])
def test_mdot_minus_2c_is_skew_symmetric(gen, mass_fn, n):
    q = torch.randn(8, n, generator=gen, dtype=DT)
    qd = torch.randn(8, n, generator=gen, dtype=DT)
    _, mdot = torch.func.jvp(mass_fn, (q,), (qd,))
    S = mdot - 2 * coriolis_matrix(mass_fn, q, qd)
    torch.testing.assert_close(S, -S.transpose(-1, -2), atol=1e-10, rtol=0)
    assert S.abs().max() > 1e-3


def _random_model(mass, nq=5, nu=3, seed=0, activation="tanh"):
    torch.manual_seed(seed)
    cfg = LagrangianConfig(mass=mass, hidden=(24, 24), activation=activation, nq=nq, nu=nu)
    m = LagrangianDynamics(cfg).double()
    with torch.no_grad():  # larger weights: strongly nonlinear M, V, H
        for p in m.parameters():
            p.mul_(1.5)
        m.mass_net.set_input_normalization(torch.zeros(nq, dtype=DT), 0.7 * torch.ones(nq, dtype=DT))
    return m


@pytest.mark.parametrize("activation", ["tanh", "elu", "softplus", "silu"])
def test_mlp_analytic_derivatives_match_autograd(gen, activation):
    net = MLP(4, 3, (8, 8), activation).double()
    x = torch.randn(6, 4, generator=gen, dtype=DT)
    dx = torch.randn(6, 4, generator=gen, dtype=DT)
    gy = torch.randn(6, 3, generator=gen, dtype=DT)
    y, dy, derivs = mlp_jvp(net, x, dx)
    y_ref, dy_ref = torch.func.jvp(net, (x,), (dx,))
    _, vjp = torch.func.vjp(net, x)
    torch.testing.assert_close(y, y_ref, atol=1e-12, rtol=0)
    torch.testing.assert_close(dy, dy_ref, atol=1e-12, rtol=0)
    torch.testing.assert_close(mlp_vjp(net, derivs, gy), vjp(gy)[0], atol=1e-12, rtol=0)


@pytest.mark.parametrize("mass", ["full", "diagonal", "arrow"])
def test_model_terms_match_autograd_reference_and_fd(gen, mass):
    m = _random_model(mass)
    q = torch.randn(10, 5, generator=gen, dtype=DT)
    qd = torch.randn(10, 5, generator=gen, dtype=DT)
    M, c, G, H = m.terms(q, qd)
    M_ref, c_ref, G_ref = lagrangian_terms_autograd(m.mass_matrix, m.potential, q, qd)
    torch.testing.assert_close(M, M_ref, atol=1e-12, rtol=0)
    torch.testing.assert_close(c, c_ref, atol=1e-10, rtol=0)
    torch.testing.assert_close(G, G_ref, atol=1e-10, rtol=0)
    c_fd, g_fd = fd_terms(m.mass_matrix, m.potential, q, qd)
    torch.testing.assert_close(c, c_fd, atol=1e-6, rtol=0)
    torch.testing.assert_close(G, g_fd, atol=1e-6, rtol=0)
    C = coriolis_matrix(m.mass_matrix, q, qd)
    torch.testing.assert_close(torch.einsum("nij,nj->ni", C, qd), c, atol=1e-10, rtol=0)
    _, mdot = torch.func.jvp(m.mass_matrix, (q,), (qd,))
    S = mdot - 2 * C
    torch.testing.assert_close(S, -S.transpose(-1, -2), atol=1e-10, rtol=0)
    torch.testing.assert_close(H, m.force_net(torch.cat([q, qd], -1)))
    assert c.abs().max() > 1e-2 and G.abs().max() > 1e-2


@pytest.mark.parametrize("mass", ["full", "diagonal", "arrow"])
def test_mass_matrix_is_spd_and_follows_the_contract(gen, mass):
    m = _random_model(mass, nq=18, nu=12)
    q = torch.randn(32, 18, generator=gen, dtype=DT) * 3
    M = m.mass_matrix(q)
    torch.testing.assert_close(M, M.transpose(-1, -2), atol=0, rtol=0)
    assert torch.linalg.eigvalsh(M).min() >= m.cfg.eps * (1 - 1e-9)
    out = m.mass_net(q)
    sp = torch.nn.functional.softplus
    if mass == "diagonal":
        assert out.shape[-1] == 18
        torch.testing.assert_close(M, torch.diag_embed(sp(out) + m.cfg.eps))
    elif mass == "full":
        assert out.shape[-1] == 18 + 18 * 17 // 2
        L = torch.diag_embed(sp(out[:, :18]))
        r, c = torch.tril_indices(18, 18, offset=-1)
        L[:, r, c] = out[:, 18:]
        torch.testing.assert_close(M, L @ L.transpose(-1, -2) + m.cfg.eps * torch.eye(18, dtype=DT))
    else:  # arrow: L = [[S, W], [0, diag(l)]], outputs diag, S's strictly-lower entries, W row by row
        assert out.shape[-1] == 18 + 15 + 6 * 12
        L = torch.diag_embed(sp(out[:, :18]))
        r, c = torch.tril_indices(6, 6, offset=-1)
        L[:, r, c] = out[:, 18:33]
        L[:, :6, 6:] = out[:, 33:].reshape(-1, 6, 12)
        torch.testing.assert_close(M, L @ L.transpose(-1, -2) + m.cfg.eps * torch.eye(18, dtype=DT))
        joints = M[:, 6:, 6:]
        diagonal = torch.diag_embed(torch.diagonal(joints, dim1=-2, dim2=-1))
        assert bool((joints == diagonal).all()), "diagonal joint block"
        assert M[:, :6, 6:].abs().min() > 0, "dense root-joint coupling"


@pytest.mark.parametrize("mass", ["full", "diagonal", "arrow"])
def test_inverse_recovers_torques_of_forward(gen, mass):
    """g(f(z, u)) = B u: joint torques recovered, root forces zero (float tolerance)."""
    m = _random_model(mass, nq=18, nu=12)
    z = torch.randn(64, 36, generator=gen, dtype=DT)
    u = 10 * torch.randn(64, 12, generator=gen, dtype=DT)
    z_next = m.step(z, u)
    q, qd = z[:, :18], z[:, 18:]
    qdd = m.accelerations_from_transition(z, z_next)
    torch.testing.assert_close(qdd, m.forward_accel(q, qd, u), atol=1e-8, rtol=1e-8)
    tau = m.inverse(q, qd, qdd)
    torch.testing.assert_close(m.joint_torques(tau), u, atol=1e-7, rtol=0)
    torch.testing.assert_close(m.root_force(tau), torch.zeros(64, 6, dtype=DT), atol=1e-7, rtol=0)
    # the inverse map is the equation of motion
    M, c, G, H = m.terms(q, qd)
    torch.testing.assert_close(tau, torch.einsum("nij,nj->ni", M, qdd) + c + G - H, atol=1e-9, rtol=0)
    torch.testing.assert_close(m.actuation(u), torch.cat([torch.zeros(64, 6, dtype=DT), u], -1))


def test_float32_forward_inverse_consistency(gen):
    m = LagrangianDynamics(LagrangianConfig(mass="full", hidden=(32, 32)))
    z = torch.randn(256, 36, generator=gen)
    u = 10 * torch.randn(256, 12, generator=gen)
    qdd = m.forward_accel(z[:, :18], z[:, 18:], u)
    tau = m.inverse(z[:, :18], z[:, 18:], qdd)
    torch.testing.assert_close(m.joint_torques(tau), u, atol=1e-3, rtol=1e-4)


@pytest.mark.parametrize("mass", ["full", "diagonal", "arrow"])
def test_step_is_eq3_and_consistent_with_finite_differences(gen, mass):
    m = _random_model(mass, nq=18, nu=12)
    z = torch.randn(20, 36, generator=gen, dtype=DT)
    u = torch.randn(20, 12, generator=gen, dtype=DT)
    dt = m.cfg.dt
    q, qd = z[:, :18], z[:, 18:]
    qdd = m.forward_accel(q, qd, u)
    z_next = m.step(z, u)
    torch.testing.assert_close(z_next[:, :18], q + qd * dt + qdd * dt**2)
    torch.testing.assert_close(z_next[:, 18:], qd + qdd * dt)
    # the planner's operator F on (q - qdot dt, q, q_next) recovers (qdot, qddot) of the step
    qd_fd, qdd_fd = positions_to_rates(q - qd * dt, q, z_next[:, :18], dt)
    torch.testing.assert_close(qd_fd, qd, atol=1e-9, rtol=0)
    torch.testing.assert_close(qdd_fd, qdd, atol=1e-6, rtol=1e-8)
    # and the velocity of the next state is the backward difference
    torch.testing.assert_close((z_next[:, :18] - q) / dt, z_next[:, 18:], atol=1e-9, rtol=0)


def test_terms_run_without_autograd_and_batch_over_leading_dims(gen):
    m = _random_model("full", nq=18, nu=12)
    z = torch.randn(3, 4, 36, generator=gen, dtype=DT)
    u = torch.randn(3, 4, 12, generator=gen, dtype=DT)
    with torch.no_grad():
        z_next = m.step(z, u)
        tau = m.inverse(z[..., :18], z[..., 18:], z[..., 18:])
    assert z_next.shape == (3, 4, 36) and tau.shape == (3, 4, 18)
    torch.testing.assert_close(z_next.reshape(12, 36), m.step(z.reshape(12, 36), u.reshape(12, 12)).detach())
