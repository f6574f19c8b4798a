"""The command-tracking term of the planners' returns (``PlannerConfig.tracking_*``): the Warp
inverse and forward planners and the PyTorch CEM against the float64 reference with it, the
candidate that tracks the command better ranked first, and the command's checks."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from pepc_warp.deploy._torch_cem import TorchForwardPlanner
from pepc_warp.models.dreamer import PDTorqueModel
from pepc_warp.models.mlp import MLP
from pepc_warp.planning import (
    ForwardDynamicsPlanner,
    InverseDynamicsPlanner,
    PlannerConfig,
    PlannerNetworks,
    random_networks,
    warp_networks,
)
from pepc_warp.planning import reference as ref
from pepc_warp.robots import go1

DEV = "cpu"
TOL = 1e-4
SMALL = PlannerConfig(horizon=3, iterations=2, samples=16, policy_samples=4, elites=5)
TRACK = dataclasses.replace(SMALL, tracking_lin_weight=2.0, tracking_ang_weight=1.0)
PLANNERS = [InverseDynamicsPlanner, ForwardDynamicsPlanner]


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def states(n, rng):
    z = np.zeros((n, 36), dtype=np.float32)
    z[:, 2] = go1.NOMINAL_BASE_HEIGHT
    z[:, 6:18] = go1.DEFAULT_JOINT_POS + 0.05 * rng.standard_normal((n, 12))
    z[:, 18:] = 0.3 * rng.standard_normal((n, 18))
    return z


def commands(n, rng):
    return rng.uniform(-1.0, 1.0, (n, 3)).astype(np.float32)


@pytest.fixture(scope="module")
def nets():
    return random_networks(hidden=(16, 16), mass_kind="full", seed=11)


def test_inverse_returns_match_the_reference_with_tracking(nets):
    rng = np.random.default_rng()
    z, cmd = states(2, rng), commands(2, rng)
    # base velocities within the commands' range; no root-force penalty, which would dwarf the rest
    cfg = dataclasses.replace(TRACK, sigma_rl=0.02, root_force_weight=0.0)
    planner = InverseDynamicsPlanner(warp_networks(nets, DEV), cfg, num_robots=2, device=DEV)
    planner.plan(z, command=cmd)
    n64, zt = nets.to(torch.float64), torch.as_tensor(z, dtype=torch.float64)
    samples = torch.as_tensor(planner.samples.numpy(), dtype=torch.float64)
    ct = torch.as_tensor(cmd, dtype=torch.float64)
    want, _ = ref.inverse_returns(n64, cfg, samples, zt[:, :18], zt[:, 18:], ct)
    assert rel_err(planner.returns.numpy(), want.detach()) < TOL
    untracked = dataclasses.replace(cfg, tracking_lin_weight=0.0, tracking_ang_weight=0.0)
    plain, _ = ref.inverse_returns(n64, untracked, samples, zt[:, :18], zt[:, 18:])
    assert (want - plain).abs().max() > 10 * TOL * want.abs().max()  # the term is well above the match's tolerance
    np.testing.assert_array_equal(planner.command.numpy(), cmd)


def forward_returns(nets, cfg, actions, q0, qd0, command):
    """Reference of eq. 4 with the tracking reward of the state each step ends in."""
    b, s, h, _ = actions.shape
    q = q0[:, None].expand(b, s, 18).reshape(-1, 18)
    qd = qd0[:, None].expand(b, s, 18).reshape(-1, 18)
    cmd = command.repeat_interleave(s, dim=0)
    ret = torch.zeros(b * s, dtype=actions.dtype)
    for k in range(h):
        u = ref.actuator(actions[:, :, k].reshape(-1, 12), q, qd, cfg.kp, cfg.kd)
        ret = ret + cfg.gamma**k * nets.reward_net(torch.cat([q, qd, u], -1))[:, 0]
        q, qd = ref.forward_step(nets, q, qd, u)
        ret = ret + cfg.gamma**k * ref.tracking_reward(q, qd, cmd, cfg)
    ret = ret + cfg.gamma**h * nets.value_net(torch.cat([q, qd], -1))[:, 0]
    return ret.reshape(b, s).detach()


def test_forward_returns_match_the_reference_with_tracking():
    nets = random_networks(hidden=(16, 16), mass_kind="diagonal", seed=12)
    rng = np.random.default_rng()
    z, cmd = states(2, rng), commands(2, rng)
    cfg = dataclasses.replace(TRACK, sigma_rl=0.3)
    planner = ForwardDynamicsPlanner(warp_networks(nets, DEV), cfg, num_robots=2, device=DEV)
    planner.plan(z, command=cmd)
    n64, zt = nets.to(torch.float64), torch.as_tensor(z, dtype=torch.float64)
    actions = torch.as_tensor(planner.samples.numpy(), dtype=torch.float64)
    ct = torch.as_tensor(cmd, dtype=torch.float64)
    want = forward_returns(n64, cfg, actions, zt[:, :18], zt[:, 18:], ct)
    assert rel_err(planner.returns.numpy(), want) < TOL
    plain = forward_returns(n64, dataclasses.replace(cfg, tracking_lin_weight=0.0, tracking_ang_weight=0.0),
                            actions, zt[:, :18], zt[:, 18:], ct)  # fmt: skip
    assert (want - plain).abs().max() > 10 * TOL * want.abs().max()  # the term is well above the match's tolerance


def test_torch_cem_scores_like_the_warp_forward_planner_with_tracking():
    """The PyTorch CEM's returns with the tracking term equal the Warp forward planner's on its samples."""
    nets = random_networks(hidden=(16, 16), mass_kind="diagonal", seed=13)
    rng = np.random.default_rng()
    z, cmd = states(2, rng), commands(2, rng)
    cfg = dataclasses.replace(TRACK, sigma_rl=0.3, iterations=1)
    warp_planner = ForwardDynamicsPlanner(warp_networks(nets, DEV), cfg, num_robots=2, device=DEV)
    warp_planner.plan(z, command=cmd)
    act = PDTorqueModel(kp=cfg.kp, kd=cfg.kd)

    def step(zz, u):
        q, qd = ref.forward_step(nets, zz[:, :18], zz[:, 18:], u)
        return torch.cat([q, qd], -1)

    def reward(zz, u):
        return nets.reward_net(torch.cat([zz, u], -1))[:, 0]

    planner = TorchForwardPlanner(step, nets.policy_net, reward, lambda zz: nets.value_net(zz)[:, 0], act, cfg, 2)
    samples = torch.as_tensor(warp_planner.samples.numpy())
    with torch.no_grad():
        got = planner._returns(torch.as_tensor(z), samples, torch.as_tensor(cmd))
    torch.testing.assert_close(got, torch.as_tensor(warp_planner.returns.numpy()), rtol=1e-4, atol=1e-4)
    target = planner.plan(torch.as_tensor(z), command=torch.as_tensor(cmd))
    assert bool(torch.isfinite(target).all())


def zero_mlp(i, o):
    net = MLP(i, o, (4,), "tanh")
    with torch.no_grad():
        for lin in net.layers:
            lin.weight.zero_()
            lin.bias.zero_()
    return net


def flat_networks() -> PlannerNetworks:
    """Constant diagonal mass, no potential, no force, zero policy, reward and value: every
    trajectory's learned return is 0, so that only the tracking term ranks them."""
    eps, mass = 1e-4, 0.02
    mass_net = zero_mlp(18, 18)
    with torch.no_grad():
        mass_net.layers[-1].bias.fill_(math.log(math.expm1(mass - eps)))
    zero = {"potential_net": zero_mlp(18, 1), "force_net": zero_mlp(36, 18), "policy_net": zero_mlp(36, 12),
            "reward_net": zero_mlp(48, 1), "value_net": zero_mlp(36, 1)}  # fmt: skip
    return PlannerNetworks(mass_net=mass_net, **zero, mass_kind="diagonal", eps=eps, dt=0.02)


def test_the_candidate_closer_to_the_command_wins():
    """Two joint-space candidates that differ only in the base's velocity (one walks at the
    commanded velocity and yaw rate, the other at a third of it): they tie without the tracking
    term and the one at the command is ranked first, and is the elite, with it."""
    rng = np.random.default_rng()
    cmd = np.array([[0.6, -0.3, 0.5]], np.float32)
    z = np.zeros((1, 36), np.float32)
    z[:, 2] = go1.NOMINAL_BASE_HEIGHT
    z[:, 6:18] = go1.DEFAULT_JOINT_POS
    dt, h = 0.02, 4
    joints = go1.DEFAULT_JOINT_POS + 0.05 * rng.standard_normal((h, 12))

    def walking(fraction):  # the base at fraction * command, its velocity turning with its yaw
        traj = np.zeros((h, 18), np.float32)
        traj[:, 2] = go1.NOMINAL_BASE_HEIGHT
        traj[:, 6:] = joints
        yaw = fraction * cmd[0, 2] * dt * np.arange(1, h + 1)
        c, s = np.cos(yaw), np.sin(yaw)
        vx, vy = fraction * cmd[0, 0], fraction * cmd[0, 1]
        traj[:, 0] = np.cumsum(dt * (c * vx - s * vy))
        traj[:, 1] = np.cumsum(dt * (s * vx + c * vy))
        traj[:, 5] = yaw
        return traj

    candidates = np.stack([walking(1.0 / 3.0), walking(1.0)])[None]  # (1, 2, H, 18): the far one first
    ranked = {}
    for weight in (0.0, 1.0):
        cfg = PlannerConfig(horizon=h, iterations=1, samples=2, policy_samples=0, elites=1, root_force_weight=0.0,
                            tracking_lin_weight=weight, tracking_ang_weight=weight / 2)  # fmt: skip
        planner = InverseDynamicsPlanner(warp_networks(flat_networks(), DEV), cfg, num_robots=1, device=DEV)
        planner.plan(z, command=cmd if cfg.tracks else None)
        planner.samples.assign(candidates)
        planner._evaluate()
        planner._refit(0)
        ranked[weight] = planner.returns.numpy()[0], int(planner.elite.numpy()[0, 0])
    (untracked, _), (tracked, elite) = ranked[0.0], ranked[1.0]
    assert untracked[0] == untracked[1] == 0.0
    assert tracked[1] > tracked[0] and elite == 1
    # at the command every step earns the full weights: sum_k gamma^k (w_lin + w_ang)
    gamma = PlannerConfig().gamma
    assert abs(tracked[1] - 1.5 * sum(gamma**i for i in range(h))) < 1e-4


def test_tracking_moves_the_plan_toward_the_command():
    """With nothing learned to gain, CEM with the tracking term plans base velocities nearer the
    command than its warm start (the RL rollout, standing still)."""
    cmd = np.array([[0.5, 0.0, 0.0], [0.0, -0.4, 0.0]], np.float32)
    z = np.zeros((2, 36), np.float32)
    z[:, 2] = go1.NOMINAL_BASE_HEIGHT
    z[:, 6:18] = go1.DEFAULT_JOINT_POS
    cfg = PlannerConfig(horizon=3, iterations=6, samples=128, policy_samples=0, elites=8, root_force_weight=0.0,
                        sigma_rl=0.01, tracking_lin_weight=1.0, tracking_ang_weight=0.5)  # fmt: skip
    planner = InverseDynamicsPlanner(warp_networks(flat_networks(), DEV), cfg, num_robots=2, device=DEV)
    planner.plan(z, command=cmd)
    base = np.concatenate([np.zeros((2, 1, 2)), planner.mu.numpy()[:, :, 0:2]], axis=1)
    v = np.diff(base, axis=1) / 0.02  # (2, H, 2): yaw stays near 0
    err_plan = np.linalg.norm(v - cmd[:, None, :2], axis=-1).mean()
    v_rl = np.diff(np.concatenate([np.zeros((2, 1, 2)), planner.q_rl.numpy()[:, :, 0:2]], axis=1), axis=1) / 0.02
    err_rl = np.linalg.norm(v_rl - cmd[:, None, :2], axis=-1).mean()
    assert err_plan < 0.5 * err_rl
    best = planner.best.numpy()
    assert (best[:, -1] > best[:, 0]).all()


@pytest.mark.parametrize("cls", PLANNERS)
def test_command_is_checked(nets, cls):
    rng = np.random.default_rng()
    z, cmd = states(2, rng), commands(2, rng)
    planner = cls(warp_networks(nets, DEV), TRACK, num_robots=2, device=DEV)
    with pytest.raises(ValueError, match=r"command \(2, 3\).*must be passed to plan\(\) when"):
        planner.plan(z)
    with pytest.raises(ValueError, match=r"command must have shape \(2, 3\)"):
        planner.plan(z, command=cmd[:, :2])
    with pytest.raises(ValueError, match=r"command must have shape \(2, 3\)"):
        planner.plan(z, command=cmd[:1])
    bad = cmd.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"command must be finite; robots \[1\]"):
        planner.plan(z, command=torch.as_tensor(bad))
    planner.plan(z, command=torch.as_tensor(cmd))  # torch, NumPy or Warp
    untracked = cls(warp_networks(nets, DEV), SMALL, num_robots=2, device=DEV)
    untracked.plan(z, command=bad)  # not read without a tracking weight
    np.testing.assert_array_equal(untracked.command.numpy(), 0.0)


def test_torch_cem_checks_the_command(nets):
    rng = np.random.default_rng()
    z, cmd = torch.as_tensor(states(2, rng)), torch.as_tensor(commands(2, rng))
    act = PDTorqueModel(nq=18)

    def step(zz, u):
        return zz + 0.01 * torch.cat([zz[:, 18:], torch.zeros_like(zz[:, :6]), u], dim=1)

    planner = TorchForwardPlanner(step, nets.policy_net, lambda zz, u: -zz.pow(2).sum(-1), lambda zz: zz[:, 0], act,
                                  TRACK, 2)  # fmt: skip
    with pytest.raises(ValueError, match=r"command \(2, 3\).*must be passed to plan\(\) when"):
        planner.plan(z)
    with pytest.raises(ValueError, match=r"command must have shape \(2, 3\)"):
        planner.plan(z, command=cmd[:, :2])
    bad = cmd.clone()
    bad[0, 0] = float("inf")
    with pytest.raises(ValueError, match=r"command must be finite; robots \[0\]"):
        planner.plan(z, command=bad)
    assert bool(torch.isfinite(planner.plan(z, command=cmd)).all())


def test_config_checks_the_tracking_fields():
    from pepc_warp.envs import RewardScales

    assert PlannerConfig().tracking_sigma == RewardScales().tracking_sigma
    assert not PlannerConfig().tracks and PlannerConfig().tracking() is None
    assert PlannerConfig(tracking_ang_weight=0.1).tracks
    inf, nan = float("inf"), float("nan")
    for bad in ({"tracking_lin_weight": -1.0}, {"tracking_ang_weight": nan}, {"tracking_lin_weight": inf},
                {"tracking_sigma": 0.0}, {"tracking_sigma": inf}):  # fmt: skip
        with pytest.raises(ValueError, match="tracking_"):
            PlannerConfig(**bad)
