"""A Lagrangian model whose force network reads the torques (``force_sees_torques``): the forward and
inverse maps stay each other's inverse, the inverse map asks for the torques, and the planners refuse it."""

from __future__ import annotations

import pytest
import torch

from pepc_warp.models.lagrangian import LagrangianConfig, LagrangianDynamics
from pepc_warp.planning.networks import PlannerNetworks


def model(mass: str) -> LagrangianDynamics:
    torch.manual_seed(0)
    return LagrangianDynamics(LagrangianConfig(mass=mass, hidden=(16, 16), force_sees_torques=True)).double()


@pytest.mark.parametrize("mass", ["full", "diagonal"])
def test_inverse_of_the_forward_map_recovers_the_torques(mass):
    """g(f(z, u)) = u on the joints and no root force: the forward map's H(q, qdot, u) enters the
    inverse map with the same u."""
    m = model(mass)
    gen = torch.Generator().manual_seed(int(torch.seed() % 2**31))
    z = torch.randn(6, 36, generator=gen, dtype=torch.float64)
    u = 5.0 * torch.randn(6, 12, generator=gen, dtype=torch.float64)
    z_next = m.step(z, u)
    qddot = m.accelerations_from_transition(z, z_next)
    tau = m.inverse(z[:, :18], z[:, 18:], qddot, u)
    torch.testing.assert_close(m.joint_torques(tau), u, rtol=1e-8, atol=1e-8)
    torch.testing.assert_close(m.root_force(tau), torch.zeros(6, 6, dtype=torch.float64), rtol=0, atol=1e-8)


def test_the_torques_change_the_external_force():
    m = model("diagonal")
    z = torch.randn(4, 36, dtype=torch.float64)
    u = torch.randn(4, 12, dtype=torch.float64)
    h1 = m.terms(z[:, :18], z[:, 18:], u)[3]
    h2 = m.terms(z[:, :18], z[:, 18:], u + 1.0)[3]
    assert (h1 - h2).abs().max() > 1e-6


def test_missing_torques_and_the_planners_give_clear_errors():
    m = model("full")
    z = torch.randn(3, 36, dtype=torch.float64)
    with pytest.raises(ValueError, match="reads the torques"):
        m.inverse(z[:, :18], z[:, 18:], torch.zeros(3, 18, dtype=torch.float64))
    with pytest.raises(ValueError, match="force_sees_torques"):
        PlannerNetworks.from_models(m, torch.nn.Linear(36, 12), torch.nn.Linear(48, 1), torch.nn.Linear(36, 1))


def test_inverse_loss_trains_with_teacher_forced_torques():
    torch.manual_seed(1)
    m = LagrangianDynamics(LagrangianConfig(mass="full", objective="inverse", hidden=(16, 16), force_sees_torques=True))
    batch = {"z": torch.randn(64, 36), "torques": torch.randn(64, 12), "z_next": torch.randn(64, 36)}
    m.fit_normalization(batch["z"], batch["torques"], batch["z_next"])
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    first = float(m.loss(batch).detach())
    for _ in range(60):
        opt.zero_grad()
        m.loss(batch).backward()
        opt.step()
    assert float(m.loss(batch).detach()) < 0.5 * first
