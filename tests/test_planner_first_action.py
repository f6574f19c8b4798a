"""A given first action of the RL rollout (``PlannerConfig.first_action="given"``): both Warp
planners and the PyTorch CEM seed their plans with it, and reproduce the Dreamer's own plan when
given the Dreamer policy's own action."""

import dataclasses

import numpy as np
import pytest
import torch

from pepc_warp.deploy._torch_cem import TorchForwardPlanner
from pepc_warp.models.dreamer import PDTorqueModel
from pepc_warp.planning import (
    ForwardDynamicsPlanner,
    InverseDynamicsPlanner,
    PlannerConfig,
    random_networks,
    warp_networks,
)
from pepc_warp.robots import go1

DEV = "cpu"
CFG = PlannerConfig(horizon=3, iterations=2, samples=16, policy_samples=4, elites=5, sigma_rl=0.3)
GIVEN = dataclasses.replace(CFG, first_action="given")
PLANNERS = [ForwardDynamicsPlanner, InverseDynamicsPlanner]


def states(n, rng):
    z = np.zeros((n, 36), dtype=np.float32)
    z[:, 6:18] = go1.DEFAULT_JOINT_POS + 0.05 * rng.standard_normal((n, 12))
    z[:, 18:] = 0.2 * rng.standard_normal((n, 18))
    return z


def policy_action(nets, z: np.ndarray) -> np.ndarray:
    """The Dreamer policy's action ``pi(z)`` (float32, as the planner evaluates it)."""
    with torch.no_grad():
        return nets.policy_net(torch.as_tensor(z)).numpy()


@pytest.fixture(scope="module")
def nets():
    return random_networks(hidden=(16, 16), mass_kind="diagonal", seed=7)


@pytest.mark.parametrize("cls", PLANNERS)
def test_given_first_action_seeds_the_rl_rollout(nets, cls):
    rng = np.random.default_rng()
    z = states(3, rng)
    a0 = (0.3 * rng.standard_normal((3, 12))).astype(np.float32)
    wn = warp_networks(nets, DEV)
    given = cls(wn, GIVEN, num_robots=3, device=DEV)
    given.plan(z, first_action=a0)
    np.testing.assert_allclose(given.a_rl.numpy()[:, 0], a0, rtol=0, atol=1e-6)
    own = cls(wn, CFG, num_robots=3, device=DEV)
    own.plan(z)
    # a different first action moves the whole RL rollout (later steps follow from it) ...
    assert np.abs(given.q_rl.numpy() - own.q_rl.numpy()).max() > 1e-4
    # ... and the Dreamer policy's own action reproduces the Dreamer's plan
    same = cls(wn, GIVEN, num_robots=3, device=DEV)
    same.plan(z, first_action=policy_action(nets, z))
    for name in ("a_rl", "q_rl", "mu", "target"):
        a, b = getattr(same, name).numpy(), getattr(own, name).numpy()
        assert np.abs(a - b).max() <= 1e-4 * max(np.abs(b).max(), 1.0), name


@pytest.mark.parametrize("cls", PLANNERS)
def test_first_action_is_required_exactly_when_configured(nets, cls):
    rng = np.random.default_rng()
    z = states(2, rng)
    wn = warp_networks(nets, DEV)
    with pytest.raises(ValueError, match="first_action must be passed exactly"):
        cls(wn, GIVEN, num_robots=2, device=DEV).plan(z)
    with pytest.raises(ValueError, match="first_action must be passed exactly"):
        cls(wn, CFG, num_robots=2, device=DEV).plan(z, first_action=np.zeros((2, 12), np.float32))
    with pytest.raises(ValueError, match=r"first_action must have shape \(2, 12\)"):
        cls(wn, GIVEN, num_robots=2, device=DEV).plan(z, first_action=np.zeros((2, 11), np.float32))


def test_config_refuses_unknown_first_action_and_the_grid_rollout():
    with pytest.raises(ValueError, match="first_action must be one of"):
        PlannerConfig(first_action="expert")
    with pytest.raises(ValueError, match="layer by layer"):
        PlannerConfig(first_action="given", dreamer_step="grid")


def test_torch_cem_seeds_its_rollout_with_the_given_action(nets):
    rng = np.random.default_rng()
    z = torch.as_tensor(states(2, rng))
    a0 = torch.as_tensor(0.3 * rng.standard_normal((2, 12)), dtype=torch.float32)
    act = PDTorqueModel(nq=18)

    def step(z, u):  # any forward model: the rollout's first action must be the given one
        return z + 0.01 * torch.cat([z[:, 18:], torch.zeros_like(z[:, :6]), u], dim=1)

    def make(cfg):
        return TorchForwardPlanner(step, nets.policy_net, lambda z, u: -z.pow(2).sum(-1), lambda z: z[:, 0], act,
                                   cfg, 2, torch.device("cpu"), "onn")  # fmt: skip

    given = make(GIVEN)
    given.plan(z, first_action=a0)
    torch.testing.assert_close(given.a_rl[:, 0], a0)
    with pytest.raises(ValueError, match="first_action must be passed exactly"):
        make(GIVEN).plan(z)
    with pytest.raises(ValueError, match=r"first_action must have shape \(2, 12\)"):
        make(GIVEN).plan(z, first_action=a0[:, :6])
