"""Integration inside the control step (``LagrangianConfig.integrator`` / ``.substeps``): the default is
the old single Euler step bit for bit, other schemes match plain float64 loops, advance the exact
equations of motion to the continuous-time motion at their order, and the inverse map and the Warp
planners refuse them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pepc_warp.models.dreamer import Dreamer, PDTorqueModel
from pepc_warp.models.evaluation import as_dataset, torque_error
from pepc_warp.models.integration import integrate
from pepc_warp.models.lagrangian import LagrangianConfig, LagrangianDynamics
from pepc_warp.models.systems import CartPendulum, PolarArm
from pepc_warp.models.variants import make_dynamics
from pepc_warp.planning.networks import PlannerNetworks

NQ, NU = 18, 12
BATCH = 7
HIDDEN = (16, 16)
CONTROL_STEPS = 10
"""Control steps of the open-loop rollouts of the exact systems."""
REFERENCE_STEPS = 200
"""RK4 steps per control step of the fine reference integration."""


def model(mass: str, dtype=torch.float64, **cfg) -> LagrangianDynamics:
    torch.manual_seed(0)
    return LagrangianDynamics(LagrangianConfig(mass=mass, hidden=HIDDEN, **cfg)).to(dtype)


def random_inputs(seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    z = torch.randn(BATCH, 2 * NQ, generator=gen, dtype=torch.float64)
    u = 5.0 * torch.randn(BATCH, NU, generator=gen, dtype=torch.float64)
    return z, u


def rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.detach().double() - b.detach()).abs().max() / b.detach().abs().max())


def plain_reference(m: LagrangianDynamics, z, u, integrator: str, substeps: int) -> torch.Tensor:
    """The scheme written out in float64 on the model's public ``forward_accel``."""
    h = m.cfg.dt / substeps
    q, qd = z[:, :NQ], z[:, NQ:]
    for _ in range(substeps):
        if integrator == "euler":
            qd = qd + m.forward_accel(q, qd, u) * h
            q = q + qd * h
        else:
            qd_mid = qd + m.forward_accel(q, qd, u) * (h / 2)
            qdd_mid = m.forward_accel(q + qd * (h / 2), qd_mid, u)
            q, qd = q + qd_mid * h, qd + qdd_mid * h
    return torch.cat([q, qd], dim=-1)


@pytest.mark.parametrize("mass", ["full", "diagonal"])
def test_the_default_is_the_old_single_euler_step_bit_for_bit(mass):
    m = model(mass, torch.float32)
    z, u = (t.float() for t in random_inputs())
    q, qd = z[:, :NQ], z[:, NQ:]
    qd_next = qd + m.forward_accel(q, qd, u) * m.cfg.dt  # the update before issue 30
    old = torch.cat([q + qd_next * m.cfg.dt, qd_next], dim=-1)
    assert torch.equal(m.step(z, u), old)


@pytest.mark.parametrize("mass", ["full", "diagonal"])
@pytest.mark.parametrize("integrator", ["euler", "midpoint"])
@pytest.mark.parametrize("substeps", [1, 2, 4])
def test_the_step_matches_a_plain_float64_loop(mass, integrator, substeps):
    m64 = model(mass, integrator=integrator, substeps=substeps)
    m32 = model(mass, torch.float32, integrator=integrator, substeps=substeps)
    z, u = random_inputs()
    ref = plain_reference(m64, z, u, integrator, substeps)
    assert rel_err(m64.step(z, u), ref) < 1e-12
    assert rel_err(m32.step(z.float(), u.float()), ref) < 1e-5


def test_the_schemes_differ_where_they_should():
    z, u = random_inputs()
    one, two, mid = (model("full", **kw).step(z, u) for kw in ({}, {"substeps": 2}, {"integrator": "midpoint"}))
    assert rel_err(one, two) > 1e-6 and rel_err(one, mid) > 1e-6


def rk4_reference(system, z: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``REFERENCE_STEPS`` classic RK4 steps over one control step of the exact equations of motion."""
    nq, h = system.nq, system.dt / REFERENCE_STEPS

    def rate(x):
        return np.concatenate([x[..., nq:], system.accel(x[..., :nq], x[..., nq:], u)], -1)

    for _ in range(REFERENCE_STEPS):
        k1 = rate(z)
        k2 = rate(z + 0.5 * h * k1)
        k3 = rate(z + 0.5 * h * k2)
        k4 = rate(z + h * k3)
        z = z + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return z


@pytest.mark.parametrize("system_cls", [CartPendulum, PolarArm])
@pytest.mark.parametrize(("integrator", "order"), [("euler", 1), ("midpoint", 2)])
def test_substeps_of_the_exact_motion_approach_a_fine_integration(system_cls, integrator, order):
    """Open-loop over ``CONTROL_STEPS`` control steps of 20 ms: halving the substep cuts the error by
    about ``2^order``."""
    rng = np.random.default_rng(0)
    exact = system_cls()
    z0 = exact.sample_states(rng, 32)
    torques = [exact.sample_torques(rng, z0) for _ in range(CONTROL_STEPS)]
    ref = z0
    for u in torques:
        ref = rk4_reference(exact, ref, u)
    errors = []
    for k in (1, 2, 4, 8):
        system, z = system_cls(substeps=k, integrator=integrator), z0
        for u in torques:
            z = system.step(z, u)
        errors.append(np.abs(z - ref).max() / np.abs(ref).max())
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert (ratios > 0.8 * 2**order).all(), (errors, ratios)


def test_midpoint_beats_euler_at_the_same_cost_on_the_cart_pendulum():
    """Two accelerations per control step either way: one midpoint step against two Euler substeps."""
    rng = np.random.default_rng(1)
    exact = CartPendulum()
    z0 = exact.sample_states(rng, 32)
    u = exact.sample_torques(rng, z0)
    ref = rk4_reference(exact, z0, u)
    err = {s: np.abs(CartPendulum(**s_kw).step(z0, u) - ref).max() for s, s_kw in
           (("euler", {"substeps": 2}), ("midpoint", {"integrator": "midpoint"}))}  # fmt: skip
    assert err["midpoint"] < 0.5 * err["euler"]


def test_the_forward_loss_trains_through_the_substeps():
    """Gradients of the step (what the forward loss backpropagates) against finite differences."""
    torch.manual_seed(0)
    cfg = LagrangianConfig(mass="full", hidden=(8,), nq=2, nu=1, integrator="midpoint", substeps=2, force_reg=0.1)
    m = LagrangianDynamics(cfg).double()
    z = torch.randn(3, 4, dtype=torch.float64, requires_grad=True)
    u = torch.randn(3, 1, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(m.step, (z, u))
    loss = m.loss({"z": z.detach(), "torques": u.detach(), "z_next": torch.randn(3, 4, dtype=torch.float64)})
    loss.backward()
    grads = [p.grad for p in m.parameters() if p.grad is not None]  # V's output bias has none: G = dV/dq
    assert len(grads) > len(list(m.parameters())) // 2 and all(torch.isfinite(g).all() for g in grads)


def test_the_dream_rolls_the_configured_step():
    dyn = model("diagonal", substeps=3)
    dreamer = Dreamer(dyn, PDTorqueModel(nq=NQ), hidden=HIDDEN).double()
    z, _ = random_inputs()
    dream = dreamer.dream(z, horizon=2)
    z1 = dyn.step(z, dream.torques[:, 0])
    torch.testing.assert_close(dream.states[:, 0], z1, rtol=0, atol=0)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_substeps_must_be_a_positive_integer(bad):
    with pytest.raises(ValueError, match="substeps"):
        LagrangianConfig(substeps=bad)
    with pytest.raises(ValueError, match="substeps"):
        CartPendulum(substeps=bad)
    with pytest.raises(ValueError, match="substeps"):
        integrate(lambda q, qd: q, 0.0, 0.0, 0.02, substeps=bad)


def test_an_unknown_integrator_is_refused():
    with pytest.raises(ValueError, match="integrator"):
        LagrangianConfig(integrator="rk4")
    with pytest.raises(ValueError, match="integrator"):
        PolarArm(integrator="verlet")


@pytest.mark.parametrize("objective", ["inverse", "both"])
@pytest.mark.parametrize("cfg", [{"substeps": 2}, {"integrator": "midpoint"}])
def test_the_inverse_objective_refuses_other_integration(objective, cfg):
    with pytest.raises(ValueError, match="substeps") as err:
        LagrangianConfig(objective=objective, **cfg)
    assert "integrator" in str(err.value)
    with pytest.raises(ValueError, match="substeps"):
        make_dynamics("lnn_inverse", **cfg)


def test_a_transition_implies_no_single_acceleration_under_substeps():
    m = model("full", substeps=2)
    z, u = random_inputs()
    with pytest.raises(ValueError, match="substeps"):
        m.accelerations_from_transition(z, m.step(z, u))
    z_next = m.step(z, u).detach()
    data = as_dataset({"z": z[None], "u": u[None], "z_next": z_next[None], "done": torch.zeros(1, BATCH)})
    with pytest.raises(ValueError, match="substeps"):
        torque_error(m, data)  # the inverse error of a map that is not this model's inverse


@pytest.mark.parametrize("variant", ["ours", "delan", "lnn_forward"])
@pytest.mark.parametrize("cfg", [{"substeps": 2}, {"integrator": "midpoint"}])
def test_the_warp_planners_refuse_other_integration(variant, cfg):
    dyn = make_dynamics(variant, hidden=HIDDEN, **cfg)
    dreamer = Dreamer(dyn, hidden=HIDDEN)
    with pytest.raises(ValueError, match="substeps"):
        PlannerNetworks.from_dreamer(dreamer)
