"""The forward-dynamics baseline planner on Warp's CPU device, against a float64 PyTorch rollout."""

import dataclasses

import numpy as np
import pytest
import torch

from pepc_warp.planning import ForwardDynamicsPlanner, PlannerConfig, random_networks, warp_networks
from pepc_warp.planning import reference as ref
from pepc_warp.robots import go1

DEV = "cpu"
TOL = 1e-4
CFG = PlannerConfig(horizon=3, iterations=2, samples=16, policy_samples=4, elites=5, sigma_rl=0.3)


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def states(n, seed=0):
    rng = np.random.default_rng(seed)
    z = np.zeros((n, 36), dtype=np.float32)
    z[:, 6:18] = go1.DEFAULT_JOINT_POS + 0.05 * rng.standard_normal((n, 12))
    z[:, 18:] = 0.2 * rng.standard_normal((n, 18))
    return z


def forward_returns(nets, cfg, actions, q0, qd0):
    """Reference of eq. 4: roll out every action sequence (B, S, H, 12) from (q0, qdot0)."""
    b, s, h, _ = actions.shape
    q = q0[:, None].expand(b, s, 18).reshape(-1, 18)
    qd = qd0[:, None].expand(b, s, 18).reshape(-1, 18)
    ret = torch.zeros(b * s, dtype=actions.dtype)
    for k in range(h):
        u = ref.actuator(actions[:, :, k].reshape(-1, 12), q, qd, cfg.kp, cfg.kd)
        ret = ret + cfg.gamma**k * nets.reward_net(torch.cat([q, qd, u], -1))[:, 0]
        q, qd = ref.forward_step(nets, q, qd, u)
    ret = ret + cfg.gamma**h * nets.value_net(torch.cat([q, qd], -1))[:, 0]
    return ret.reshape(b, s).detach()


@pytest.mark.parametrize("mass_kind", ["full", "diagonal"])
def test_forward_planner_matches_reference(mass_kind):
    nets = random_networks(hidden=(16, 16), mass_kind=mass_kind, seed=4)
    planner = ForwardDynamicsPlanner(warp_networks(nets, DEV), CFG, num_robots=2, device=DEV)
    z = states(2)
    target = planner.plan(z).numpy()
    n64 = nets.to(torch.float64)
    zt = torch.as_tensor(z, dtype=torch.float64)
    q0, qd0 = zt[:, :18], zt[:, 18:]
    _, a_rl = ref.dreamer_rollout(n64, q0, qd0, CFG.horizon)
    assert rel_err(planner.a_rl.numpy(), a_rl.detach()) < TOL
    # the policy group's first sample is the RL action sequence itself
    np.testing.assert_allclose(planner.samples.numpy()[:, CFG.samples], planner.a_rl.numpy())
    actions = torch.as_tensor(planner.samples.numpy(), dtype=torch.float64)
    assert rel_err(planner.returns.numpy(), forward_returns(n64, CFG, actions, q0, qd0)) < TOL
    a0 = planner.mu.numpy()[:, 0]
    np.testing.assert_allclose(target, go1.DEFAULT_JOINT_POS + go1.ACTION_SCALE * a0, rtol=1e-6)
    u0 = ref.actuator(torch.as_tensor(a0, dtype=torch.float64), q0, qd0)
    assert rel_err(planner.u_cmd.numpy(), u0) < TOL


def test_forward_planner_improves_over_iterations():
    nets = random_networks(hidden=(16, 16), mass_kind="diagonal", seed=5)
    cfg = dataclasses.replace(CFG, iterations=6, samples=64, policy_samples=0, elites=8, momentum=0.7)
    planner = ForwardDynamicsPlanner(warp_networks(nets, DEV), cfg, num_robots=1, device=DEV)
    planner.plan(states(1, seed=1))
    best = planner.best.numpy()[0]
    assert best[-1] > best[0]
    # the mean is re-evaluated every iteration (include_means): the last is about the best seen
    assert best[-1] >= best.max() - 0.1 * (best.max() - best[0])


def test_forward_planner_on_fused_networks_matches_reference():
    """The fused kernels' float16 activations leave the rollouts' returns within half precision of
    float64 and the elites in place."""
    nets = random_networks(hidden=(16, 16), mass_kind="diagonal", seed=6)
    planner = ForwardDynamicsPlanner(warp_networks(nets, DEV), dataclasses.replace(CFG, fused="16x16/64"),
                                     num_robots=2, device=DEV)  # fmt: skip
    z = states(2, seed=2)
    planner.plan(z)
    zt = torch.as_tensor(z, dtype=torch.float64)
    actions = torch.as_tensor(planner.samples.numpy(), dtype=torch.float64)
    ret_ref = forward_returns(nets.to(torch.float64), CFG, actions, zt[:, :18], zt[:, 18:]).numpy()
    ret = planner.returns.numpy()
    assert 1e-7 < rel_err(ret, ret_ref) < 1e-2
    k = CFG.elites
    for a, b in zip(np.argsort(-ret, axis=1)[:, :k], np.argsort(-ret_ref, axis=1)[:, :k], strict=True):
        assert len(set(a) & set(b)) >= 0.8 * k


def test_dreamer_rollout_matches_models_dreamer():
    """Weights from ``pepc_warp.models.dreamer.Dreamer``: the planners' RL rollout is its Algorithm 1."""
    dreamer_mod = pytest.importorskip("pepc_warp.models.dreamer")
    variants = pytest.importorskip("pepc_warp.models.variants")
    from pepc_warp.planning import PlannerNetworks

    torch.manual_seed(3)
    dyn = variants.make_dynamics("lnn_forward", hidden=(16, 16), activation="tanh")
    dreamer = dreamer_mod.Dreamer(dyn, hidden=(16, 16), activation="tanh")
    nets = PlannerNetworks.from_dreamer(dreamer)
    cfg = dataclasses.replace(CFG, kp=dreamer.actuator.kp, kd=dreamer.actuator.kd)
    planner = ForwardDynamicsPlanner(warp_networks(nets, DEV), cfg, num_robots=2, device=DEV)
    z = states(2, seed=5)
    planner.plan(z)
    with torch.no_grad():
        roll = dreamer.double().dream(torch.as_tensor(z, dtype=torch.float64), CFG.horizon)
    assert rel_err(planner.q_rl.numpy(), roll.states[..., :18]) < TOL
    assert rel_err(planner.a_rl.numpy(), roll.actions) < TOL
