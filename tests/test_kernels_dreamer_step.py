"""The fused Dreamer step (one launch of the four networks per step) on Warp's CPU device,
against the float64 PyTorch rollout of Algorithm 1 and the layer-by-layer path."""

import dataclasses

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels import dreamer_step, trajectory
from pepc_warp.kernels.block_mlp import SHARED_FLOATS, block_layout
from pepc_warp.kernels.forward_dynamics import forward_solve
from pepc_warp.kernels.lagrangian import NQ, NU, LagrangianWorkspace, lagrangian_terms
from pepc_warp.planning import InverseDynamicsPlanner, PlannerConfig, random_networks, warp_networks
from pepc_warp.planning import reference as ref
from pepc_warp.robots import go1

DEV = "cpu"
TOL = 1e-4
CFG = PlannerConfig(horizon=5, iterations=1, samples=6, policy_samples=2, elites=2)


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def states(n, rng):
    z = np.zeros((n, 36), dtype=np.float32)
    z[:, 2] = go1.NOMINAL_BASE_HEIGHT
    z[:, 6:18] = go1.DEFAULT_JOINT_POS + 0.05 * rng.standard_normal((n, 12))
    z[:, 18:] = 0.5 * rng.standard_normal((n, 18))
    return z


def rollout(planner, z):
    planner._set_state(z)
    trajectory.split_state(planner.z, planner.q0, planner.qdot0)
    planner._dreamer_rollout()
    return planner.q_rl.numpy(), planner.a_rl.numpy()


@pytest.mark.parametrize("mode", ["fused", "layers"])
@pytest.mark.parametrize(
    ("mass_kind", "hidden", "activation"),
    [("full", (32, 24), "tanh"), ("diagonal", (20, 16, 24), "elu"), ("full", (40,), "softplus")],
)
def test_rollout_matches_float64_reference(mass_kind, hidden, activation, mode):
    seed = int(np.random.SeedSequence().entropy % (2**31))  # fresh inputs each run (printed on failure)
    rng = np.random.default_rng(seed)
    nets = random_networks(hidden=hidden, mass_kind=mass_kind, activation=activation, seed=seed % 1000)
    planner = InverseDynamicsPlanner(warp_networks(nets, DEV), dataclasses.replace(CFG, dreamer_step=mode), 3, DEV)
    assert (planner._fused is not None) == (mode == "fused")
    z = states(3, rng)
    q_rl, a_rl = rollout(planner, z)
    zt = torch.as_tensor(z, dtype=torch.float64)
    q_ref, a_ref = ref.dreamer_rollout(nets.to(torch.float64), zt[:, :18], zt[:, 18:], CFG.horizon)
    assert rel_err(q_rl, q_ref.detach()) < TOL, f"seed {seed}"
    assert rel_err(a_rl, a_ref.detach()) < TOL, f"seed {seed}"


def test_fused_step_matches_layer_path():
    """One step's Lagrangian terms in the workspace (o, Mdot qdot, dK/dx, dV/dx, H), the torques,
    the in-kernel solve and the next state, against the layer path's terms and solve."""
    rng = np.random.default_rng()
    for mass_kind in ("full", "diagonal"):
        nets = warp_networks(random_networks(hidden=(24, 24), mass_kind=mass_kind, seed=int(rng.integers(1000))), DEV)
        b = 2
        q0 = rng.normal(size=(b, NQ)).astype(np.float32) * 0.3
        qd0 = rng.normal(size=(b, NQ)).astype(np.float32) * 2.0
        q, qd = wp.array(q0, device=DEV), wp.array(qd0, device=DEV)
        q_default = wp.array(go1.DEFAULT_JOINT_POS, dtype=float, device=DEV)
        limit = wp.array(go1.TORQUE_LIMIT, dtype=float, device=DEV)
        step = dreamer_step.DreamerStep(nets.dynamics, nets.policy, b, q_default, limit, 20.0, 0.5, go1.ACTION_SCALE,
                                        nets.dt)  # fmt: skip
        ws_fused = LagrangianWorkspace(nets.dynamics, b, DEV, hidden=nets.max_hidden, concurrent=False)
        u = wp.zeros((b, NU), dtype=float, device=DEV)
        q_rl, a_rl = wp.zeros((b, 3, NQ), dtype=float, device=DEV), wp.zeros((b, 3, NU), dtype=float, device=DEV)
        qdd = dreamer_step.fused_dreamer_step(step, ws_fused, q, qd, 1, u, q_rl, a_rl)
        ws = LagrangianWorkspace(nets.dynamics, b, DEV, hidden=nets.max_hidden, concurrent=False)
        q_ref, qd_ref = wp.array(q0, device=DEV), wp.array(qd0, device=DEV)
        lagrangian_terms(ws, q_ref, qd_ref)
        for name in ("o", "mdv", "gk", "gk_scale", "gv", "h"):
            assert rel_err(getattr(ws_fused, name).numpy(), getattr(ws, name).numpy()) < TOL, (mass_kind, name)
        qdd_ref = forward_solve(ws, q_ref, qd_ref, u, nets.dt, q_ref, qd_ref)
        assert rel_err(qdd.numpy(), qdd_ref.numpy()) < TOL, mass_kind
        assert rel_err(q.numpy(), q_ref.numpy()) < TOL and rel_err(qd.numpy(), qd_ref.numpy()) < TOL
        np.testing.assert_array_equal(q_rl.numpy()[:, 0], q0)  # q_rl[:, step - 1] = q before the step
        assert np.abs(a_rl.numpy()[:, 1]).max() > 0 and np.abs(u.numpy()).max() > 0
        assert np.all(step.ready.numpy() == 0)  # the mass block reset the per-robot count


def test_auto_choice_and_bad_input():
    nets = warp_networks(random_networks(hidden=(8, 8), seed=0), DEV)
    assert dreamer_step.use_fused(nets.dynamics, nets.policy, 1, DEV)  # the CPU always fuses
    planner = InverseDynamicsPlanner(nets, dataclasses.replace(CFG, dreamer_step="layers"), 1, DEV)
    assert planner._fused is None
    with pytest.raises(ValueError, match="dreamer_step"):
        PlannerConfig(dreamer_step="megakernel")
    wide = warp_networks(random_networks(hidden=(dreamer_step.MAX_WIDTH + 8,), seed=0), DEV)
    assert not dreamer_step.fused_supported(wide.dynamics, wide.policy)
    with pytest.raises(ValueError, match="wide"):
        InverseDynamicsPlanner(wide, dataclasses.replace(CFG, dreamer_step="fused"), 1, DEV)
    with pytest.raises(ValueError, match="shared memory"):
        block_layout(SHARED_FLOATS // 4, 3)
    step = dreamer_step.DreamerStep(
        nets.dynamics, nets.policy, 2, wp.zeros(NU, dtype=float, device=DEV), wp.zeros(NU, dtype=float, device=DEV),
        20.0, 0.5, go1.ACTION_SCALE, 0.02,
    )  # fmt: skip
    ws = LagrangianWorkspace(nets.dynamics, 2, DEV, concurrent=False)
    q = wp.zeros((2, NQ), dtype=float, device=DEV)
    rl = wp.zeros((2, 3, NQ), dtype=float, device=DEV), wp.zeros((2, 3, NU), dtype=float, device=DEV)
    with pytest.raises(ValueError, match="must be"):
        dreamer_step.fused_dreamer_step(step, ws, q, q, 0, wp.zeros((2, 6), dtype=float, device=DEV), *rl)
    with pytest.raises(ValueError, match="outside"):
        dreamer_step.fused_dreamer_step(step, ws, q, q, 3, wp.zeros((2, NU), dtype=float, device=DEV), *rl)
    with pytest.raises(ValueError, match="block_dim"):
        dreamer_step.DreamerStep(nets.dynamics, nets.policy, 1, q[0], q[0], 1.0, 1.0, 1.0, 0.02, block_dim=48)
