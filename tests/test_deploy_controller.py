"""The deployment controller (pepc_warp.deploy) on a tiny trained run: history, resets, fallbacks, bad
input, every variant's planner, ONNX against torch."""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
import torch

from pepc_warp.deploy import Controller, ControllerConfig, OnnxModels, TorchForwardPlanner, env_policy, make_planner
from pepc_warp.envs.observations import OBS_COMMANDS, OBS_GRAVITY, POLICY_OBS_DIM
from pepc_warp.models import VARIANT_NAMES
from pepc_warp.models.frames import rotate_xy
from pepc_warp.planning import PlannerConfig
from pepc_warp.robots import go1

TINY = PlannerConfig(horizon=3, iterations=2, samples=8, policy_samples=2, elites=3)
"""A planner small enough for the CPU."""
NO_BUDGET = 1e3
"""A tick budget [s] no CPU tick misses (fallbacks in these tests come from their inputs only)."""
BACKEND = {"ours": "warp_inverse", "lnn_inverse": "warp_inverse", "delan": "warp_forward",
           "lnn_forward": "warp_forward", "onn": "torch_forward", "com_lnn": "torch_forward"}  # fmt: skip


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Small batches: one torch thread (several stall on a busy CPU)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def trained(tiny_models):
    from pepc_warp.training.shipped import load_trained

    return load_trained(tiny_models[1])


def mpc(variant="ours", **kw) -> ControllerConfig:
    return ControllerConfig(mode="mpc", variant=variant, planner=TINY, **{"budget_s": NO_BUDGET, **kw})


def observations(n: int, ticks: int, seed: int = 0) -> list[torch.Tensor]:
    """Plausible proprioception: gravity down, joints near the default pose, small rates."""
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(ticks):
        obs = 0.1 * torch.randn(n, POLICY_OBS_DIM, generator=gen)
        obs[:, OBS_GRAVITY] = torch.tensor([0.0, 0.0, -1.0])
        out.append(obs)
    return out


def test_history_and_actor_inputs_match_the_env_step_by_step(trained):
    """The controller's history is the env's ``history`` group at every step, through a reset of
    one robot; its z_hat, dream and actions are what training fed and got from the actor."""
    env = trained.make_env(num_envs=3, device="cpu", seed=3)
    controller = Controller(trained, 3, ControllerConfig(mode="policy"))
    act = env_policy(controller, env)
    obs = env.get_observations()
    reset_seen = False
    for t in range(8):
        if t == 3:  # robot 1 times out in this step: the env resets it and starts its history afresh
            length = env.episode_length_buf.clone()
            length[1] = env.max_episode_length - 1
            env.episode_length_buf = length
        actions = act(obs)
        assert torch.equal(controller.history.flat, obs["history"]), f"step {t}"
        assert torch.equal(controller.last_groups["z_hat"], obs["z_hat"])
        assert torch.equal(controller.last_groups["dream"], obs["dream"])
        assert torch.equal(actions, trained.actor(obs))
        obs, _, dones, _ = env.step(actions)
        if bool(dones[1]):
            reset_seen = True
            slots = obs["history"][1].view(env.cfg.history_length, POLICY_OBS_DIM)
            assert torch.equal(slots, slots[:1].expand_as(slots)), "a fresh episode fills every slot"
    assert reset_seen


def test_reset_of_one_robot_clears_only_its_history_and_plan(trained):
    controller = Controller(trained, 3, mpc())
    seq = observations(3, 4)
    for obs in seq[:3]:
        controller.act(obs)
    before = controller.history.buffer.clone()
    assert bool(controller.planner.planner.has_prev.numpy().all())
    controller.reset([1])
    assert controller.planner.planner.has_prev.numpy().tolist() == [1, 0, 1]
    controller.act(seq[3])
    after = controller.history.buffer
    assert torch.equal(after[1], seq[3][1].expand_as(after[1])), "robot 1 starts afresh from its new observation"
    for r in (0, 2):
        assert torch.equal(after[r, :-1], before[r, 1:]) and torch.equal(after[r, -1], seq[3][r])
    controller.reset(torch.tensor([False, False, True]))  # a done mask works too
    assert bool(controller.history.fresh[2]) and not bool(controller.history.fresh[0])


def test_nan_row_falls_back_to_the_policy_for_that_robot_only(trained):
    clean, broken = Controller(trained, 3, mpc()), Controller(trained, 3, mpc())
    seq = observations(3, 4, seed=1)
    for t, obs in enumerate(seq):
        bad = obs.clone()
        if t == 2:
            bad[1, 10] = float("nan")
            bad[1, 30] = float("inf")
        a_clean, a_bad = clean.act(obs), broken.act(bad)
        assert torch.isfinite(a_bad).all()
        assert torch.equal(a_clean[[0, 2]], a_bad[[0, 2]]), f"tick {t}: other robots must be unaffected"
        if t == 2:
            assert broken.last_fallback.tolist() == [False, True, False]
            held = broken.last_groups["policy"][1]
            assert held[10] == seq[1][1, 10] and held[30] == seq[1][1, 30], "the last finite values are held"
            assert torch.equal(a_bad[1], broken.models.act(broken.last_groups)[1]), "robot 1 gets the policy's action"
    assert broken.log.nan_fallback_robots == 1 and clean.log.nan_fallback_robots == 0


@pytest.mark.parametrize("fallback", [True, False])
def test_a_tick_over_budget_is_counted_and_falls_back(trained, fallback):
    controller = Controller(trained, 2, mpc(budget_s=1e-9, fallback_on_miss=fallback))
    for obs in observations(2, 3):
        actions = controller.act(obs)
        policy = controller.models.act(controller.last_groups)
        assert torch.equal(actions, policy) == fallback
    s = controller.log.summary()
    assert s["budget_misses"] == 3 and s["ticks"] == 3
    assert s["budget_fallback_robots"] == (6 if fallback else 0)
    assert s["tick_ms_median"] > 0 and s["planner_ms_median"] > 0


@pytest.mark.parametrize("variant", VARIANT_NAMES)
def test_mpc_gives_finite_actions_for_every_variant(trained, variant):
    env = trained.make_env(num_envs=2, device="cpu", seed=4)
    controller = Controller(trained, 2, mpc(variant))
    assert controller.planner.backend == BACKEND[variant]
    act = env_policy(controller, env)
    obs = env.get_observations()
    for _ in range(3):
        actions = act(obs)
        assert actions.shape == (2, go1.NU) and bool(torch.isfinite(actions).all())
        obs, *_ = env.step(actions)
    assert controller.log.planner_fallback_robots == 0


@pytest.mark.parametrize("variant", ["ours", "delan", "onn"])
def test_given_first_action_is_the_policy_action_of_the_tick(trained, variant):
    """With ``first_action="given"`` every backend's RL rollout starts from the expert's action."""
    given = dataclasses.replace(TINY, first_action="given")
    controller = Controller(trained, 2, ControllerConfig(mode="mpc", variant=variant, planner=given,
                                                         budget_s=NO_BUDGET))  # fmt: skip
    policy = Controller(trained, 2, ControllerConfig(mode="policy"))
    for obs in observations(2, 3, seed=5):
        controller.act(obs)
        expert = policy.act(obs)
        planner = controller.planner
        a_rl = planner.a_rl if isinstance(planner, TorchForwardPlanner) else planner.planner.a_rl
        a_rl = a_rl if isinstance(a_rl, torch.Tensor) else torch.as_tensor(a_rl.numpy())
        torch.testing.assert_close(a_rl[:, 0], expert, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("variant", ["ours", "delan", "onn"])
def test_mpc_tracks_the_unscaled_command_of_the_observation(trained, variant):
    """With tracking weights every backend plans for the command that the observation holds,
    divided by the trained env's observation scales; without them the command is not read."""
    tracking = dataclasses.replace(TINY, tracking_lin_weight=0.02, tracking_ang_weight=0.01)
    scales = trained.env_cfg.obs_scales
    scale = torch.tensor([scales.lin_vel, scales.lin_vel, scales.ang_vel])
    for cfg in (tracking, TINY):
        controller = Controller(trained, 2, ControllerConfig(mode="mpc", variant=variant, planner=cfg,
                                                             budget_s=NO_BUDGET))  # fmt: skip
        for obs in observations(2, 2, seed=6):
            actions = controller.act(obs)
            assert bool(torch.isfinite(actions).all())
            planner = controller.planner
            command = planner.command if isinstance(planner, TorchForwardPlanner) else planner.planner.command
            command = command if isinstance(command, torch.Tensor) else torch.as_tensor(command.numpy())
            want = obs[:, OBS_COMMANDS] / scale if cfg.tracks else torch.zeros(2, 3)
            torch.testing.assert_close(command, want)
        assert controller.log.planner_fallback_robots == 0


def test_bad_input_gives_clear_errors(trained):
    controller = Controller(trained, 2, ControllerConfig(mode="policy"))
    with pytest.raises(ValueError, match=r"shape \(2, 45\)"):
        controller.act(torch.zeros(3, POLICY_OBS_DIM))
    with pytest.raises(ValueError, match=r"shape \(2, 45\)"):
        controller.act(torch.zeros(2, POLICY_OBS_DIM - 1))
    with pytest.raises(TypeError, match="torch.Tensor"):
        controller.act([[0.0] * POLICY_OBS_DIM] * 2)
    with pytest.raises(TypeError, match="floating-point"):
        controller.act(torch.zeros(2, POLICY_OBS_DIM, dtype=torch.int64))
    with pytest.raises(ValueError, match=r"\[0, 2\)"):
        controller.reset([2])
    with pytest.raises(ValueError, match="unknown dynamics variant 'nope'"):
        ControllerConfig(variant="nope")
    with pytest.raises(ValueError, match="unknown controller mode"):
        ControllerConfig(mode="dance")
    with pytest.raises(ValueError, match="num_robots"):
        Controller(trained, 0)
    without = dataclasses.replace(trained, dynamics={k: v for k, v in trained.dynamics.items() if k != "delan"})
    with pytest.raises(ValueError, match="no 'delan' dynamics"):
        Controller(without, 2, mpc("delan"))
    with pytest.raises(FileNotFoundError, match="do not exist"):
        Controller("/nonexistent/models", 2)


def test_inverse_plan_is_kept_in_the_heading_frame_of_its_first_pose(trained):
    """After a step, the shifted solution is re-expressed where the next estimate puts the robot."""
    planner = make_planner(trained, "ours", TINY, 2)
    z = torch.zeros(2, go1.NZ)
    z[:, go1.NQ - go1.NU : go1.NQ] = torch.as_tensor(go1.DEFAULT_JOINT_POS)
    z[:, 2] = go1.NOMINAL_BASE_HEIGHT
    z[:, go1.NQ] = 0.5  # walking forward: the plan's base moves
    planner.plan(z)
    mu = torch.as_tensor(planner.planner.mu.numpy())
    kept = torch.as_tensor(planner.planner.mu_prev.numpy())
    ref = mu[:, 0]
    expect_xy = rotate_xy(mu[:, 1:, 0:2] - ref[:, None, 0:2], -ref[:, None, 5])
    torch.testing.assert_close(kept[:, :-1, 0:2], expect_xy)
    torch.testing.assert_close(kept[:, :-1, 5], mu[:, 1:, 5] - ref[:, None, 5])
    torch.testing.assert_close(kept[:, :-1, 2:5], mu[:, 1:, 2:5])
    torch.testing.assert_close(kept[:, :-1, 6:], mu[:, 1:, 6:])


def test_torch_forward_planner_scores_like_the_warp_forward_planner(trained):
    """The PyTorch path's rollout and returns equal the Warp forward planner's on the same samples."""
    warp = make_planner(trained, "delan", dataclasses.replace(TINY, iterations=1), 2)
    d = trained.dreamer
    torch_planner = TorchForwardPlanner(trained.dynamics["delan"].step, d.policy, d.reward, d.value, d.actuator,
                                        warp.config, 2)  # fmt: skip
    z = torch.zeros(2, go1.NZ)
    z[:, go1.NQ - go1.NU : go1.NQ] = torch.as_tensor(go1.DEFAULT_JOINT_POS) + 0.05
    z[:, 2] = go1.NOMINAL_BASE_HEIGHT
    warp.plan(z)
    torch_planner.plan(z)
    torch.testing.assert_close(torch_planner.a_rl, torch.as_tensor(warp.planner.a_rl.numpy()), rtol=1e-4, atol=1e-5)
    samples = torch.as_tensor(warp.planner.samples.numpy())
    with torch.no_grad():
        returns = torch_planner._returns(z, samples)
    torch.testing.assert_close(returns, torch.as_tensor(warp.planner.returns.numpy()), rtol=1e-4, atol=1e-4)


def test_torch_forward_planner_improves_over_iterations(trained):
    d = trained.dreamer
    cfg = PlannerConfig(horizon=3, iterations=5, samples=64, policy_samples=0, elites=8, momentum=0.7, sigma_rl=0.5)
    planner = TorchForwardPlanner(trained.dynamics["onn"].step, d.policy, d.reward, d.value, d.actuator, cfg, 1)
    z = torch.zeros(1, go1.NZ)
    z[:, go1.NQ - go1.NU : go1.NQ] = torch.as_tensor(go1.DEFAULT_JOINT_POS)
    target = planner.plan(z)
    best = planner.best[0]
    assert best[-1] >= best[0] and bool(torch.isfinite(target).all())
    torch.testing.assert_close(target, planner.q_default + go1.ACTION_SCALE * planner.mu[:, 0])


def test_torch_forward_planner_draws_integrated_noise(trained):
    """``noise_integrations=2``: sigma per step kept, second differences far below white noise's."""
    d = trained.dreamer
    cfg = PlannerConfig(horizon=6, iterations=1, samples=2000, policy_samples=0, elites=8, noise_integrations=2,
                        include_means=False)  # fmt: skip
    planner = TorchForwardPlanner(trained.dynamics["onn"].step, d.policy, d.reward, d.value, d.actuator, cfg, 1)
    planner.sigma = torch.full_like(planner.sigma, 0.5)
    noise = ((planner._draw() - planner.mu[:, None]) / 0.5).numpy()
    assert abs(noise.std() - 1) < 0.03
    assert np.diff(noise, n=2, axis=2).std() < 0.15 * np.sqrt(6.0)  # white noise: sqrt(6)


@pytest.fixture(scope="module")
def onnx_dir(trained, tmp_path_factory):
    from pepc_warp.training.export import export_trained

    out = tmp_path_factory.mktemp("onnx")
    manifest = export_trained(trained, out)
    assert manifest["actor"]["file"] and manifest["encoder"]["file"] and manifest["dynamics_ours_step"]["file"]
    return out


def test_onnx_and_torch_controllers_agree_in_policy_mode(trained, onnx_dir):
    env = trained.make_env(num_envs=3, device="cpu", seed=5)
    torch_ctrl = Controller(trained, 3, ControllerConfig(mode="policy"))
    onnx_ctrl = Controller.from_onnx(onnx_dir, 3)
    assert isinstance(onnx_ctrl.models, OnnxModels)
    act = env_policy(torch_ctrl, env)
    obs = env.get_observations()
    for _ in range(5):
        actions = act(obs)
        if bool((env.episode_length_buf == 0).any()):
            onnx_ctrl.reset(env.episode_length_buf == 0)
        other = onnx_ctrl.act(obs["policy"], history_obs=obs["critic"][:, :POLICY_OBS_DIM])
        torch.testing.assert_close(other, actions, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(onnx_ctrl.last_groups["dream"], torch_ctrl.last_groups["dream"], rtol=1e-4,
                                   atol=1e-4)  # fmt: skip
        obs, *_ = env.step(actions)
    with pytest.raises(ValueError, match="mpc mode needs the PyTorch modules"):
        Controller(OnnxModels(onnx_dir), 3, mpc())


def test_onnx_controller_runs_without_the_training_code(onnx_dir):
    code = (
        "import sys, torch\n"
        "from pepc_warp.deploy import Controller\n"
        f"c = Controller.from_onnx({str(onnx_dir)!r}, 2)\n"
        "obs = torch.zeros(2, 45); obs[:, 5] = -1.0\n"
        "assert torch.isfinite(c.act(obs)).all()\n"
        "loaded = [m for m in sys.modules if m.startswith(('rsl_rl', 'pepc_warp.training'))]\n"
        "assert not loaded, loaded\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_deploy_planner_per_variant():
    from pepc_warp.deploy import DEPLOY_PLANNER, EVAL_HORIZONS, INVERSE_SIGMA_RL, deploy_planner, planner_config
    from pepc_warp.models.variants import VARIANTS

    assert INVERSE_SIGMA_RL == pytest.approx(DEPLOY_PLANNER.sigma_rl * go1.ACTION_SCALE)
    for v in VARIANT_NAMES:
        cfg = deploy_planner(v)
        assert cfg.horizon == EVAL_HORIZONS[v] and cfg.first_action == "given"
        inverse = VARIANTS[v].planner == "inverse"
        assert cfg.sigma_rl == (INVERSE_SIGMA_RL if inverse else DEPLOY_PLANNER.sigma_rl), v
        assert planner_config(v) == cfg, "the controller's default is the deployment planner"
    assert planner_config("ours", horizon=4).horizon == 4
    with pytest.raises(ValueError, match="unknown dynamics variant"):
        deploy_planner("nope")


def test_play_builds_the_deployment_planner_with_overrides():
    import argparse

    from pepc_warp.cli.play import controller_config
    from pepc_warp.deploy import deploy_planner

    from _scripts import ROOT  # noqa: F401  (benchmarks on sys.path, as the other script tests)

    trained = argparse.Namespace(dreamer=None, train_cfg=None)
    args = argparse.Namespace(controller="mpc", dynamics="ours", planner=["samples=64"], horizon=None, budget_ms=None)
    cfg = controller_config(trained, args)
    assert cfg.planner == dataclasses.replace(deploy_planner("ours"), samples=64)
    args.planner = ["tracking_lin_weight=0.02", "tracking_ang_weight=0.01"]  # the tracking term's weights
    cfg = controller_config(trained, args).planner
    assert (cfg.tracking_lin_weight, cfg.tracking_ang_weight, cfg.tracks) == (0.02, 0.01, True)
