"""PPO wiring: config -> rsl-rl dict, a short CPU run through the runner, checkpoints and resume."""

import pytest
import torch

from pepc_warp.config import apply_overrides
from pepc_warp.training import DreamerConfig, Go1Runner, TrainConfig, load_checkpoint_file, to_rsl_rl_dict

PLAIN = DreamerConfig(enabled=False)
"""Plain PPO (the Dreamer's loop is tested in test_training_dreamer.py)."""


def test_rsl_rl_dict():
    cfg = apply_overrides(TrainConfig(dreamer=PLAIN), ["algorithm.entropy_coef=0.005", "actor.hidden_dims=(64, 64)"])
    d = to_rsl_rl_dict(cfg)
    assert d["obs_groups"] == {"actor": ["policy"], "critic": ["critic"]}
    assert d["actor"]["class_name"] == "MLPModel" and d["actor"]["hidden_dims"] == [64, 64]
    assert d["actor"]["distribution_cfg"]["class_name"] == "GaussianDistribution"
    assert d["algorithm"]["class_name"] == "PPO" and d["algorithm"]["entropy_coef"] == 0.005
    with pytest.raises(KeyError, match="unknown config key"):
        apply_overrides(cfg, ["algorithm.entropy=0.1"])
    with pytest.raises(ValueError, match="bad value"):
        apply_overrides(cfg, ["num_steps_per_env=abc"])


def test_runner_learns_saves_and_resumes(env4, tmp_path):
    cfg = TrainConfig(num_steps_per_env=6, save_interval=1, logger="tensorboard", dreamer=PLAIN)
    cfg = apply_overrides(cfg, ["actor.hidden_dims=(32, 32)", "critic.hidden_dims=(32, 32)"])
    runner = Go1Runner(env4, to_rsl_rl_dict(cfg), log_dir=str(tmp_path), device="cpu")
    before = [p.detach().clone() for p in runner.alg.get_policy().parameters()]
    runner.learn(2, init_at_random_ep_len=True)
    after = list(runner.alg.get_policy().parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=False)), "PPO did not update the actor"
    ckpt = tmp_path / "model_1.pt"
    assert ckpt.is_file()
    data = load_checkpoint_file(ckpt)
    assert data["infos"]["env_state"]["common_step_counter"] == env4.common_step_counter
    resumed = Go1Runner(env4, to_rsl_rl_dict(cfg), log_dir=None, device="cpu")
    resumed.load(str(ckpt))
    assert resumed.current_learning_iteration == 2, "the loaded iteration 1 is done: continue at 2"
    for a, b in zip(resumed.alg.get_policy().parameters(), runner.alg.get_policy().parameters(), strict=False):
        torch.testing.assert_close(a, b)


def test_bad_checkpoints(env4, tmp_path):
    with pytest.raises(FileNotFoundError):
        load_checkpoint_file(tmp_path / "missing.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="corrupt"):
        load_checkpoint_file(corrupt)
    other = tmp_path / "other.pt"
    torch.save({"weights": 1}, other)
    with pytest.raises(ValueError, match="not an rsl-rl checkpoint"):
        load_checkpoint_file(other)
    runner = Go1Runner(
        env4, to_rsl_rl_dict(TrainConfig(num_steps_per_env=4, dreamer=PLAIN)), log_dir=None, device="cpu"
    )
    with pytest.raises(FileNotFoundError):
        runner.load(str(tmp_path / "missing.pt"))
    with pytest.raises(ValueError, match="could not be loaded"):
        runner.load(str(corrupt))


def test_env_config_round_trips_through_json():
    """play.py rebuilds the env from the run's config.json, terrain grid included."""
    import json

    from pepc_warp.config import from_dict, to_dict
    from pepc_warp.envs import Go1EnvConfig
    from pepc_warp.envs.go1_env import terrain_from_name

    for name in ("flat", "stairs_14", "curriculum"):
        cfg = Go1EnvConfig(num_envs=8, device="cpu", terrain=terrain_from_name(name))
        back = from_dict(Go1EnvConfig, json.loads(json.dumps(to_dict(cfg))))
        assert back == cfg, name
