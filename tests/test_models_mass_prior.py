"""The total-mass prior of the Lagrangian models: its value against the dense mass matrix, its checks,
and that it holds an inverse-trained model's root block on an underactuated system (a pendulum on a
free cart, like the Go1's floating base)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pepc_warp.models.evaluation import as_dataset, train_dynamics
from pepc_warp.models.lagrangian import LagrangianConfig, LagrangianDynamics
from pepc_warp.models.systems import CartPendulum, simulate_episodes


def go1_model(mass: str, weight: float = 1.0) -> LagrangianDynamics:
    cfg = LagrangianConfig(mass=mass, hidden=(16, 16), total_mass=12.74, mass_prior_weight=weight)
    model = LagrangianDynamics(cfg)
    with torch.no_grad():  # away from the initial M = I, so that every block entry matters
        for p in model.mass_net.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return model


@pytest.mark.parametrize("mass", ["full", "diagonal"])
def test_mass_prior_matches_the_dense_mass_matrix(mass):
    model = go1_model(mass)
    gen = torch.Generator().manual_seed(int(torch.seed() % 2**31))
    q = torch.randn(7, 18, generator=gen, dtype=torch.float64)
    model = model.double()
    M = model.mass_matrix(q)[:, :3, :3] / 12.74
    if mass == "diagonal":
        want = (torch.diagonal(M, dim1=-2, dim2=-1) - 1.0).pow(2).mean(-1)
    else:
        want = (M - torch.eye(3, dtype=M.dtype)).pow(2).flatten(1).mean(-1)
    got = model.mass_prior(q)
    assert got.shape == (7,)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-14)


def test_mass_prior_enters_the_loss_by_its_weight():
    torch.manual_seed(0)
    on = go1_model("full", weight=2.5)
    off = LagrangianDynamics(LagrangianConfig(mass="full", hidden=(16, 16)))
    off.load_state_dict(on.state_dict())
    batch = {"z": torch.randn(32, 36), "torques": torch.randn(32, 12), "z_next": torch.randn(32, 36)}
    extra = 2.5 * on.mass_prior(batch["z"][:, :18]).mean()
    torch.testing.assert_close(on.loss(batch), off.loss(batch) + extra, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"mass_prior_weight": 1.0}, "needs a finite total_mass"),
        ({"mass_prior_weight": 1.0, "total_mass": -1.0}, "needs a finite total_mass"),
        ({"mass_prior_weight": float("nan"), "total_mass": 12.7}, "mass_prior_weight must be finite"),
        ({"mass_prior_weight": 1.0, "total_mass": 12.7, "translational": 7}, "translational block"),
    ],
)
def test_bad_mass_prior_settings_raise(fields, message):
    with pytest.raises(ValueError, match=message):
        LagrangianConfig(**fields)
    with pytest.raises(ValueError, match="needs LagrangianConfig.total_mass"):
        LagrangianDynamics(LagrangianConfig(hidden=(8,))).mass_prior(torch.zeros(2, 18))


def test_mass_prior_holds_the_root_block_of_an_inverse_trained_model():
    """Trained on its inverse map alone, a full-M model can scale the unactuated row of M and the force
    network down together at no cost; with the prior its cart mass stays near the true total mass."""
    system = CartPendulum()
    train = as_dataset(simulate_episodes(system, 32, 40, seed=1))
    q_test = torch.as_tensor(simulate_episodes(system, 8, 40, seed=2, spread=0.8)["z"][..., :2], dtype=torch.float32)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny ops: more threads only contend (5x slower on 2 busy cores)
    try:
        errors = {w: cart_mass_error(system, train, q_test, w) for w in (0.0, 1.0)}
    finally:
        torch.set_num_threads(threads)
    assert errors[1.0] < 0.25, errors
    assert errors[1.0] < errors[0.0] / 3.0, errors


def cart_mass_error(system, train, q_test, weight: float) -> float:
    """|learned M_xx / total mass - 1| of a full-M model trained on the inverse loss."""
    torch.manual_seed(0)
    cfg = LagrangianConfig(mass="full", objective="inverse", hidden=(16, 16), nq=2, nu=1,
                           total_mass=system.total_mass, mass_prior_weight=weight, translational=1)  # fmt: skip
    model = LagrangianDynamics(cfg)
    train_dynamics(model, train, steps=600, batch_size=256, lr=3e-3, seed=0)
    with torch.no_grad():
        cart_mass = float(model.mass_matrix(q_test.reshape(-1, 2))[:, 0, 0].mean())
    return abs(cart_mass / system.total_mass - 1.0)


def test_cart_pendulum_is_consistent():
    """The system's inverse map recovers the applied torque and no force on the unactuated cart."""
    system = CartPendulum()
    data = simulate_episodes(system, 4, 10, seed=int(np.random.SeedSequence().entropy % 2**31))
    z, z_next = data["z"], data["z_next"]
    qddot = (z_next[..., 2:] - z[..., 2:]) / system.dt
    tau = system.inverse(z[..., :2], z[..., 2:], qddot)
    np.testing.assert_allclose(tau[..., 1], data["u"][..., 0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(tau[..., 0], 0.0, atol=1e-9)
    assert np.allclose(system.mass_matrix(z[..., :2])[..., 0, 0], system.total_mass)


def test_relative_root_term_matches_its_formula_and_is_bounded():
    """``root_loss="relative"``: |f_r|^2 / (|M_r qddot|^2 + |c_r|^2 + |G_r|^2 + |H_r|^2) from the
    model's own (M, c, G, H), at most 4 (the squared norm of a sum of four terms)."""
    torch.manual_seed(0)
    cfg = LagrangianConfig(mass="full", objective="inverse", hidden=(16, 16), root_loss="relative")
    model = LagrangianDynamics(cfg).double()
    gen = torch.Generator().manual_seed(int(torch.seed() % 2**31))
    z, qddot = (torch.randn(9, n, generator=gen, dtype=torch.float64) for n in (36, 18))
    u = torch.randn(9, 12, generator=gen, dtype=torch.float64)
    _, parts = model._inverse_parts(z[:, :18], z[:, 18:], qddot, u)
    term = model._relative_root_term(parts)
    tau = parts[0] + parts[1] + parts[2] - parts[3]
    M, c, G, H = model.terms(z[:, :18], z[:, 18:])
    m_qddot = torch.einsum("nij,nj->ni", M, qddot)
    r = slice(0, 6)
    want = (m_qddot + c + G - H)[:, r].pow(2).sum(-1) / sum(t[:, r].pow(2).sum(-1) for t in (m_qddot, c, G, H))
    torch.testing.assert_close(term, want, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(tau, model.inverse(z[:, :18], z[:, 18:], qddot), rtol=1e-10, atol=1e-10)
    assert bool((term <= 4.0).all())
    with pytest.raises(ValueError, match="root_loss must be one of"):
        LagrangianConfig(root_loss="cubic")
