"""Go1Env on Warp's CPU device: standing, shapes, state conversion, finite differences, resets, bad input."""

import math

import numpy as np
import pytest
import torch

from pepc_warp.config import from_dict
from pepc_warp.envs import POLICY_OBS_DIM, Go1Env, Go1EnvConfig
from pepc_warp.envs.config import SimConfig
from pepc_warp.envs.coords import omega_to_rpy_rates_np, quat_rotate_np, quat_to_rpy_np, unwrap_yaw_np
from pepc_warp.envs.step_kernels import TERMINATION_CAUSES
from pepc_warp.robots import go1


def test_observation_groups(env4):
    obs = env4.get_observations()
    m = env4.cfg.history_length
    assert set(obs.keys()) == {"policy", "critic", "state", "history"}
    assert obs["policy"].shape == (4, POLICY_OBS_DIM)
    assert obs["critic"].shape == (4, POLICY_OBS_DIM + 3 + 1 + 1 + 2 + 4 + 12)
    assert obs["state"].shape == (4, 36)
    assert obs["history"].shape == (4, m * POLICY_OBS_DIM)
    assert all(v.dim() == 2 for v in obs.values())


def test_zero_actions_stand_for_two_seconds(env4):
    env4.reset()
    zeros = torch.zeros(4, 12)
    heights = []
    for _ in range(int(2.0 / env4.dt)):
        obs, rew, dones, extras = env4.step(zeros)
        assert not dones.any(), "a robot fell or timed out while standing"
        assert torch.isfinite(obs["state"]).all() and torch.isfinite(rew).all()
        heights.append(obs["state"][:, 2].clone())
    h = torch.stack(heights[-25:])
    assert (h > go1.NOMINAL_BASE_HEIGHT - 0.04).all() and (h < go1.NOMINAL_BASE_HEIGHT + 0.04).all(), h[-1]
    assert env4.foot_contact.all(), "all four feet should be on the ground"
    assert extras["torques"].shape == (4, 12) and extras["torques"].abs().max() > 0.1
    # the history's newest entry is the current clean policy observation
    np.testing.assert_allclose(obs["history"][:, -POLICY_OBS_DIM:].numpy(), env4._policy_obs_clean().numpy(), atol=1e-6)


def test_state_matches_newton(env4):
    rng = torch.Generator().manual_seed(3)
    prev_yaw = env4.z[:, 5].numpy().astype(np.float64)
    env4.step(0.5 * torch.randn(4, 12, generator=rng))
    q = env4.joint_q.numpy().astype(np.float64)
    qd = env4.joint_qd.numpy().astype(np.float64)
    z = env4.get_observations()["state"].numpy()
    rpy = quat_to_rpy_np(q[:, 3:7] / np.linalg.norm(q[:, 3:7], axis=1, keepdims=True))
    rpy[:, 2] = unwrap_yaw_np(prev_yaw, rpy[:, 2])
    np.testing.assert_allclose(z[:, 0:3], q[:, 0:3], atol=1e-6)
    np.testing.assert_allclose(z[:, 3:6], rpy, atol=1e-5)
    np.testing.assert_allclose(z[:, 6:18], q[:, 7:19], atol=1e-6)
    # Newton's free-joint velocity is the COM's; z holds the base origin's
    x, y, zq, w = (q[:, 3:7] / np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)).T
    rot = np.stack(
        [
            [1 - 2 * (y * y + zq * zq), 2 * (x * y - zq * w), 2 * (x * zq + y * w)],
            [2 * (x * y + zq * w), 1 - 2 * (x * x + zq * zq), 2 * (y * zq - x * w)],
            [2 * (x * zq - y * w), 2 * (y * zq + x * w), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)
    com = rot @ env4.model.body_com.numpy()[0].astype(np.float64)
    v_origin = qd[:, 0:3] - np.cross(qd[:, 3:6], com)
    np.testing.assert_allclose(z[:, 18:21], v_origin, atol=1e-4)
    np.testing.assert_allclose(z[:, 21:24], omega_to_rpy_rates_np(rpy, qd[:, 3:6]), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(z[:, 24:36], qd[:, 6:18], atol=1e-6)


def test_finite_differences_of_q_match_qdot(env_fine):
    """(q_{t+1} - q_t) / dt equals qdot at t+1 (semi-implicit Euler) up to float32 round-off."""
    env = env_fine
    env.reset()
    rng = torch.Generator().manual_seed(4)
    zs = []
    for _ in range(60):
        env.step(0.3 * torch.randn(2, 12, generator=rng))
        zs.append(env.z.clone().double())
    z = torch.stack(zs)  # (T, N, 36)
    fd = (z[1:, :, :18] - z[:-1, :, :18]) / env.dt
    qdot = z[1:, :, 18:]
    err = (fd - qdot).abs()
    scale = qdot.abs().clamp_min(0.05)
    # base angles and joints are exact to integration order; position error is float32 round-off
    assert torch.median(err / scale) < 0.02, torch.median(err / scale)
    assert (err[:, :, 3:] / scale[:, :, 3:]).quantile(0.99) < 0.1


def test_fallen_robot_resets(env4):
    env4.reset()
    env4.joint_q[2, 2] = 0.08  # upside down, on the ground
    env4.joint_q[2, 3:7] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    obs, rew, dones, extras = env4.step(torch.zeros(4, 12))
    assert dones.tolist() == [False, False, True, False]
    assert not extras["time_outs"][2]
    tilt = 1 << TERMINATION_CAUSES.index("tilt")
    cause = extras["termination_cause"].tolist()
    assert cause[2] & tilt and cause[0] == cause[1] == cause[3] == 0, cause
    assert extras["terminal_state"][2, 2] < 0.2
    assert env4.episode_length_buf[2] == 0
    assert obs["state"][2, 2] == pytest.approx(env4.cfg.init.base_height, abs=0.02)
    assert "episode" in extras and "rew_tracking_lin_vel" in extras["episode"]


def test_nan_state_resets_only_that_env(env4):
    env4.reset()
    for _ in range(3):
        env4.step(torch.zeros(4, 12))
    env4.joint_qd[1, 8] = float("nan")
    before = env4.nan_reset_count
    obs, rew, dones, extras = env4.step(torch.zeros(4, 12))
    assert extras["nan_resets"] == 1 and env4.nan_reset_count == before + 1
    assert dones[1] and not dones[[0, 2, 3]].any()
    for value in obs.values():
        assert torch.isfinite(value).all()
    assert torch.isfinite(rew).all()
    obs, rew, dones, _ = env4.step(torch.zeros(4, 12))
    assert torch.isfinite(obs["state"]).all() and not dones.any()


def test_exploded_state_resets_that_env_and_is_not_a_valid_transition(env4):
    env4.reset()
    env4.step(torch.zeros(4, 12))
    env4.joint_qd[2, 10] = 1.0e6  # finite, but far beyond sim.max_state_speed after one control step
    before = env4.nan_reset_count
    obs, _, dones, extras = env4.step(torch.zeros(4, 12))
    assert extras["nan_resets"] == 1 and env4.nan_reset_count == before + 1
    assert extras["valid_next_state"].tolist() == [True, True, False, True]
    assert dones[2] and not dones[[0, 1, 3]].any()
    assert float(obs["state"][:, 18:].abs().max()) < env4.cfg.sim.max_state_speed
    with pytest.raises(ValueError, match="max_state_speed"):
        SimConfig(max_state_speed=0.0)


def _nose_down(env, i: int, pitch: float = math.radians(45.0), height: float = 0.2) -> None:
    """Pose robot ``i`` pitched nose-down at ``height``: the chin (25 cm ahead) below the ground, the
    trunk's box and cylinders about 7 cm above it, the tilt and base height within their limits."""
    env.joint_q[i, 2] = height
    env.joint_q[i, 3:7] = torch.tensor([0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2)])
    env.joint_qd[i] = 0.0


def test_head_geoms_are_flagged_apart_from_the_trunk_body(env4):
    """The head's geoms end an episode only with termination.head_contact, and the cause says so."""
    import dataclasses

    from pepc_warp.envs.config import TerminationConfig

    head_bit = 1 << TERMINATION_CAUSES.index("head_contact")
    cfg = dataclasses.replace(env4.cfg, num_envs=1, termination=TerminationConfig(head_contact=False))
    body_only = Go1Env(cfg)
    for env in (env4, body_only):
        assert int((env.geom_link.numpy() == env.trunk_link).sum()) == 3, "box and two cylinders"
        assert int(env.geom_head.numpy().sum()) == len(go1.HEAD_SHAPES)
        assert (env.geom_foot.numpy() >= 0).sum() == 4, "the feet are unchanged"
    env4.reset()
    _nose_down(env4, 1)
    _, _, dones, extras = env4.step(torch.zeros(4, 12))
    assert env4.head_contact.tolist() == [0, 1, 0, 0]
    assert dones.tolist() == [False, True, False, False]
    assert extras["termination_cause"].tolist() == [0, head_bit, 0, 0], "the head alone ended it"
    body_only.reset()
    _nose_down(body_only, 0)
    _, _, dones, extras = body_only.step(torch.zeros(1, 12))
    assert body_only.head_contact.tolist() == [1], "the head's contacts are still flagged"
    assert not dones.any() and extras["termination_cause"].tolist() == [0]


def test_orientation_and_base_height_terms_follow_their_scales(env4):
    """legged_gym's orientation and base-height penalties, off by default, act with the scales the config gives."""
    import dataclasses

    from pepc_warp.envs.step_kernels import REWARD_TERMS

    assert env4.cfg.rewards.orientation == 0.0 and env4.cfg.rewards.base_height == 0.0
    assert "orientation" not in env4.reward_terms and "base_height" not in env4.reward_terms
    rewards = dataclasses.replace(env4.cfg.rewards, orientation=-1.0, base_height=-2.0, base_height_target=0.25)
    env = Go1Env(dataclasses.replace(env4.cfg, num_envs=2, rewards=rewards))
    actions = 0.5 * torch.randn(2, 12, generator=torch.Generator().manual_seed(3))
    _, _, dones, _ = env.step(actions)
    assert not bool(dones.any())
    assert {"orientation", "base_height"} <= set(env.reward_terms)
    terms = env.reward_term_values
    g = env.projected_gravity
    height = env.z[:, 2] - env._ground_height()
    expected_o = -1.0 * env.dt * (g[:, 0] ** 2 + g[:, 1] ** 2)
    expected_h = -2.0 * env.dt * (height - 0.25) ** 2
    torch.testing.assert_close(terms[:, REWARD_TERMS.index("orientation")], expected_o, rtol=1e-4, atol=1e-9)
    torch.testing.assert_close(terms[:, REWARD_TERMS.index("base_height")], expected_h, rtol=1e-4, atol=1e-9)
    assert float(expected_o.abs().max()) > 0.0 and float(expected_h.abs().max()) > 0.0


def test_foot_clearance_term_follows_its_scale_and_the_sim_feet(env4):
    """HIMLoco's swing-height term, off by default, acts with its scale; its forward kinematics puts
    the feet where the simulator has them."""
    import dataclasses

    from pepc_warp.envs import rewards as R
    from pepc_warp.envs.step_kernels import REWARD_TERMS

    assert env4.cfg.rewards.foot_clearance == 0.0 and "foot_clearance" not in env4.reward_terms
    rewards = dataclasses.replace(env4.cfg.rewards, foot_clearance=-3.0, clearance_height_target=-0.25)
    env = Go1Env(dataclasses.replace(env4.cfg, num_envs=2, rewards=rewards))
    actions = 0.5 * torch.randn(2, 12, generator=torch.Generator().manual_seed(4))
    _, _, dones, _ = env.step(actions)
    assert not bool(dones.any()) and "foot_clearance" in env.reward_terms
    z = env.z.double()
    expected = -3.0 * env.dt * R.foot_clearance(z[:, 6:18], z[:, 24:36], env.base_ang_vel_b.double(), -0.25)
    got = env.reward_term_values[:, REWARD_TERMS.index("foot_clearance")].double()
    torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-9)
    assert float(expected.abs().min()) > 0.0
    # the feet of forward kinematics against the simulator's calf transforms, in world frame
    names = list(env.link_names)
    trunk, calves = names.index(go1.TRUNK_BODY), [names.index(f"{leg}_calf") for leg in go1.LEGS]
    body_q = env.state_0.body_q.numpy().reshape(2, env.bodies_per_world, 7)
    feet_b = R.feet_b(z[:, 6:18]).numpy()
    for w in range(2):
        tq = body_q[w, trunk]
        feet_fk = tq[:3] + quat_rotate_np(tq[3:], feet_b[w])
        calf = body_q[w, calves]
        feet_sim = calf[:, :3] + quat_rotate_np(calf[:, 3:], np.asarray(go1.CALF_TO_FOOT))
        np.testing.assert_allclose(feet_fk, feet_sim, atol=2e-5)


def test_swing_clearance_term_follows_its_scale_and_the_sim_feet(env4):
    """The terrain-relative swing term, off by default, acts with its scale on the feet's shortfall
    below its target times their planar speed; ``rewards.feet_world`` places the feet where the
    simulator's calves put them."""
    import dataclasses

    from pepc_warp.envs import rewards as R
    from pepc_warp.envs.step_kernels import REWARD_TERMS

    assert env4.cfg.rewards.swing_clearance == 0.0 and "swing_clearance" not in env4.reward_terms
    rewards = dataclasses.replace(env4.cfg.rewards, swing_clearance=-2.0, swing_clearance_target=0.2)
    env = Go1Env(dataclasses.replace(env4.cfg, num_envs=2, rewards=rewards))
    _, _, dones, _ = env.step(0.5 * torch.randn(2, 12, generator=torch.Generator().manual_seed(5)))
    assert not bool(dones.any()) and "swing_clearance" in env.reward_terms
    z, ang = env.z.double(), env.base_ang_vel_b.double()
    flat = lambda xy: torch.zeros(xy.shape[:-1], dtype=torch.float64)  # noqa: E731
    expected = R.swing_clearance(z, ang, flat, 0.2)
    torch.testing.assert_close(env.swing_clearance.double(), expected, rtol=1e-4, atol=1e-7)
    got = env.reward_term_values[:, REWARD_TERMS.index("swing_clearance")].double()
    torch.testing.assert_close(got, -2.0 * env.dt * expected, rtol=1e-4, atol=1e-9)
    assert float(expected.min()) > 0.0
    names = list(env.link_names)
    calves = [names.index(f"{leg}_calf") for leg in go1.LEGS]
    body_q = env.state_0.body_q.numpy().reshape(2, env.bodies_per_world, 7)
    feet = R.feet_world(z, ang)[0].numpy()
    for w in range(2):
        calf = body_q[w, calves]
        sim = calf[:, :3] + quat_rotate_np(calf[:, 3:], np.asarray(go1.CALF_TO_FOOT))
        np.testing.assert_allclose(feet[w], sim, atol=2e-5)


def test_head_clearance_term_follows_its_scale_and_the_sim_trunk(env4):
    """The head-clearance penalty, off by default, acts with its scale and target on the head points'
    lowest height from the simulator's trunk pose; a nose-down robot's chin is below the ground."""
    import dataclasses

    from pepc_warp.envs.step_kernels import REWARD_TERMS

    assert env4.cfg.rewards.head_clearance == 0.0 and "head_clearance" not in env4.reward_terms
    rewards = dataclasses.replace(env4.cfg.rewards, head_clearance=-4.0, head_clearance_target=0.3)
    env = Go1Env(dataclasses.replace(env4.cfg, num_envs=2, rewards=rewards))
    env.reset()
    _nose_down(env, 1, pitch=math.radians(35.0), height=0.22)
    _, _, dones, _ = env.step(torch.zeros(2, 12))
    assert not dones.any() and "head_clearance" in env.reward_terms
    names = list(env.link_names)
    tq = env.state_0.body_q.numpy().reshape(2, env.bodies_per_world, 7)[:, names.index(go1.TRUNK_BODY)]
    points = np.asarray(go1.HEAD_CLEARANCE_POINTS)
    lowest = np.array([(tq[w, :3] + quat_rotate_np(tq[w, 3:], points))[:, 2].min() for w in range(2)])
    np.testing.assert_allclose(env.head_clearance.numpy(), lowest, atol=1e-5)
    assert 0.2 < lowest[0] < 0.32 and lowest[1] < 0.06, "reset: the chin 0.24-0.29 m up; nose-down: near the ground"
    expected = -4.0 * env.dt * np.maximum(0.3 - lowest, 0.0)
    got = env.reward_term_values[:, REWARD_TERMS.index("head_clearance")].numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-9)


def test_timeouts_are_flagged(env4):
    env4.reset()
    env4.episode_length_buf = torch.full((4,), env4.max_episode_length - 1)
    _, _, dones, extras = env4.step(torch.zeros(4, 12))
    assert dones.all() and extras["time_outs"].all()
    assert (env4.episode_length_buf == 0).all()


def test_bad_actions(env4):
    with pytest.raises(ValueError, match="shape"):
        env4.step(torch.zeros(4, 11))
    with pytest.raises(TypeError, match="floating"):
        env4.step(torch.zeros(4, 12, dtype=torch.int64))
    with pytest.raises(TypeError, match="torch.Tensor"):
        env4.step(np.zeros((4, 12)))
    bad = torch.zeros(4, 12)
    bad[3, 0] = float("inf")
    with pytest.raises(ValueError, match="NaN or Inf in 1 env"):
        env4.step(bad)


def test_bad_config():
    with pytest.raises(KeyError, match="unknown config key"):
        from_dict(Go1EnvConfig, {"num_envs": 2, "rewardz": {}})
    with pytest.raises(KeyError, match="valid keys"):
        from_dict(Go1EnvConfig, {"rewards": {"tracking": 1.0}})
    with pytest.raises(ValueError, match="num_envs"):
        Go1EnvConfig(num_envs=0)
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="no CUDA GPU"):
            Go1Env(Go1EnvConfig(num_envs=2, device="cuda"))
    with pytest.raises(ValueError, match="unknown device"):
        Go1Env(Go1EnvConfig(num_envs=2, device="tpu"))


def test_commands_in_range(env4):
    env4.reset()
    cmd = env4.commands
    c = env4.cfg.commands
    assert (cmd[:, 0] >= c.lin_vel_x[0]).all() and (cmd[:, 0] <= c.lin_vel_x[1]).all()
    assert (cmd[:, 2].abs() <= max(map(abs, c.ang_vel_yaw))).all()
    small = torch.norm(cmd[:, :2], dim=1)
    assert ((small == 0) | (small >= c.min_norm)).all()
    assert env4.max_episode_length == math.ceil(20.0 / 0.02)


def test_a_reset_leaves_the_other_robots_commands_and_noise_as_they_were(env4):
    """The in-kernel random streams follow the step counter: resetting one robot mid-run does not
    shift the commands or the observation noise of the others (two policies at one seed stay paired)."""
    import dataclasses

    cfg = dataclasses.replace(
        env4.cfg, num_envs=3, commands=dataclasses.replace(env4.cfg.commands, resampling_time_s=0.1)
    )
    assert cfg.noise.enabled
    a, b = Go1Env(cfg), Go1Env(cfg)
    zero = torch.zeros(3, 12)
    for t in range(12):
        if t == 2:
            a._reset_envs(torch.tensor([0]))
        obs_a, _, done_a, _ = a.step(zero)
        obs_b, _, done_b, _ = b.step(zero)
        assert not bool(done_a.any() or done_b.any())
        torch.testing.assert_close(obs_a["policy"][1:], obs_b["policy"][1:], rtol=0, atol=0)
        torch.testing.assert_close(a.commands[1:], b.commands[1:], rtol=0, atol=0)
    assert not torch.equal(a.commands, b.commands) or not torch.equal(obs_a["policy"][0], obs_b["policy"][0])


def test_reset_distribution(env4):
    """The masked reset kernel draws legged_gym's distribution and clears the per-env buffers."""
    env4.reset()
    q, qd = env4.joint_q, env4.joint_qd
    init = env4.cfg.init
    torch.testing.assert_close(torch.norm(q[:, 3:7], dim=1), torch.ones(4))
    assert (q[:, 3:5] == 0).all(), "reset orientation is a pure yaw"
    default = env4.default_joint_pos
    low = torch.minimum(default * init.joint_pos_scale[0], default * init.joint_pos_scale[1]).clamp(
        min=env4.joint_lower
    )
    high = torch.maximum(default * init.joint_pos_scale[0], default * init.joint_pos_scale[1]).clamp(
        max=env4.joint_upper
    )
    assert ((q[:, 7:] >= low - 1e-6) & (q[:, 7:] <= high + 1e-6)).all()
    assert (qd[:, :6].abs() <= init.base_vel).all() and (qd[:, 6:] == 0).all()
    assert (env4.episode_length_buf == 0).all() and (env4.episode_sums == 0).all()
    assert (env4.actions == 0).all() and (env4.last_actions == 0).all()
    # two resets draw different states
    first = q.clone()
    env4.reset()
    assert not torch.equal(first, env4.joint_q)
