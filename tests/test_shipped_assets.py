"""The trained models shipped in the package (pepc_warp/assets/checkpoints/go1): they load by default,
every module builds from the card, the policy steps the env and every variant's planner plans."""

import pytest
import torch

from pepc_warp.deploy import Controller, ControllerConfig, env_policy
from pepc_warp.envs.observations import OBS_GRAVITY, POLICY_OBS_DIM
from pepc_warp.models import VARIANT_NAMES
from pepc_warp.planning import PlannerConfig
from pepc_warp.training.shipped import SHIPPED_DIR, load_trained

TINY = PlannerConfig(horizon=3, iterations=2, samples=8, policy_samples=2, elites=3)
"""A planner small enough for the CPU."""
MAX_FILE_BYTES = 10 * 2**20
"""Each shipped file stays well under 10 MB."""


@pytest.fixture(scope="module")
def shipped():
    return load_trained()


def test_the_shipped_card_describes_every_variant_and_small_files(shipped):
    card = shipped.card
    assert set(card["variants"]) == set(VARIANT_NAMES)
    assert shipped.variants == tuple(card["variants"])
    assert card["iterations"] > 0 and card["env_steps"] >= card["iterations"] * card["num_envs"]
    for key in ("device", "commit", "final_losses", "obs_dims"):
        assert key in card, key
    for name, entry in card["files"].items():
        size = (SHIPPED_DIR / name).stat().st_size
        assert size == entry["bytes"] and size < MAX_FILE_BYTES, name
    for state in (torch.load(SHIPPED_DIR / n, weights_only=True) for n in card["files"]):
        tensors = [t for d in state.values() for t in (d.values() if isinstance(d, dict) else [d])]
        assert all(t.dtype == torch.float32 for t in tensors if t.is_floating_point())


def test_the_shipped_policy_steps_the_env(shipped):
    env = shipped.make_env(num_envs=2, device="cpu", seed=1, terrain=None)
    controller = Controller(shipped, 2, ControllerConfig(mode="policy"))
    act = env_policy(controller, env)
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(5):
            actions = act(obs)
            assert actions.shape == (2, 12) and bool(torch.isfinite(actions).all())
            direct = shipped.actor(obs)
            torch.testing.assert_close(actions, direct, rtol=1e-5, atol=1e-5)
            obs, rewards, _, _ = env.step(actions)
            assert bool(torch.isfinite(rewards).all())


@pytest.mark.parametrize("variant", VARIANT_NAMES)
def test_every_shipped_variant_plans_one_step(shipped, variant):
    controller = Controller(shipped, 2, ControllerConfig(mode="mpc", variant=variant, planner=TINY, budget_s=1e3))
    obs = 0.1 * torch.randn(2, POLICY_OBS_DIM, generator=torch.Generator().manual_seed(0))
    obs[:, OBS_GRAVITY] = torch.tensor([0.0, 0.0, -1.0])
    actions = controller.act(obs)
    assert actions.shape == (2, 12) and bool(torch.isfinite(actions).all())
    assert controller.log.summary()["planner_fallback_robots"] == 0


def test_the_shipped_planner_model_beats_the_dream_model_it_came_from(shipped):
    """``planner_ours.pt`` (the card's ``finetune``) against the dream's ``ours`` on fresh rollouts of the
    shipped policy: a lower 16-step error and a lower joint-torque error of its inverse map."""
    from pepc_warp.evaluation import inverse_map_errors, policy_log, prediction_errors

    assert shipped.card["planner_dynamics"] == ["ours"] and "finetune" in shipped.card
    planner, dream = shipped.planning_dynamics("ours"), shipped.dynamics["ours"]
    assert planner is not dream
    log = {k: v.numpy() for k, v in policy_log(shipped, "flat", 8, 60, "cpu", seed=7).items()}
    errors = prediction_errors({"planner": planner, "dream": dream}, log, 16)
    assert errors["planner"]["state"][-1] < 0.7 * errors["dream"]["state"][-1], errors
    assert inverse_map_errors(planner, log)["torque_rel_rmse"] < inverse_map_errors(dream, log)["torque_rel_rmse"]


def test_evaluate_plans_with_the_dream_models_on_request(shipped):
    from _scripts import load

    pick = load("scripts/evaluate.py").with_planner_models
    assert pick(shipped, "shipped").planning_dynamics("ours") is shipped.planner_dynamics["ours"]
    dream = pick(shipped, "dream")
    assert dream.planning_dynamics("ours") is shipped.dynamics["ours"] and dream.planner_dynamics == {}
    assert shipped.planner_dynamics, "the shipped models keep theirs"
    with pytest.raises(ValueError, match="unknown planner models"):
        pick(shipped, "best")
