"""Transition logs from the Go1 env: shapes, the exploration walk, a policy's actions, bad input."""

import numpy as np
import pytest
import torch

from pepc_warp.training import DreamerConfig, Go1Runner, TrainConfig, to_rsl_rl_dict
from pepc_warp.training.transitions import KEYS, OU_KEEP, collect_transitions

STEPS = 6


def test_random_walk_log(env4):
    log = collect_transitions(env4, STEPS, action_std=0.5, seed=3, progress=False)
    n = env4.num_envs
    assert set(log) == {*KEYS, "dt"} and log["dt"] == pytest.approx(env4.dt)
    assert log["z"].shape == log["z_next"].shape == (STEPS, n, 36)
    assert log["a"].shape == (STEPS, n, 12) and log["u"].shape == (STEPS, n, 12)
    assert log["done"].shape == log["reward"].shape == (STEPS, n)
    assert all(np.isfinite(log[k]).all() for k in KEYS)
    # the walk from zero: Var(a_k) = std^2 (1 - keep^(2k)), each step correlated by keep with the last
    var = 0.25 * (1 - OU_KEEP ** (2 * np.arange(1, STEPS + 1)))
    np.testing.assert_allclose(log["a"].var(axis=(1, 2)) / var, 1.0, atol=0.7)
    # an episode that goes on starts where the last transition ended
    cont = ~log["done"][:-1]
    np.testing.assert_allclose(log["z"][1:][cont], log["z_next"][:-1][cont], atol=1e-6)
    again = collect_transitions(env4, 2, action_std=0.5, seed=3, progress=False)
    np.testing.assert_array_equal(again["a"], log["a"][:2])  # the noise follows the seed


def test_policy_actions_with_and_without_noise(env4):
    cfg = TrainConfig(num_steps_per_env=4, dreamer=DreamerConfig(enabled=False))
    runner = Go1Runner(env4, to_rsl_rl_dict(cfg), log_dir=None, device="cpu")
    policy = runner.get_inference_policy("cpu")
    seen = []

    def recorded(obs):
        seen.append(policy(obs).clone())
        return seen[-1]

    log = collect_transitions(env4, 3, policy=recorded, action_std=0.0, progress=False)
    np.testing.assert_array_equal(log["a"], torch.stack(seen).numpy())
    seen.clear()
    noisy = collect_transitions(env4, 3, policy=recorded, action_std=0.2, progress=False)
    off = noisy["a"] - torch.stack(seen).numpy()
    assert 0.01 < off.std() < 0.2


def test_bad_input(env4):
    with pytest.raises(ValueError, match="steps"):
        collect_transitions(env4, 0)
    with pytest.raises(ValueError, match="action_std"):
        collect_transitions(env4, 2, action_std=float("nan"))
    with pytest.raises(ValueError, match="action_std"):
        collect_transitions(env4, 2, action_std=-0.1)
    with pytest.raises(ValueError, match="non-finite"):
        collect_transitions(env4, 2, policy=lambda obs: torch.full((4, 12), float("nan")), progress=False)
