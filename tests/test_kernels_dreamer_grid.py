"""The grid rollout (the whole Dreamer rollout in one launch, one launch per phase on the CPU) on
Warp's CPU device, against the float64 PyTorch rollout of Algorithm 1 and the layer path."""

import dataclasses

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels import dreamer_grid, dreamer_grid_phases, trajectory
from pepc_warp.kernels.lagrangian import NQ, NU
from pepc_warp.planning import InverseDynamicsPlanner, PlannerConfig, random_networks, warp_networks
from pepc_warp.planning import reference as ref
from pepc_warp.robots import go1

DEV = "cpu"
TOL = 1e-4
CFG = PlannerConfig(horizon=5, iterations=2, samples=6, policy_samples=2, elites=2)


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
    return planner.q_rl.numpy().copy(), planner.a_rl.numpy().copy()


@pytest.mark.parametrize(
    ("mass_kind", "hidden", "activation", "robots"),
    [("full", (32, 24), "tanh", 3), ("diagonal", (20, 16, 24), "elu", 2), ("full", (40,), "softplus", 1)],
)
def test_grid_rollout_matches_float64_reference(mass_kind, hidden, activation, robots):
    seed = int(np.random.SeedSequence().entropy % (2**31))  # fresh inputs each run (printed on failure)
    rng = np.random.default_rng(seed)
    nets = random_networks(hidden=hidden, mass_kind=mass_kind, activation=activation, seed=seed % 1000)
    planner = InverseDynamicsPlanner(warp_networks(nets, DEV), dataclasses.replace(CFG, dreamer_step="grid"), robots,
                                     DEV)  # fmt: skip
    assert planner._grid is not None
    assert planner._grid.phases_per_step == 2 * (len(hidden) + 1) + 1  # 2 L + 1 phases for L layers
    z = states(robots, rng)
    q_rl, a_rl = rollout(planner, z)
    zt = torch.as_tensor(z, dtype=torch.float64)
    q_ref, a_ref = ref.dreamer_rollout(nets.to(torch.float64), zt[:, :18], zt[:, 18:], CFG.horizon)
    assert rel_err(q_rl, q_ref.detach()) < TOL, f"seed {seed}"
    assert rel_err(a_rl, a_ref.detach()) < TOL, f"seed {seed}"
    q_again, a_again = rollout(planner, z)  # the buffers are reused: a second rollout is the same
    np.testing.assert_array_equal(q_again, q_rl)
    np.testing.assert_array_equal(a_again, a_rl)
    np.testing.assert_allclose(planner._rq.numpy(), q_rl[:, -1], rtol=0, atol=0)  # the final state q_H


@pytest.mark.parametrize("robots", [1, 3])
def test_factor_blocks_ahead_match_the_solve_in_place(robots):
    """Factor blocks (M^-1 while the heads and adjoint phases run; the solve multiplies by it) give
    the float64 rollout and the in-solve Cholesky's; a diagonal mass has nothing to factor."""
    seed = int(np.random.SeedSequence().entropy % (2**31))
    rng = np.random.default_rng(seed)
    nets = random_networks(hidden=(32, 24), mass_kind="full", seed=seed % 1000)
    wn = warp_networks(nets, DEV)
    qd, lim = (wp.array(a, dtype=float, device=DEV) for a in (go1.DEFAULT_JOINT_POS, go1.TORQUE_LIMIT))
    pd = dict(q_default=qd, torque_limit=lim, kp=CFG.kp, kd=CFG.kd, action_scale=go1.ACTION_SCALE)
    z = states(robots, rng)
    q0, v0 = (wp.array(a, dtype=float, device=DEV) for a in (z[:, :NQ], z[:, NQ:]))
    out = {}
    for ahead in (False, True):
        roll = dreamer_grid.GridDreamerRollout(wn.dynamics, wn.policy, robots, **pd, dt=wn.dt, factor_ahead=ahead)
        assert roll.factor_ahead == ahead and roll.grid == robots * (1 + ahead)  # one factor block per robot
        q, v = wp.zeros_like(q0), wp.zeros_like(v0)
        q_rl = wp.zeros((robots, CFG.horizon, NQ), dtype=float, device=DEV)
        a_rl = wp.zeros((robots, CFG.horizon, NU), dtype=float, device=DEV)
        dreamer_grid.grid_rollout(roll, q0, v0, q, v, q_rl, a_rl)
        out[ahead] = q_rl.numpy(), a_rl.numpy()
    zt = torch.as_tensor(z, dtype=torch.float64)
    q_ref, a_ref = ref.dreamer_rollout(nets.to(torch.float64), zt[:, :18], zt[:, 18:], CFG.horizon)
    assert rel_err(out[True][0], q_ref.detach()) < TOL, f"seed {seed}"
    assert rel_err(out[True][1], a_ref.detach()) < TOL, f"seed {seed}"
    assert rel_err(out[True][0], out[False][0]) < TOL
    diag = warp_networks(random_networks(hidden=(16,), mass_kind="diagonal", seed=1), DEV)
    roll = dreamer_grid.GridDreamerRollout(diag.dynamics, diag.policy, robots, **pd, dt=diag.dt, factor_ahead=True)
    assert not roll.factor_ahead


def test_grid_plan_matches_layers():
    """A whole control step (two, with the warm start) plans the same targets whichever path rolls
    the Dreamer out."""
    rng = np.random.default_rng()
    nets = warp_networks(random_networks(hidden=(24, 24), seed=int(rng.integers(1000))), DEV)
    z = states(2, rng)
    targets = {}
    for mode in ("grid", "layers"):
        cfg = dataclasses.replace(CFG, dreamer_step=mode, precision="float32")
        planner = InverseDynamicsPlanner(nets, cfg, 2, DEV)
        planner.plan(z)
        targets[mode] = planner.plan(z).numpy().copy()
    assert np.isfinite(targets["grid"]).all()
    assert rel_err(targets["grid"], targets["layers"]) < TOL


def test_grid_bad_input():
    nets = warp_networks(random_networks(hidden=(8, 8), seed=0), DEV)
    assert not dreamer_grid.use_grid(nets.dynamics, nets.policy, 1, DEV)  # the CPU runs the layer path
    assert dreamer_grid.supported(nets.dynamics, nets.policy, dreamer_grid.MAX_ROBOTS)
    assert not dreamer_grid.supported(nets.dynamics, nets.policy, dreamer_grid.MAX_ROBOTS + 1)
    with pytest.raises(ValueError, match="robots"):
        InverseDynamicsPlanner(nets, dataclasses.replace(CFG, dreamer_step="grid"), dreamer_grid.MAX_ROBOTS + 1, DEV)
    wide = warp_networks(random_networks(hidden=(dreamer_grid.MAX_WIDTH + 8,), seed=0), DEV)
    assert not dreamer_grid.supported(wide.dynamics, wide.policy, 1)
    zeros = wp.zeros(NU, dtype=float, device=DEV)
    with pytest.raises(ValueError, match="block_dim"):
        dreamer_grid.GridDreamerRollout(nets.dynamics, nets.policy, 1, q_default=zeros, torque_limit=zeros, kp=1.0,
                                        kd=1.0, action_scale=1.0, dt=0.02, block_dim=48)  # fmt: skip
    roll = dreamer_grid.GridDreamerRollout(nets.dynamics, nets.policy, 2, q_default=zeros, torque_limit=zeros, kp=20.0,
                                           kd=0.5, action_scale=0.25, dt=0.02)  # fmt: skip
    q = wp.zeros((2, NQ), dtype=float, device=DEV)
    q_rl, a_rl = wp.zeros((2, 3, NQ), dtype=float, device=DEV), wp.zeros((2, 3, NU), dtype=float, device=DEV)
    with pytest.raises(ValueError, match="qdot0 must have shape"):
        dreamer_grid.grid_rollout(roll, q, wp.zeros((1, NQ), dtype=float, device=DEV), q, q, q_rl, a_rl)
    with pytest.raises(ValueError, match="q_rl, a_rl"):
        dreamer_grid.grid_rollout(roll, q, q, q, q, q_rl, wp.zeros((2, 4, NU), dtype=float, device=DEV))
    stamps = wp.zeros((roll.grid, roll.phases(3) + 1, 2), dtype=wp.int64, device=DEV)
    with pytest.raises(ValueError, match="phase stamps need a CUDA device"):
        dreamer_grid.grid_rollout(roll, q, q, q, q, q_rl, a_rl, stamps=stamps)


@wp.kernel(enable_backward=False)
def _deal_kernel(work: int, nb: int, nw: int, total: int, heads: int, taken: wp.array2d[int], count: wp.array[int]):
    blk, wid = wp.tid()
    spread = dreamer_grid_phases.item_spread(work, nb, nw, total, heads != 0)
    item = dreamer_grid_phases.first_item(blk, wid, work, nb, spread, total)
    while item < total:
        wp.atomic_add(count, item, 1)
        taken[blk, wid] += 1
        item += spread * nw


@pytest.mark.parametrize(("work", "nb", "nw", "total", "heads"), [
    (15, 1, 8, 27, 0), (15, 1, 8, 128, 0), (15, 1, 8, 32, 1), (16, 1, 8, 200, 1), (132, 4, 8, 128, 0),
    (16, 20, 8, 300, 1), (3, 1, 1, 7, 1),
])  # fmt: skip
def test_warp_items_are_dealt_round_the_blocks(work, nb, nw, total, heads):
    """Every warp item of a phase goes to exactly one (block, warp), with CUDA's warps per block:
    round the blocks first (at most one more on one block than on another), past the block items'
    blocks, which in the heads phase take none where the others' warps hold every item."""
    taken = wp.zeros((work, nw), dtype=int, device=DEV)
    count = wp.zeros(total, dtype=int, device=DEV)
    wp.launch(_deal_kernel, dim=(work, nw), inputs=[work, nb, nw, total, heads, taken, count], device=DEV)
    np.testing.assert_array_equal(count.numpy(), 1)
    per_block = taken.numpy().sum(1)
    busy = (np.arange(work) + work - nb % work) % work  # each block's rank
    spread = work - nb if heads and work > nb and total <= (work - nb) * nw else work
    assert per_block[busy >= spread].sum() == 0
    ranked = per_block[np.argsort(busy)][:spread]
    assert ranked.max() - ranked.min() <= 1 and np.all(np.diff(ranked) <= 0)
