"""Fused per-step kernels against their torch references (pepc_warp.envs.rewards), random inputs."""

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.envs import rewards as R
from pepc_warp.envs.step_kernels import (
    NUM_TERMS,
    REWARD_TERMS,
    TERMINATION_CAUSES,
    ObsParams,
    StepParams,
    observations_kernel,
    resample_commands_kernel,
    rewards_kernel,
)

N, L = 257, 13


def _wp(t, dtype=wp.float32):
    return wp.from_torch(t.contiguous(), dtype=dtype)


def _params(g, scales):
    p = StepParams()
    p.dt, p.tracking_sigma, p.air_time_target, p.only_positive = 0.02, 0.25, 0.5, 0
    p.max_episode_length, p.resample_steps = 50, 7
    p.cmd_low, p.cmd_high, p.cmd_min_norm = wp.vec3(-1.0, -0.5, -1.0), wp.vec3(1.0, 0.5, 1.0), 0.2
    p.trunk_contact, p.trunk_link, p.max_tilt_cos, p.min_base_height = 1, 0, 0.5, 0.12
    p.head_contact = 1
    p.base_height_target = 0.3
    p.clearance_target = -0.2
    p.head_clearance_target = 0.1
    p.scales = _wp(scales)
    lower = -torch.rand(12, generator=g)
    p.soft_lower, p.soft_upper = _wp(lower), _wp(lower + 1.0)
    penalized = (torch.rand(L, generator=g) < 0.5).int()
    p.penalized_links = _wp(penalized, wp.int32)
    return p, lower, lower + 1.0, penalized


INT_INPUTS = ("finite", "link", "foot", "head")
"""The rewards kernel's int32 inputs."""


def _random_rewards_inputs(g):
    """Random inputs of :func:`rewards_kernel` in its argument order, and its in/out state (``io``)."""
    z = torch.randn(N, 36, generator=g)
    z[:, 2] = 0.1 + 0.3 * torch.rand(N, generator=g)
    ins = {"z": z, "lin": torch.randn(N, 3, generator=g), "ang": torch.randn(N, 3, generator=g)}
    ins["grav"] = torch.nn.functional.normalize(torch.randn(N, 3, generator=g), dim=1)
    ins["finite"] = (torch.rand(N, generator=g) > 0.05).int()
    ins["ground"] = 0.05 * torch.rand(N, generator=g)
    ins["head_clearance"] = 0.2 * torch.rand(N, generator=g) - 0.02  # on both sides of the 0.1 m target
    ins["swing_clearance"] = 0.3 * torch.rand(N, generator=g)
    ins["cmd"], ins["act"], ins["tau"] = (
        torch.randn(N, 3, generator=g),
        torch.randn(N, 12, generator=g),
        10 * torch.randn(N, 12, generator=g),
    )
    ins["link"] = (torch.rand(N, L, generator=g) < 0.2).int()
    ins["foot"] = (torch.rand(N, 4, generator=g) < 0.5).int()
    ins["head"] = (torch.rand(N, generator=g) < 0.2).int()
    ep_len = torch.randint(0, 60, (N,), generator=g)
    last_act, last_qd = torch.randn(N, 12, generator=g), torch.randn(N, 12, generator=g)
    air = torch.rand(N, 4, generator=g) * (torch.rand(N, 4, generator=g) < 0.7)
    last_foot = (torch.rand(N, 4, generator=g) < 0.5).int()
    sums = torch.randn(N, NUM_TERMS, generator=g)
    return ins, (ep_len, last_act, last_qd, air, last_foot, sums)


def _launch_rewards(p, ins, io):
    """:func:`rewards_kernel` on the CPU; returns the in/out state after it (copies of ``io``), the
    per-term values, the rewards, the terminated and time-out flags and the termination causes."""
    io = [t.clone() for t in io]
    terms, rew = torch.zeros(N, NUM_TERMS), torch.zeros(N)
    term_o, to_o = torch.zeros(N, dtype=torch.bool), torch.zeros(N, dtype=torch.bool)
    cause = torch.full((N,), -1, dtype=torch.int32)
    wp.launch(
        rewards_kernel,
        dim=N,
        device="cpu",
        inputs=[p] + [_wp(t, wp.int32) if k in INT_INPUTS else _wp(t) for k, t in ins.items()],
        outputs=[
            _wp(io[0], wp.int64),
            _wp(io[1]),
            _wp(io[2]),
            _wp(io[3]),
            _wp(io[4], wp.int32),
            _wp(io[5]),
            _wp(terms),
            _wp(rew),
            _wp(term_o, wp.bool),
            _wp(to_o, wp.bool),
            _wp(cause, wp.int32),
        ],
    )
    return io, terms, rew, term_o, to_o, cause


def test_rewards_kernel_matches_torch_reference():
    g = torch.Generator().manual_seed(int(np.random.default_rng().integers(1 << 30)))
    scales = torch.randn(NUM_TERMS, generator=g)
    p, lower, upper, penalized = _params(g, scales)
    ins, state = _random_rewards_inputs(g)
    z, lin, ang, grav, finite, ground, head_clear, swing_clear, cmd, act, tau, link, foot, head = ins.values()
    ep_len, last_act, last_qd, air, last_foot, sums = state
    io, terms, rew, term_o, to_o, _ = _launch_rewards(p, ins, state)
    # reference (float64, legged_gym formulas)
    d = lambda t: t.double()  # noqa: E731
    rules = {"trunk_contact": True, "head_contact": True, "max_tilt_cos": 0.5, "min_base_height": 0.12}
    terminated = R.termination_causes(finite, link[:, 0], head, grav, z[:, 2] - ground, **rules) != 0
    ep_new = ep_len + 1
    contact = foot.bool()
    filt = contact | last_foot.bool()
    first = (air > 0) & filt
    air_new = air + 0.02
    ref = {
        "tracking_lin_vel": R.tracking_lin_vel(d(cmd), d(lin), 0.25),
        "tracking_ang_vel": R.tracking_ang_vel(d(cmd), d(ang), 0.25),
        "lin_vel_z": R.lin_vel_z(d(lin)),
        "ang_vel_xy": R.ang_vel_xy(d(ang)),
        "torques": R.torques(d(tau)),
        "dof_acc": R.dof_acc(d(z[:, 24:36]), d(last_qd), 0.02),
        "action_rate": R.action_rate(d(act), d(last_act)),
        "feet_air_time": R.feet_air_time(first, d(air_new), d(cmd), 0.5),
        "collision": R.collision(link, torch.nonzero(penalized).flatten()).double(),
        "dof_pos_limits": R.dof_pos_limits(d(z[:, 6:18]), d(lower), d(upper)),
        "orientation": R.orientation(d(grav)),
        "base_height": R.base_height(d(z[:, 2]), d(ground), 0.3),
        "foot_clearance": R.foot_clearance(d(z[:, 6:18]), d(z[:, 24:36]), d(ang), -0.2),
        "head_clearance": R.head_clearance(d(head_clear), 0.1),
        "swing_clearance": d(swing_clear),
        "termination": terminated.double(),
    }
    ref_terms = torch.stack([ref[k] for k in REWARD_TERMS], dim=1) * d(scales)
    rel = (terms.double() - ref_terms).abs() / (ref_terms.abs() + 1e-3)
    assert rel.max() < 1e-4, (rel.max(0).values, REWARD_TERMS)
    torch.testing.assert_close(rew.double(), ref_terms.sum(1), rtol=1e-4, atol=1e-3)
    torch.testing.assert_close(io[5].double(), d(sums) + ref_terms, rtol=1e-4, atol=1e-3)
    assert torch.equal(term_o, terminated)
    assert torch.equal(to_o, (ep_new >= 50) & ~terminated)
    assert torch.equal(io[0], ep_new)
    torch.testing.assert_close(io[3], air_new * ~filt)
    assert torch.equal(io[4], foot)
    assert torch.equal(io[1], act) and torch.equal(io[2], z[:, 24:36])


@pytest.mark.parametrize("trunk_contact,head_contact", [(1, 1), (1, 0), (0, 1)])
def test_termination_causes_match_torch_reference(trunk_contact, head_contact):
    """Each robot's cause bits are the rules that hold (the head's only with both switches on), and a
    robot terminates exactly where some bit is set."""
    g = torch.Generator().manual_seed(int(np.random.default_rng().integers(1 << 30)))
    p, *_ = _params(g, torch.randn(NUM_TERMS, generator=g))
    p.trunk_contact, p.head_contact = trunk_contact, head_contact
    ins, state = _random_rewards_inputs(g)
    _, _, _, term_o, to_o, cause = _launch_rewards(p, ins, state)
    ref = R.termination_causes(
        ins["finite"], ins["link"][:, 0], ins["head"], ins["grav"], ins["z"][:, 2] - ins["ground"],
        trunk_contact=bool(trunk_contact), head_contact=bool(head_contact), max_tilt_cos=0.5, min_base_height=0.12,
    )  # fmt: skip
    assert torch.equal(cause, ref.int())
    assert torch.equal(term_o, cause != 0) and not (to_o & (cause != 0)).any()
    for i, name in enumerate(TERMINATION_CAUSES):  # every rule fires for some robot and not for others
        bit = (cause >> i) & 1
        off = {"trunk_contact": not trunk_contact, "head_contact": not (trunk_contact and head_contact)}
        if off.get(name, False):
            assert not bit.any(), name
        else:
            assert 0 < int(bit.sum()) < N, name


def test_termination_penalty_is_added_after_the_positive_clip():
    """With only_positive, the other terms' total is clipped at 0 and the termination term added after."""
    g = torch.Generator().manual_seed(int(np.random.default_rng().integers(1 << 30)))
    scales = torch.randn(NUM_TERMS, generator=g)
    scales[REWARD_TERMS.index("lin_vel_z")] = -1e4  # some totals below zero, so that the clip acts
    k_acc = REWARD_TERMS.index("dof_acc")
    scales[k_acc] = -scales[k_acc].abs()  # a positive scale on its ~1e5 values would lift every total above zero
    scales[REWARD_TERMS.index("termination")] = -5.0
    p, *_ = _params(g, scales)
    p.only_positive = 1
    _, terms, rew, term_o, _, _ = _launch_rewards(p, *_random_rewards_inputs(g))
    k = REWARD_TERMS.index("termination")
    others = torch.cat([terms[:, :k], terms[:, k + 1 :]], dim=1).sum(1)
    expected = others.clamp(min=0.0) + terms[:, k]
    torch.testing.assert_close(rew, expected, rtol=1e-5, atol=1e-6)
    assert term_o.any() and (~term_o).any()
    torch.testing.assert_close(terms[:, k], -5.0 * term_o.float())
    clipped = term_o & (others < 0)
    assert clipped.sum() > 5, "the inputs must clip some terminated robots' totals"
    assert (rew[clipped] == -5.0).all(), "the penalty must survive the clip"
    assert (rew[~term_o] >= 0).all()


def test_resample_commands_kernel():
    g = torch.Generator().manual_seed(1)
    p, *_ = _params(g, torch.ones(NUM_TERMS))
    ep_len = torch.arange(N)
    cmd = torch.full((N, 3), 9.0)
    wp.launch(
        resample_commands_kernel, dim=N, inputs=[p, 123, _wp(ep_len, wp.int64), 0], outputs=[_wp(cmd)], device="cpu"
    )
    due = (ep_len + 1) % 7 == 0
    assert (cmd[~due] == 9.0).all()
    new = cmd[due]
    assert (new[:, 0].abs() <= 1).all() and (new[:, 1].abs() <= 0.5).all() and (new[:, 2].abs() <= 1).all()
    norm = torch.norm(new[:, :2], dim=1)
    assert ((norm == 0) | (norm >= 0.2)).all() and new[:, 2].std() > 0.2
    # force=1 resamples every env, and the three components are independent draws
    wp.launch(
        resample_commands_kernel, dim=N, inputs=[p, 321, _wp(ep_len, wp.int64), 1], outputs=[_wp(cmd)], device="cpu"
    )
    assert (cmd != 9.0).all()
    corr = torch.corrcoef(cmd.T)
    assert (corr - torch.eye(3)).abs().max() < 0.3, corr


def test_observations_kernel_matches_torch():
    g = torch.Generator().manual_seed(int(np.random.default_rng().integers(1 << 30)))
    m = 3
    op = ObsParams()
    op.ang_vel, op.joint_pos, op.joint_vel, op.lin_vel, op.clip = 0.25, 1.0, 0.05, 2.0, 100.0
    noise = torch.zeros(45)
    op.noise = _wp(noise)
    op.command_scale = wp.vec3(2.0, 2.0, 0.25)
    default = torch.randn(12, generator=g)
    op.default_joint_pos = _wp(default)
    z, lin, ang, grav = (torch.randn(N, k, generator=g) for k in (36, 3, 3, 3))
    cmd, act = torch.randn(N, 3, generator=g), torch.randn(N, 12, generator=g)
    fr, am, push = torch.rand(N, generator=g), torch.randn(N, generator=g), torch.randn(N, 2, generator=g)
    foot, strength = (torch.rand(N, 4, generator=g) < 0.5).int(), torch.rand(N, 12, generator=g)
    ep_len = torch.randint(0, 3, (N,), generator=g)
    hist = torch.randn(N, m, 45, generator=g)
    hist0 = hist.clone()
    policy, critic = torch.zeros(N, 45), torch.zeros(N, 68)

    def run(seed):
        inputs = [op, seed, z, lin, ang, grav, cmd, act, fr, am, push, foot, strength, ep_len]
        dtypes = {foot.data_ptr(): wp.int32, ep_len.data_ptr(): wp.int64}
        inputs = inputs[:2] + [_wp(t, dtypes.get(t.data_ptr(), wp.float32)) for t in inputs[2:]]
        outputs = [_wp(hist), _wp(policy), _wp(critic)]
        wp.launch(observations_kernel, dim=N, device="cpu", inputs=inputs, outputs=outputs)

    run(7)
    clean = torch.cat(
        [ang * 0.25, grav, cmd * torch.tensor([2.0, 2.0, 0.25]), z[:, 6:18] - default, z[:, 24:36] * 0.05, act], dim=1
    )
    torch.testing.assert_close(policy, clean)  # no noise configured
    ref_critic = torch.cat([clean, lin * 2.0, fr[:, None], am[:, None], push, foot.float(), strength], dim=1)
    torch.testing.assert_close(critic, ref_critic)
    fresh = ep_len == 0
    torch.testing.assert_close(hist[fresh], clean[fresh].unsqueeze(1).expand(-1, m, -1))
    torch.testing.assert_close(hist[~fresh, :-1], hist0[~fresh, 1:])
    torch.testing.assert_close(hist[~fresh, -1], clean[~fresh])
    # noise: uniform within the configured half-width, zero-mean
    op.noise = _wp(torch.full((45,), 0.1))
    run(8)
    err = policy - clean
    assert err.abs().max() <= 0.1 + 1e-6 and err.abs().mean() > 0.03 and err.mean().abs() < 0.01


def _random_grid(rng, terrain):
    """A random height grid (or flat ground) as kernel data and as a float64 torch height function."""
    from pepc_warp.terrains import interpolate_heights
    from pepc_warp.terrains.height_scan import HeightGridData, flat_grid_data

    if terrain == "flat":
        return flat_grid_data("cpu"), lambda xy: torch.zeros(xy.shape[:-1], dtype=torch.float64)
    heights = rng.uniform(-0.3, 0.3, size=(23, 31))
    origin, cell = (-1.2, -0.8), 0.1
    grid = HeightGridData()
    grid.heights = wp.array(heights, dtype=float, device="cpu")
    grid.origin, grid.inv_cell = wp.vec2(*origin), 1.0 / cell
    return grid, lambda xy: torch.from_numpy(interpolate_heights(heights, origin, cell, xy.numpy()))


@pytest.mark.parametrize("terrain", ["grid", "flat"])
def test_head_clearance_kernel_matches_torch_reference(terrain):
    """The lowest head point over the terrain, kernel against ``rewards.lowest_clearance`` (float64)
    on random poses over a random height grid, and over flat ground."""
    from pepc_warp.envs.actuators import JointLayout
    from pepc_warp.envs.state_kernels import launch_head_clearance
    from pepc_warp.robots import go1

    rng = np.random.default_rng()
    n, per_world = 64, 19
    grid, height_of = _random_grid(rng, terrain)
    pos = np.stack([rng.uniform(-1.5, 2.2, n), rng.uniform(-1.0, 1.6, n), rng.uniform(0.1, 0.6, n)], axis=1)
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    joint_q = np.zeros((n, per_world))
    joint_q[:, :3], joint_q[:, 3:7] = pos, quat
    layout = JointLayout()
    layout.coords_per_world, layout.dofs_per_world, layout.q_offset, layout.qd_offset = per_world, 18, 7, 6
    points = np.asarray(go1.HEAD_CLEARANCE_POINTS)
    out = wp.zeros(n, dtype=float, device="cpu")
    launch_head_clearance(
        layout,
        wp.array(joint_q.ravel(), dtype=float, device="cpu"),
        grid,
        wp.array(points, dtype=wp.vec3, device="cpu"),
        out,
        "cpu",
    )
    ref = R.lowest_clearance(torch.from_numpy(pos), torch.from_numpy(quat), torch.from_numpy(points), height_of)
    np.testing.assert_allclose(out.numpy(), ref.numpy(), rtol=1e-5, atol=2e-6)
    assert float(ref.std()) > 0.05, "the poses must spread the clearance"


@pytest.mark.parametrize("terrain", ["grid", "flat"])
def test_swing_clearance_kernel_matches_torch_reference(terrain):
    """The feet's shortfall below the clearance target times their planar world speed, kernel against
    ``rewards.swing_clearance`` (float64) on random states over a random height grid and flat ground."""
    from pepc_warp.envs.state_kernels import launch_swing_clearance
    from pepc_warp.robots import go1

    rng = np.random.default_rng()
    n = 96
    grid, height_of = _random_grid(rng, terrain)
    z = np.zeros((n, 36))
    z[:, 0], z[:, 1], z[:, 2] = rng.uniform(-1.5, 2.2, n), rng.uniform(-1.0, 1.6, n), rng.uniform(0.15, 0.6, n)
    z[:, 3:5], z[:, 5] = rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(-np.pi, np.pi, n)
    z[:, 6:18] = go1.DEFAULT_JOINT_POS + rng.uniform(-0.6, 0.6, (n, 12))
    z[:, 18:36] = rng.normal(scale=1.0, size=(n, 18))
    ang = rng.normal(size=(n, 3))
    out = wp.zeros(n, dtype=float, device="cpu")
    target = 0.12
    launch_swing_clearance(
        wp.array(z, dtype=float, device="cpu"), wp.array(ang, dtype=float, device="cpu"), grid, target, out, "cpu"
    )
    ref = R.swing_clearance(torch.from_numpy(z), torch.from_numpy(ang), height_of, target)
    np.testing.assert_allclose(out.numpy(), ref.numpy(), rtol=1e-4, atol=1e-6)
    assert float(ref.std()) > 0.02 and 0.05 < float((ref == 0).double().mean()) < 0.95, "mixed shortfalls"


def test_feet_world_velocity_is_the_rate_of_their_position():
    """``rewards.feet_world``'s velocities are the time derivative of its positions along z's rates, with
    the body-frame angular velocity that the Euler-angle rates give."""
    from pepc_warp.envs.coords import omega_to_rpy_rates_np, rpy_to_matrix_np
    from pepc_warp.robots import go1

    rng = np.random.default_rng()
    n = 32
    z = np.zeros((n, 36))
    z[:, :3], z[:, 3:5], z[:, 5] = rng.normal(size=(n, 3)), rng.uniform(-0.6, 0.6, (n, 2)), rng.uniform(-3, 3, n)
    z[:, 6:18] = go1.DEFAULT_JOINT_POS + rng.uniform(-0.5, 0.5, (n, 12))
    omega_w = rng.normal(size=(n, 3))
    z[:, 18:21], z[:, 24:36] = rng.normal(size=(n, 3)), rng.normal(size=(n, 12))
    z[:, 21:24] = omega_to_rpy_rates_np(z[:, 3:6], omega_w)
    omega_b = np.einsum("nji,nj->ni", rpy_to_matrix_np(z[:, 3:6]), omega_w)
    zt = torch.from_numpy(z)
    pos, vel = R.feet_world(zt, torch.from_numpy(omega_b))
    position = lambda q: R.feet_world(torch.cat([q, zt[:, 18:]], dim=1), torch.zeros(n, 3, dtype=zt.dtype))[0]  # noqa: E731
    _, rate = torch.func.jvp(position, (zt[:, :18],), (zt[:, 18:],))
    torch.testing.assert_close(vel, rate, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(pos, position(zt[:, :18]))
    torch.testing.assert_close(R.rpy_matrix(zt[:, 3:6]), torch.from_numpy(rpy_to_matrix_np(z[:, 3:6])))
