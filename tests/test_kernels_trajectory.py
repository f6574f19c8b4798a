"""Finite differences, actuator and the Dreamer rollout's records against PyTorch float64."""

import dataclasses

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels import cem, trajectory
from pepc_warp.kernels.lagrangian import input_stats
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


@pytest.mark.parametrize("integrations", [0, 1, 2])
def test_finite_differences_draw_their_samples_as_the_sampler_does(integrations):
    """F with a draw (white or integrated noise): the same samples as :func:`cem.sample` (bit for
    bit, written back) and the same points and inputs as F on those samples; the seed is left alone."""
    rng = np.random.default_rng()
    b, s, m, h, dt = 2, 7, 5, 6, 0.02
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
        g = cem.gaussian_draw(seed, warr(mu), warr(sigma), warr(mu_rl), 0.3, m, True, n_samples, seed_offset=3,
                              integrations=integrations)  # fmt: skip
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
    trajectory.actuator_torques(warr(a), warr(q), warr(qd), q_default=warr(go1.DEFAULT_JOINT_POS),
                                limit=warr(go1.TORQUE_LIMIT), kp=go1.DEFAULT_KP, kd=go1.DEFAULT_KD,
                                scale=go1.ACTION_SCALE, u=u)  # fmt: skip
    t = [torch.as_tensor(x, dtype=torch.float64) for x in (a, q, qd)]
    u_ref = ref.actuator(*t)
    assert rel_err(u.numpy(), u_ref) < TOL
    assert (np.abs(u.numpy()) >= go1.TORQUE_LIMIT - 1e-4).any()  # the clip was exercised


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
