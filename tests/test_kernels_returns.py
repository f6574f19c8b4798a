"""Reward inputs and discounted returns (with the reward and value heads) against PyTorch float64."""

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels import returns, trajectory
from pepc_warp.kernels.cem import DISCARDED
from pepc_warp.kernels.mlp import mlp_weights_from_torch
from pepc_warp.kernels.returns import ReturnTerms
from pepc_warp.models.mlp import MLP

DEV = "cpu"

TOL = 1e-4


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def warr(x, dtype=float):
    return wp.array(np.asarray(x), dtype=dtype, device=DEV)


@pytest.mark.parametrize("penalty", ["norm", "squared"])
def test_reward_inputs_and_returns(penalty):
    rng = np.random.default_rng(2)
    b, s, h = 2, 5, 3
    p = h * b * s
    q, qd, tau = (rng.standard_normal((p, 18)).astype(np.float32) for _ in range(3))
    mean, std = rng.standard_normal(48).astype(np.float32), (0.5 + rng.random(48)).astype(np.float32)
    x = wp.zeros((p, 48), dtype=float, device=DEV)
    root = wp.zeros(p, dtype=float, device=DEV)
    trajectory.reward_inputs(warr(q), warr(qd), warr(tau), 6, 0, warr(mean), warr(std), x, root)
    x_ref = (np.concatenate([q, qd, tau[:, 6:]], 1).astype(np.float64) - mean) / std
    assert rel_err(x.numpy(), x_ref) < TOL
    root_ref = np.linalg.norm(tau[:, :6].astype(np.float64), axis=1)
    assert rel_err(root.numpy(), root_ref) < TOL
    reward = rng.standard_normal((p, 1)).astype(np.float32)
    value = rng.standard_normal((b * s, 1)).astype(np.float32)
    gamma, lam = 0.9, 0.3
    limit = float(np.sort(root_ref.reshape(h, b * s).max(0))[b * s // 2])
    ret = wp.zeros((b, s), dtype=float, device=DEV)
    returns.discounted_returns(warr(reward), root, warr(value), ReturnTerms(h, gamma, lam, penalty, limit), ret)
    r = reward[:, 0].astype(np.float64).reshape(h, b * s)
    f = root_ref.reshape(h, b * s)
    pen = (f * f if penalty == "squared" else f).sum(0)
    ret_ref = (gamma ** np.arange(h))[:, None].__mul__(r).sum(0) - lam * pen + gamma**h * value[:, 0]
    ret_ref = np.where(f.max(0) > limit, DISCARDED, ret_ref).reshape(b, s)
    kept = ret_ref > DISCARDED / 2
    assert 0 < kept.sum() < kept.size
    np.testing.assert_array_equal(ret.numpy() <= DISCARDED / 2, ~kept)
    assert rel_err(ret.numpy()[kept], ret_ref[kept]) < TOL
    # a non-finite reward, value or root force (an overflow) discards its trajectory, not its robot
    reward[1 * b * s + 0, 0], value[3, 0] = np.nan, np.inf
    root_bad = root.numpy().copy()
    root_bad[2 * b * s + 4] = np.nan
    returns.discounted_returns(warr(reward), warr(root_bad), warr(value), ReturnTerms(h, gamma, lam, penalty), ret)
    bad = np.zeros(b * s, bool)
    bad[[0, 3, 4]] = True
    got = ret.numpy().reshape(-1)
    np.testing.assert_array_equal(got <= DISCARDED / 2, bad)
    assert np.all(np.isfinite(got))


@pytest.mark.parametrize("penalty", ["norm", "squared"])
@pytest.mark.parametrize("dtype", [wp.float32, wp.float16])
def test_feature_returns_apply_the_heads(penalty, dtype):
    """The returns kernel applies the reward's and value's last layers to their features and takes
    the root forces from the torques; it matches float64 on fresh inputs (float32 or half
    features), discards the trajectories over the root-force limit or with a non-finite reward,
    value or root force, and rejects a head that is not one output."""
    rng = np.random.default_rng()
    b, s, h, wr, wv = 2, 5, 3, 40, 24  # widths past the 32 lanes, not multiples of them
    p = h * b * s
    torch.manual_seed(int(rng.integers(1 << 30)))
    reward_net = mlp_weights_from_torch(MLP(48, 1, [wr]), DEV)
    value_net = mlp_weights_from_torch(MLP(36, 1, [wv]), DEV)
    feat_r = rng.uniform(-1, 1, (p, wr)).astype(np.float16).astype(np.float32)
    feat_v = rng.uniform(-1, 1, (b * s, wv)).astype(np.float16).astype(np.float32)
    tau = (3.0 * rng.standard_normal((p, 18))).astype(np.float32)
    gamma, lam = 0.9, 0.3

    def head(net, x):
        layer = net.layers[-1]
        return x.astype(np.float64) @ layer.weight.numpy()[0].astype(np.float64) + float(layer.bias.numpy()[0])

    r = head(reward_net, feat_r).reshape(h, b * s)
    f = np.linalg.norm(tau[:, :6].astype(np.float64), axis=1).reshape(h, b * s)
    pen = (f * f if penalty == "squared" else f).sum(0)
    ret_ref = (gamma ** np.arange(h))[:, None].__mul__(r).sum(0) - lam * pen + gamma**h * head(value_net, feat_v)
    worst = np.sort(f.max(0))
    limit = float(0.5 * (worst[b * s // 2] + worst[b * s // 2 + 1]))  # between two trajectories' worst
    ret_ref = np.where(f.max(0) > limit, DISCARDED, ret_ref).reshape(b, s)
    kept = ret_ref > DISCARDED / 2
    assert 0 < kept.sum() < kept.size
    ret = wp.zeros((b, s), dtype=float, device=DEV)

    def run(fr, fv, t, lim):
        returns.feature_returns(warr(fr, dtype), reward_net, warr(fv, dtype), value_net, warr(t),
                                ReturnTerms(h, gamma, lam, penalty, lim), ret)  # fmt: skip
        return ret.numpy()

    got = run(feat_r, feat_v, tau, limit)
    np.testing.assert_array_equal(got <= DISCARDED / 2, ~kept)
    assert rel_err(got[kept], ret_ref[kept]) < TOL
    # pending features: the last hidden layer's products, bias and tanh added by the kernel
    z_r, z_v = (rng.uniform(-1.5, 1.5, (n, w)).astype(np.float16).astype(np.float32) for n, w in ((p, wr), (b * s, wv)))
    f_r = np.tanh(z_r + reward_net.layers[0].bias.numpy())
    f_v = np.tanh(z_v + value_net.layers[0].bias.numpy())
    terms = ReturnTerms(h, gamma, lam, penalty)
    returns.feature_returns(warr(z_r, dtype), reward_net, warr(z_v, dtype), value_net, warr(tau), terms, ret,
                            reward_pending=True, value_pending=True)  # fmt: skip
    got = ret.numpy()
    assert rel_err(got, run(f_r, f_v, tau, np.inf)) < TOL  # as on the activations, in float32
    ref = ((gamma ** np.arange(h))[:, None] * head(reward_net, f_r).reshape(h, b * s)).sum(0) - lam * pen
    ref += gamma**h * head(value_net, f_v)
    assert rel_err(got.reshape(-1), ref) < TOL
    feat_r[1 * b * s + 0, 3], feat_v[3, 0], tau[2 * b * s + 4, 2] = np.nan, np.inf, np.nan
    got = run(feat_r, feat_v, tau, np.inf).reshape(-1)
    bad = np.zeros(b * s, bool)
    bad[[0, 3, 4]] = True
    np.testing.assert_array_equal(got <= DISCARDED / 2, bad)
    assert np.all(np.isfinite(got))
    two = mlp_weights_from_torch(MLP(36, 2, [wv]), DEV)
    with pytest.raises(ValueError, match="value network must end in one output"):
        returns.feature_returns(warr(feat_r), reward_net, warr(feat_v), two, warr(tau),
                                ReturnTerms(h, gamma, lam, "norm", limit), ret)  # fmt: skip


@pytest.mark.parametrize("dtype", [wp.float32, wp.float16])
def test_feature_returns_torque_limit_penalty(dtype):
    """With a torque weight the return loses it times each step's joint-torque excess over the
    limits, ``sum_k sum_j max(|tau_k[6 + j]| - limit_j, 0)``, on fresh inputs. A weight without
    limits, a negative weight, limits of the wrong shape, a torque term for the returns that take
    no torques, and bad root-force terms fail clearly."""
    rng = np.random.default_rng()
    b, s, h, wr, wv = 3, 4, 5, 40, 24
    p = h * b * s
    torch.manual_seed(int(rng.integers(1 << 30)))
    reward_net = mlp_weights_from_torch(MLP(48, 1, [wr]), DEV)
    value_net = mlp_weights_from_torch(MLP(36, 1, [wv]), DEV)
    feat_r = rng.uniform(-1, 1, (p, wr)).astype(np.float16).astype(np.float32)
    feat_v = rng.uniform(-1, 1, (b * s, wv)).astype(np.float16).astype(np.float32)
    tau = (20.0 * rng.standard_normal((p, 18))).astype(np.float32)
    limit = rng.uniform(10.0, 30.0, 12).astype(np.float32)
    gamma, lam, weight = 0.95, 0.2, float(rng.uniform(0.1, 2.0))
    ret = wp.zeros((b, s), dtype=float, device=DEV)

    def run(**kw):
        terms = ReturnTerms(h, gamma, lam, **kw)
        returns.feature_returns(warr(feat_r, dtype), reward_net, warr(feat_v, dtype), value_net, warr(tau), terms, ret)
        return ret.numpy().astype(np.float64).copy()

    plain = run()
    penalised = run(torque_limit=warr(limit), torque_weight=weight)
    excess = np.maximum(np.abs(tau[:, 6:].astype(np.float64)) - limit, 0.0).sum(1).reshape(h, b * s).sum(0)
    assert excess.min() > 0
    assert rel_err(plain - penalised, weight * excess.reshape(b, s)) < TOL
    np.testing.assert_array_equal(run(torque_limit=warr(limit), torque_weight=0.0), plain)
    with pytest.raises(ValueError, match="needs the torque_limit"):
        run(torque_weight=weight)
    with pytest.raises(ValueError, match="torque_weight must be finite and >= 0"):
        run(torque_limit=warr(limit), torque_weight=-1.0)
    with pytest.raises(ValueError, match=r"torque_limit must be \(12,\)"):
        run(torque_limit=warr(limit[:6]), torque_weight=weight)
    with pytest.raises(ValueError, match="takes no torques"):
        returns.discounted_returns(warr(np.zeros((p, 1))), warr(np.zeros(p)), warr(np.zeros((b * s, 1))),
                                   ReturnTerms(h, gamma, torque_weight=1.0, torque_limit=warr(limit)), ret)  # fmt: skip
    for bad in ({"root_penalty": "abs"}, {"root_limit": 0.0}, {"root_weight": float("nan")}):
        with pytest.raises(ValueError, match="ReturnTerms"):
            ReturnTerms(h, gamma, **bad)


# ------------------------------------------------------------------------------------------
# The command-tracking reward (ReturnTerms.tracking) against the reference on fresh inputs.


def tracking_cfg(lin: float, ang: float, sigma: float):
    from pepc_warp.planning import PlannerConfig

    return PlannerConfig(tracking_lin_weight=lin, tracking_ang_weight=ang, tracking_sigma=sigma)


def walking_trajectories(rng, b, s, h, dt):
    """Joint-space trajectories whose base moves at velocities near the commands' range, with yaws
    all round: q0 (B, 18) and q_{1:H} (B, S, H, 18)."""
    q0 = rng.standard_normal((b, 18)).astype(np.float32)
    q0[:, 5] = rng.uniform(-np.pi, np.pi, b)
    rates = rng.uniform(-1.5, 1.5, (b, s, h, 18))
    samples = q0[:, None, None, :] + dt * np.cumsum(rates, axis=2)
    return q0, samples.astype(np.float32)


def test_feature_returns_add_the_tracking_reward_of_each_step_end():
    """With tracking weights the returns gain ``sum_k gamma^k r_track(z_{k+1})`` of the sampled
    trajectories (the reference's, on the env's legged_gym terms), on fresh inputs; the weights 0
    give the returns without the term bit for bit."""
    from pepc_warp.planning import reference as ref

    rng = np.random.default_rng()
    b, s, h, wr, wv, dt = 3, 5, 4, 40, 24, 0.02
    p = h * b * s
    torch.manual_seed(int(rng.integers(1 << 30)))
    reward_net = mlp_weights_from_torch(MLP(48, 1, [wr]), DEV)
    value_net = mlp_weights_from_torch(MLP(36, 1, [wv]), DEV)
    feat_r = rng.uniform(-1, 1, (p, wr)).astype(np.float32)
    feat_v = rng.uniform(-1, 1, (b * s, wv)).astype(np.float32)
    tau = (3.0 * rng.standard_normal((p, 18))).astype(np.float32)
    q0, samples = walking_trajectories(rng, b, s, h, dt)
    command = rng.uniform(-1.0, 1.0, (b, 3)).astype(np.float32)
    lin, ang, sigma = float(rng.uniform(0.5, 2.0)), float(rng.uniform(0.5, 2.0)), float(rng.uniform(0.2, 1.0))
    gamma, lam = 0.95, 0.3
    sampled = returns.SampledTrajectories(warr(samples), warr(q0), warr(command), dt)
    ret = wp.zeros((b, s), dtype=float, device=DEV)

    def run(tracking, given=sampled):
        terms = ReturnTerms(h, gamma, lam, tracking=tracking)
        returns.feature_returns(warr(feat_r), reward_net, warr(feat_v), value_net, warr(tau), terms, ret,
                                sampled=given)  # fmt: skip
        return ret.numpy().astype(np.float64).copy()

    plain = run(None, None)
    tracked = run(returns.TrackingWeights(lin, ang, sigma))
    full = np.concatenate([np.broadcast_to(q0[:, None, None], (b, s, 1, 18)), samples], axis=2).astype(np.float64)
    q_end, qdot_end = torch.as_tensor(full[:, :, 1:]), torch.as_tensor((full[:, :, 1:] - full[:, :, :-1]) / dt)
    r = ref.tracking_reward(q_end, qdot_end, torch.as_tensor(command, dtype=torch.float64)[:, None, None],
                            tracking_cfg(lin, ang, sigma)).numpy()  # fmt: skip
    want = (r * gamma ** np.arange(h)).sum(-1)
    assert r.min() < 0.5 * (lin + ang) < r.max()  # the exponentials are neither all 0 nor all 1
    assert rel_err(tracked - plain, want) < TOL
    np.testing.assert_array_equal(run(returns.TrackingWeights(0.0, 0.0, sigma)), plain)
    with pytest.raises(ValueError, match="tracking needs the sampled trajectories"):
        run(returns.TrackingWeights(lin, ang, sigma), None)
    bad = returns.SampledTrajectories(warr(samples), warr(q0), warr(command[:, :2]), dt)
    with pytest.raises(ValueError, match=r"command must be a float32 \(3, 3\) array"):
        run(returns.TrackingWeights(lin, ang, sigma), bad)
    bad = returns.SampledTrajectories(warr(samples[:, :, :-1]), warr(q0), warr(command), dt)
    with pytest.raises(ValueError, match="sampled trajectories must be"):
        run(returns.TrackingWeights(lin, ang, sigma), bad)


def test_tracking_rewards_and_discounted_returns_match_the_reference():
    """The forward planner's path: one launch per step writes the tracking rewards of the rollout
    states, the returns kernel discounts them with the rewards; weights 0 change nothing."""
    from pepc_warp.planning import reference as ref

    rng = np.random.default_rng()
    b, s, h = 2, 6, 3
    bs = b * s
    q = rng.standard_normal((h, bs, 18)).astype(np.float32)
    q[..., 5] = rng.uniform(-np.pi, np.pi, (h, bs))
    qd = rng.uniform(-1.5, 1.5, (h, bs, 18)).astype(np.float32)
    command = rng.uniform(-1.0, 1.0, (b, 3)).astype(np.float32)
    lin, ang, sigma = float(rng.uniform(0.5, 2.0)), float(rng.uniform(0.5, 2.0)), float(rng.uniform(0.2, 1.0))
    weights = returns.TrackingWeights(lin, ang, sigma)
    track = wp.zeros(h * bs, dtype=float, device=DEV)
    for k in range(h):
        returns.tracking_rewards(warr(q[k]), warr(qd[k]), warr(command), weights, k * bs, track)
    cmd_rows = torch.as_tensor(np.repeat(command, s, axis=0), dtype=torch.float64)  # row b * S + s: robot b
    want = ref.tracking_reward(torch.as_tensor(q, dtype=torch.float64), torch.as_tensor(qd, dtype=torch.float64),
                               cmd_rows[None], tracking_cfg(lin, ang, sigma)).numpy()  # fmt: skip
    assert rel_err(track.numpy(), want.reshape(-1)) < TOL
    reward = rng.standard_normal((h * bs, 1)).astype(np.float32)
    value = rng.standard_normal((bs, 1)).astype(np.float32)
    root = np.abs(rng.standard_normal(h * bs)).astype(np.float32)
    gamma = 0.9
    ret = wp.zeros((b, s), dtype=float, device=DEV)

    def run(tracking, t=track):
        returns.discounted_returns(warr(reward), warr(root), warr(value), ReturnTerms(h, gamma, 0.2, tracking=tracking),
                                   ret, t)  # fmt: skip
        return ret.numpy().astype(np.float64).copy()

    plain = run(None, None)
    disc = gamma ** np.arange(h)[:, None]
    assert rel_err(run(weights) - plain, (disc * want).sum(0).reshape(b, s)) < TOL
    np.testing.assert_array_equal(run(returns.TrackingWeights(0.0, 0.0, sigma)), plain)
    with pytest.raises(ValueError, match="tracking needs the step-major tracking rewards"):
        run(weights, None)
    with pytest.raises(ValueError, match=r"command must be a float32 \(2, 3\) array"):
        returns.tracking_rewards(warr(q[0]), warr(qd[0]), warr(command[:, :2]), weights, 0, track)
    with pytest.raises(ValueError, match="past the output"):
        returns.tracking_rewards(warr(q[0]), warr(qd[0]), warr(command), weights, h * bs, track)
    for bad in ((-1.0, 1.0, 0.25), (1.0, float("inf"), 0.25), (1.0, 1.0, 0.0), (1.0, 1.0, float("nan"))):
        with pytest.raises(ValueError, match="TrackingWeights"):
            returns.TrackingWeights(*bad)


def test_reference_tracking_is_the_env_reward_at_zero_roll_and_pitch():
    """The reference's tracking reward is the env's ``tracking_lin_vel`` / ``tracking_ang_vel``
    terms (with the env's scales and sigma) of the body-frame linear and angular velocities, got
    from q and qdot by the env's own rotation and Euler-rate maps, where roll and pitch are 0."""
    from pepc_warp.envs import RewardScales
    from pepc_warp.envs import rewards as env_rewards
    from pepc_warp.envs.coords import omega_to_rpy_rates_np, rpy_to_matrix_np
    from pepc_warp.planning import reference as ref

    rng = np.random.default_rng()
    n = 16
    q = np.zeros((n, 18))
    q[:, 5] = rng.uniform(-np.pi, np.pi, n)
    qd = rng.uniform(-1.5, 1.5, (n, 18))
    cmd = rng.uniform(-1.0, 1.0, (n, 3))
    rot = rpy_to_matrix_np(q[:, 3:6])  # body to world
    v_body = np.einsum("nji,nj->ni", rot, qd[:, 0:3])
    rates_of = np.stack([omega_to_rpy_rates_np(q[:, 3:6], np.broadcast_to(e, (n, 3))) for e in np.eye(3)], -1)
    omega_world = np.linalg.solve(rates_of, qd[:, 3:6, None])[..., 0]  # the Euler rates' world angular velocity
    omega_body = np.einsum("nji,nj->ni", rot, omega_world)
    scales = RewardScales()
    cfg = tracking_cfg(scales.tracking_lin_vel, scales.tracking_ang_vel, scales.tracking_sigma)
    assert cfg.tracking_sigma == scales.tracking_sigma  # the default is the env's
    t = torch.as_tensor
    want = scales.tracking_lin_vel * env_rewards.tracking_lin_vel(t(cmd), t(v_body), scales.tracking_sigma)
    want += scales.tracking_ang_vel * env_rewards.tracking_ang_vel(t(cmd), t(omega_body), scales.tracking_sigma)
    torch.testing.assert_close(ref.tracking_reward(t(q), t(qd), t(cmd), cfg), want)
