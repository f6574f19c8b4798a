"""Finite differences, actuator, reward inputs and discounted returns against PyTorch float64."""

import dataclasses

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels import cem, trajectory
from pepc_warp.kernels.cem import DISCARDED
from pepc_warp.kernels.lagrangian import input_stats
from pepc_warp.kernels.mlp import dense_forward, mlp_weights_from_torch
from pepc_warp.models.mlp import MLP
from pepc_warp.planning import random_networks, warp_networks
from pepc_warp.planning import reference as ref
from pepc_warp.robots import go1

DEV = "cpu"
TOL = 1e-4


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def warr(x, dtype=float):
    return wp.array(np.asarray(x), dtype=dtype, device=DEV)


def test_finite_differences_layout_and_network_inputs():
    """F's points in step-major rows, and in the same launch every network's standardised input:
    the Lagrangian networks' (mass, its tangent, potential, force), the reward's state columns and
    the value's terminal state."""
    rng = np.random.default_rng()
    b, s, h, dt = 2, 3, 4, 0.02
    nets = warp_networks(random_networks(hidden=(8,), seed=int(rng.integers(1 << 30))), DEV)
    traj = (0.1 * rng.standard_normal((b, s, h, 18))).astype(np.float32)
    q0 = (0.1 * rng.standard_normal((b, 18))).astype(np.float32)
    qd0 = rng.standard_normal((b, 18)).astype(np.float32)
    p = h * b * s
    outs = [wp.zeros((p, 18), dtype=float, device=DEV) for _ in range(3)]
    lag = tuple(wp.zeros((p, c), dtype=float, device=DEV) for c in (18, 18, 18, 36))
    x_reward = wp.zeros((p, 36), dtype=float, device=DEV)
    x_value = wp.zeros((b * s, 36), dtype=float, device=DEV)
    inputs = trajectory.PointInputs(input_stats(nets.dynamics), lag, nets.reward, x_reward, nets.value, x_value)
    trajectory.finite_differences(warr(traj), warr(q0), warr(qd0), dt, *outs, inputs)
    t = torch.as_tensor(traj, dtype=torch.float64)
    q0t, qd0t = torch.as_tensor(q0, dtype=torch.float64), torch.as_tensor(qd0, dtype=torch.float64)
    full = torch.cat(
        [(q0t - dt * qd0t)[:, None, None].expand(b, s, 1, 18), q0t[:, None, None].expand(b, s, 1, 18), t], 2
    )
    q = full[:, :, 1:-1]
    qd = (full[:, :, 1:-1] - full[:, :, :-2]) / dt
    qdd = (full[:, :, 2:] - 2 * full[:, :, 1:-1] + full[:, :, :-2]) / dt**2

    def step_major(x):  # (B, S, H, 18) -> rows k * B * S + b * S + s
        return x.permute(2, 0, 1, 3).reshape(p, 18)

    q, qd, qdd = step_major(q), step_major(qd), step_major(qdd)
    assert rel_err(outs[0].numpy(), q) < TOL
    assert rel_err(outs[1].numpy(), qd) < TOL
    assert rel_err(outs[2].numpy(), qdd) < TOL
    # consistency with paper eq. 3: q_{k+1} = q_k + qdot_k dt + qddot_k dt^2
    np.testing.assert_allclose((q + qd * dt + qdd * dt * dt).numpy(), step_major(full[:, :, 2:]).numpy(), atol=1e-6)

    def std(net, x, cols=None):
        mean, sd = (torch.as_tensor(a.numpy(), dtype=torch.float64) for a in (net.in_mean, net.in_std))
        return (x - mean[:cols]) / sd[:cols]

    d = nets.dynamics
    assert rel_err(lag[0].numpy(), std(d.mass, q)) < TOL
    assert rel_err(lag[1].numpy(), qd / torch.as_tensor(d.mass.in_std.numpy(), dtype=torch.float64)) < TOL
    assert rel_err(lag[2].numpy(), std(d.potential, q)) < TOL
    assert rel_err(lag[3].numpy(), std(d.force, torch.cat([q, qd], 1))) < TOL
    assert rel_err(x_reward.numpy(), std(nets.reward, torch.cat([q, qd], 1), 36)) < TOL
    z_h = torch.cat([full[:, :, -1], (full[:, :, -1] - full[:, :, -2]) / dt], -1).reshape(b * s, 36)
    assert rel_err(x_value.numpy(), std(nets.value, z_h)) < TOL
    with pytest.raises(ValueError, match="value_x must have shape"):
        trajectory.finite_differences(warr(traj), warr(q0), warr(qd0), dt, *outs,
                                      dataclasses.replace(inputs, value_x=x_reward))  # fmt: skip


def test_finite_differences_draw_their_samples_as_the_sampler_does():
    """F with a draw: the same samples as :func:`cem.sample` (bit for bit, written back) and the
    same points and inputs as F on those samples; the seed is left alone."""
    rng = np.random.default_rng()
    b, s, m, h, dt = 2, 7, 5, 3, 0.02
    nets = warp_networks(random_networks(hidden=(8,), seed=int(rng.integers(1 << 30))), DEV)
    mu, mu_rl = (0.2 * rng.standard_normal((2, b, h, 18))).astype(np.float32)
    sigma = (0.05 + 0.1 * rng.random((b, h, 18))).astype(np.float32)
    q0 = (0.1 * rng.standard_normal((b, 18))).astype(np.float32)
    qd0 = rng.standard_normal((b, 18)).astype(np.float32)
    seed0 = int(rng.integers(1 << 20))
    seed = warr([seed0], dtype=int)
    p = h * b * s

    def zeros(*shape):
        return wp.zeros(shape, dtype=float, device=DEV)

    def run(draw, n_samples=s):
        samples, outs = zeros(b, s, h, 18), [zeros(p, 18) for _ in range(3)]
        lag = tuple(zeros(p, c) for c in (18, 18, 18, 36))
        inputs = trajectory.PointInputs(input_stats(nets.dynamics), lag, nets.reward, zeros(p, 36), nets.value,
                                        zeros(b * s, 36))  # fmt: skip
        g = cem.gaussian_draw(seed, warr(mu), warr(sigma), warr(mu_rl), 0.3, m, True, n_samples, seed_offset=3)
        if not draw:
            cem.draw_samples(g, samples)
        trajectory.finite_differences(samples, warr(q0), warr(qd0), dt, *outs, inputs, g if draw else None)
        return [a.numpy() for a in (samples, *outs, *lag, inputs.reward_z, inputs.value_x)]

    drawn = run(True)
    for a, b_ in zip(run(False), drawn, strict=True):
        np.testing.assert_array_equal(a, b_)
    assert seed.numpy()[0] == seed0
    np.testing.assert_array_equal(drawn[0][:, 0], mu)  # the mean itself, then noise around it
    assert np.abs(drawn[0][:, 1:m] - mu[:, None]).max() > 0.05
    with pytest.raises(ValueError, match="draw must be of 7 samples"):
        run(True, n_samples=s + 1)


def test_actuator_matches_reference():
    rng = np.random.default_rng(1)
    n = 40
    a = (3 * rng.standard_normal((n, 12))).astype(np.float32)
    q = rng.standard_normal((n, 18)).astype(np.float32)
    qd = (5 * rng.standard_normal((n, 18))).astype(np.float32)
    u = wp.zeros((n, 12), dtype=float, device=DEV)
    trajectory.actuator_torques(warr(a), warr(q), warr(qd), warr(go1.DEFAULT_JOINT_POS), warr(go1.TORQUE_LIMIT),
                                go1.DEFAULT_KP, go1.DEFAULT_KD, go1.ACTION_SCALE, u)  # fmt: skip
    t = [torch.as_tensor(x, dtype=torch.float64) for x in (a, q, qd)]
    u_ref = ref.actuator(*t)
    assert rel_err(u.numpy(), u_ref) < TOL
    assert (np.abs(u.numpy()) >= go1.TORQUE_LIMIT - 1e-4).any()  # the clip was exercised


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
    trajectory.discounted_returns(warr(reward), root, warr(value), h, gamma, lam, penalty == "squared", limit, ret)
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
    trajectory.discounted_returns(warr(reward), warr(root_bad), warr(value), h, gamma, lam, penalty == "squared",
                                  np.inf, ret)  # fmt: skip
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
        trajectory.feature_returns(warr(fr, dtype), reward_net, warr(fv, dtype), value_net, warr(t), h, gamma, lam,
                                   penalty == "squared", lim, ret)  # fmt: skip
        return ret.numpy()

    got = run(feat_r, feat_v, tau, limit)
    np.testing.assert_array_equal(got <= DISCARDED / 2, ~kept)
    assert rel_err(got[kept], ret_ref[kept]) < TOL
    # pending features: the last hidden layer's products, bias and tanh added by the kernel
    z_r, z_v = (rng.uniform(-1.5, 1.5, (n, w)).astype(np.float16).astype(np.float32) for n, w in ((p, wr), (b * s, wv)))
    f_r = np.tanh(z_r + reward_net.layers[0].bias.numpy())
    f_v = np.tanh(z_v + value_net.layers[0].bias.numpy())
    trajectory.feature_returns(warr(z_r, dtype), reward_net, warr(z_v, dtype), value_net, warr(tau), h, gamma, lam,
                               penalty == "squared", np.inf, ret, reward_pending=True, value_pending=True)  # fmt: skip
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
        trajectory.feature_returns(warr(feat_r), reward_net, warr(feat_v), two, warr(tau), h, gamma, lam, False, limit,
                                   ret)  # fmt: skip


@pytest.mark.parametrize(("width", "dtype"), [(40, wp.float32), (37, wp.float16)])
def test_split_input_layer_matches_the_whole_layer(width, dtype):
    """The first layer split by its inputs (a product over the standardised states, then the
    torque kernel adding the raw torques with their standardisation folded in) equals the whole
    layer on ``[z_std, u_std]``, for widths that fill whole vec4 columns or not."""
    rng = np.random.default_rng()
    torch.manual_seed(int(rng.integers(1 << 30)))
    model = MLP(48, 1, [width, 8], "tanh")
    with torch.no_grad():
        model.in_mean.copy_(torch.randn(48))
        model.in_std.copy_(0.5 + torch.rand(48))
    net = mlp_weights_from_torch(model, DEV)
    split = trajectory.split_input_layer(net)
    rows = 23
    z_std = rng.standard_normal((rows, 36)).astype(np.float32)
    tau = (5.0 * rng.standard_normal((rows, 18))).astype(np.float32)
    pre = trajectory.torque_layer_pre(split, rows, DEV)
    dense_forward(split.state, (36, width), "linear", warr(z_std), pre)
    y = wp.zeros((rows, width), dtype=dtype, device=DEV)
    trajectory.torque_layer(split, pre, warr(tau), y)
    mean, sd = model.in_mean.double()[36:], model.in_std.double()[36:]
    x = torch.cat([torch.as_tensor(z_std, dtype=torch.float64), (torch.as_tensor(tau[:, 6:], dtype=torch.float64)
                   - mean) / sd], 1)  # fmt: skip
    lin = model.layers[0]
    y_ref = torch.tanh(x @ lin.weight.double().T + lin.bias.double()).detach()
    assert rel_err(y.numpy(), y_ref) < (TOL if dtype == wp.float32 else 2e-3)
    with pytest.raises(ValueError, match="torque_layer_pre view"):
        trajectory.torque_layer(split, warr(np.zeros((rows, width), np.float32)), warr(tau), y)
    with pytest.raises(ValueError, match="12 inputs"):
        trajectory.split_input_layer(mlp_weights_from_torch(MLP(40, 1, [8]), DEV))


@pytest.mark.parametrize(("full", "dtype"), [(1, wp.float32), (1, wp.float16), (0, wp.float32)])
def test_head_torque_layer_is_the_head_then_the_torque_layer(full, dtype):
    """The fused launch writes the torques and the reward's first layer bit for bit as the inverse
    dynamics' head followed by the torque layer, on fresh random terms (full or diagonal mass,
    float32 or half adjoints and activations), for one to the most points per block, with the
    state part holding its bias or as a bare product; it rejects terms that are not the head's,
    products of the wrong shape and block sizes out of range."""
    from pepc_warp.kernels.lagrangian import inverse_head_kernel

    rng = np.random.default_rng()
    torch.manual_seed(int(rng.integers(1 << 30)))
    model = MLP(48, 1, [37, 8], "tanh")
    with torch.no_grad():
        model.in_mean.copy_(torch.randn(48))
        model.in_std.copy_(0.5 + torch.rand(48))
    split = trajectory.split_input_layer(mlp_weights_from_torch(model, DEV))
    rows = 29
    nets = warp_networks(random_networks(hidden=(8,), seed=int(rng.integers(1 << 30))), DEV)
    st = input_stats(nets.dynamics)
    for a in (st.mass_std, st.pot_std):  # stds away from one, so that a misplaced one shows
        a.assign((0.5 + rng.random(a.shape[0])).astype(np.float32))

    def r(*shape, dt=float, scale=1.0):
        return warr((scale * rng.standard_normal(shape)).astype(np.float32), dt)

    terms = [r(rows, 171), r(rows, 18), r(rows, 18), r(rows, 18), r(rows, 18, dt=dtype), r(rows, scale=0.3),
             r(rows, 18, dt=dtype), r(rows, 18), st, full, 0.01]  # fmt: skip
    pre = trajectory.torque_layer_pre(split, rows, DEV)
    pre._pre_base.assign(rng.standard_normal(pre._pre_base.shape).astype(np.float32))
    tau_ref = wp.zeros((rows, 18), dtype=float, device=DEV)
    wp.launch(inverse_head_kernel, dim=(rows, 18), inputs=terms, outputs=[tau_ref], device=DEV)
    y_ref = wp.zeros((rows, 37), dtype=dtype, device=DEV)
    trajectory.torque_layer(split, pre, tau_ref, y_ref)
    for points in (1, 3, trajectory.TORQUE_POINTS, trajectory.TORQUE_MAX_POINTS):  # 29 rows: a partial last block
        tau = wp.full((rows, 18), np.nan, dtype=float, device=DEV)
        y = wp.full((rows, 37), np.nan, dtype=dtype, device=DEV)
        trajectory.head_torque_layer(split, pre, terms, tau, y, points=points)
        np.testing.assert_array_equal(tau.numpy(), tau_ref.numpy())
        np.testing.assert_array_equal(y.numpy(), y_ref.numpy())
    assert np.abs(y.numpy()).max() > 0.1
    with pytest.raises(ValueError, match="the 11 inputs of inverse_terms"):
        trajectory.head_torque_layer(split, pre, terms[:-1], tau, y)
    # the state part as a bare product (float32 or half), the bias added in the kernel: the same
    # bits as the torque layer on pre = product + bias in float32
    prod = rng.standard_normal((rows, 37)).astype(np.float32 if dtype == wp.float32 else np.float16)
    base = np.zeros(pre._pre_base.shape, np.float32)
    base[:, :37] = prod.astype(np.float32) + split.bias4.numpy().reshape(-1)[:37]
    pre._pre_base.assign(base)
    trajectory.torque_layer(split, pre, tau_ref, y_ref)
    for points in (1, trajectory.TORQUE_MAX_POINTS):  # a block per point, and the kernel over blocks of points
        y = wp.full((rows, 37), np.nan, dtype=dtype, device=DEV)
        trajectory.head_torque_layer(split, warr(prod, dtype), terms, tau, y, points=points, product=True)
        np.testing.assert_array_equal(y.numpy(), y_ref.numpy())
    with pytest.raises(ValueError, match="state product must be"):
        trajectory.head_torque_layer(split, warr(prod[:, :36], dtype), terms, tau, y, product=True)
    assert trajectory.torque_points(8480) == 1 and trajectory.torque_points(1 << 19) == trajectory.TORQUE_POINTS
    for points in (0, trajectory.TORQUE_MAX_POINTS + 1):
        with pytest.raises(ValueError, match="points per block must be"):
            trajectory.head_torque_layer(split, pre, terms, tau, y, points=points)


def test_record_rollout_writes_only_the_steps_given():
    rng = np.random.default_rng()
    b, h = 3, 4
    q = rng.standard_normal((b, 18)).astype(np.float32)
    a = rng.standard_normal((b, 12)).astype(np.float32)
    q_traj = wp.zeros((b, h, 18), dtype=float, device=DEV)
    a_traj = wp.zeros((b, h, 12), dtype=float, device=DEV)
    qw, aw = wp.array(q, dtype=float, device=DEV), wp.array(a, dtype=float, device=DEV)
    trajectory.record_rollout(qw, aw, 1, 2, q_traj, a_traj)  # q at step 1, a at step 2
    trajectory.record_rollout(qw, aw, -1, 0, q_traj, a_traj)  # only a at step 0
    qt, at = q_traj.numpy(), a_traj.numpy()
    np.testing.assert_array_equal(qt[:, 1], q)
    np.testing.assert_array_equal(at[:, 2], a)
    np.testing.assert_array_equal(at[:, 0], a)
    assert not qt[:, [0, 2, 3]].any() and not at[:, [1, 3]].any()
    with pytest.raises(ValueError, match="out of range"):
        trajectory.record_rollout(qw, aw, h, -1, q_traj, a_traj)
