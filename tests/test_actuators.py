"""Actuator models: the PD kernel's limits, and an actuator network learned from logged PD data."""

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.envs import ActuatorConfig
from pepc_warp.envs.actuators import (
    ActuatorNet,
    ActuatorNetModule,
    JointLayout,
    PDActuator,
    _Buffers,
    actuator_net_features,
    fit_actuator_net,
)

from _scripts import load

N = 64


def _layout():
    layout = JointLayout()
    layout.coords_per_world, layout.dofs_per_world, layout.q_offset, layout.qd_offset = 19, 18, 7, 6
    return layout


def _buffers(rng):
    q = rng.uniform(-1, 1, (N, 19)).astype(np.float32)
    qd = rng.normal(0, 10, (N, 18)).astype(np.float32)
    target = rng.uniform(-1, 1, (N, 12)).astype(np.float32)
    strength = rng.uniform(0.9, 1.1, (N, 12)).astype(np.float32)
    arr = lambda a: wp.array(a, dtype=float, device="cpu")  # noqa: E731
    buf = _Buffers(
        arr(q.ravel()),
        arr(qd.ravel()),
        arr(target),
        arr(strength),
        wp.zeros(N * 18, dtype=float, device="cpu"),
        wp.zeros((N, 12), dtype=float, device="cpu"),
    )
    return buf, q, qd, target, strength


def _reference_limit(tau, qd, cfg):
    lim = np.broadcast_to(np.asarray(cfg.torque_limits, np.float64), tau.shape).copy()
    if cfg.torque_speed_limit:
        speeding = tau * qd > 0
        lim[speeding] = lim[speeding] * np.clip(1 - np.abs(qd[speeding]) / cfg.velocity_limit, 0, 1)
    return np.clip(tau, -lim, lim)


def test_pd_kernel_matches_reference():
    rng = np.random.default_rng()
    cfg = ActuatorConfig()
    buf, q, qd, target, strength = _buffers(rng)
    PDActuator(cfg, _layout(), N, 4, "cpu").compute(buf)
    ref = strength * (cfg.kp * (target - q[:, 7:]) - cfg.kd * qd[:, 6:])
    ref = _reference_limit(ref.astype(np.float64), qd[:, 6:].astype(np.float64), cfg)
    out = buf.joint_f.numpy().reshape(N, 18)
    np.testing.assert_allclose(out[:, 6:], ref, rtol=1e-5, atol=1e-4)
    assert np.all(out[:, :6] == 0.0), "the base must receive no actuator force"
    np.testing.assert_allclose(buf.torque_mean.numpy(), ref / 4, rtol=1e-5, atol=1e-4)
    assert np.abs(out[:, 6:]).max() <= max(cfg.torque_limits) + 1e-5


def test_actuator_net_learns_pd_and_kernel_matches_torch():
    """Fit the network on logged (error, velocity) -> torque data of a PD motor; it must beat the
    best constant predictor by far on held-out data, and the Warp kernel must equal the torch twin."""
    rng = np.random.default_rng(0)
    cfg = ActuatorConfig(torque_speed_limit=False)
    t = np.arange(3000) * 0.005
    err = 0.3 * np.sin(2 * np.pi * rng.uniform(0.5, 3, (1, 8)) * t[:, None] + rng.uniform(0, 6, (1, 8)))
    vel = np.gradient(err, 0.005, axis=0) * -1 + rng.normal(0, 0.2, err.shape)
    tau = np.clip(cfg.kp * err - cfg.kd * vel, -23.7, 23.7)
    feats = actuator_net_features(torch.tensor(err, dtype=torch.float32), torch.tensor(vel, dtype=torch.float32))
    target = torch.tensor(tau[2:], dtype=torch.float32)
    train, test = slice(0, 2000), slice(2000, None)
    net, mse = fit_actuator_net(feats[train], target[train], epochs=100, batch_size=1024, seed=0)
    with torch.no_grad():
        held_out = float(torch.mean((net(feats[test]) - target[test]) ** 2))
    baseline = float(torch.var(target[test]))
    assert held_out < 0.02 * baseline, (held_out, baseline, mse)

    buf, q, qd, tgt, strength = _buffers(rng)
    act = ActuatorNet(cfg, _layout(), N, 1, "cpu", module=net)
    act.compute(buf)
    x = torch.zeros(N, 12, 6)
    x[..., 0] = torch.tensor(tgt - q[:, 7:])
    x[..., 3] = torch.tensor(qd[:, 6:])
    with torch.no_grad():
        ref = (torch.tensor(strength) * net(x)).numpy().astype(np.float64)
    ref = _reference_limit(ref, qd[:, 6:].astype(np.float64), cfg)
    np.testing.assert_allclose(buf.joint_f.numpy().reshape(N, 18)[:, 6:], ref, rtol=1e-4, atol=1e-3)


def test_actuator_net_checkpoint_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        ActuatorNetModule.load(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt"):
        ActuatorNetModule.load(bad)
    good = tmp_path / "net.pt"
    ActuatorNetModule().save(good)
    assert isinstance(ActuatorNetModule.load(good), ActuatorNetModule)
    with pytest.raises(ValueError, match="net_checkpoint"):
        ActuatorNet(ActuatorConfig(kind="net"), _layout(), 2, 4, "cpu")


def test_bad_training_data():
    with pytest.raises(ValueError, match="NaN"):
        fit_actuator_net(torch.full((10, 6), float("nan")), torch.zeros(10))
    with pytest.raises(ValueError, match="rows"):
        fit_actuator_net(torch.zeros(10, 6), torch.zeros(9))


def test_env_stands_on_an_actuator_net_trained_from_a_pd_log(tmp_path):
    """scripts/train_actuator_net.py on a synthetic PD log -> Go1Env(actuator.kind='net') holds the pose."""
    from pepc_warp.envs import Go1Env, Go1EnvConfig
    from pepc_warp.envs.config import DomainRandConfig
    from pepc_warp.robots import go1

    mod = load("scripts/train_actuator_net.py")
    ckpt = tmp_path / "net.pt"
    assert mod.main(["--synthetic-pd", "40,1", "--out", str(ckpt), "--epochs", "60"]) == 0
    cfg = Go1EnvConfig(
        num_envs=2,
        device="cpu",
        actuator=ActuatorConfig(kind="net", net_checkpoint=str(ckpt)),
        domain_rand=DomainRandConfig(enabled=False),
    )
    env = Go1Env(cfg)
    for _ in range(50):
        _, _, dones, extras = env.step(torch.zeros(2, 12))
        assert not dones.any()
    assert (env.z[:, 2] > go1.NOMINAL_BASE_HEIGHT - 0.05).all() and (env.z[:, 2] < go1.NOMINAL_BASE_HEIGHT + 0.05).all()
    assert extras["torques"].abs().max() > 0.5
