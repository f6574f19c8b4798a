"""The paper's training loop: PPO with the encoder and the Dreamer (pepc_warp.training.dreamer_ppo)."""

import json
import math

import pytest
import torch

from pepc_warp.cli.train import main as train_main
from pepc_warp.envs import Go1Env, Go1EnvConfig
from pepc_warp.models import VARIANT_NAMES
from pepc_warp.models.frames import to_heading_frame
from pepc_warp.training import DreamerConfig, ModelConfig, TrainConfig, load_checkpoint_file, make_runner
from pepc_warp.training.export import export_run

TINY = ModelConfig(hidden_dims=(32, 32))
TINY_ARGS = [
    "--train", "actor.hidden_dims=(32, 32)", "--train", "critic.hidden_dims=(32, 32)",
    "--train", "dreamer.hidden=(32, 32)", "--train", "dreamer.encoder_hidden=(32, 32)",
]  # fmt: skip


def tiny_cfg(steps: int = 6, **dreamer) -> TrainConfig:
    dreamer = DreamerConfig(**{"hidden": (32, 32), "encoder_hidden": (32, 32), "horizon": 2, **dreamer})
    return TrainConfig(num_steps_per_env=steps, save_interval=1, actor=TINY, critic=TINY, dreamer=dreamer)


def module_states(alg) -> dict[str, torch.Tensor]:
    """Every parameter, buffer and optimizer tensor of a DreamerPPO, flattened by name."""
    out = {}

    def add(prefix, obj):
        if isinstance(obj, torch.Tensor):
            out[prefix] = obj
        elif isinstance(obj, dict):
            for k, v in obj.items():
                add(f"{prefix}.{k}", v)
        elif isinstance(obj, list | tuple):
            for i, v in enumerate(obj):
                add(f"{prefix}.{i}", v)

    for name, module in (
        ("actor", alg.actor), ("critic", alg.critic), ("encoder", alg.encoder),
        ("dreamer", alg.dreamer), ("extra", alg.extra_dynamics),
    ):  # fmt: skip
        add(name, module.state_dict())
    add("ppo_opt", alg.optimizer.state_dict()["state"])
    for k, opt in {**alg.dreamer_trainer.optimizers, **alg.extra_optimizers}.items():
        add(f"opt_{k}", opt.state_dict()["state"])
    return out


def assert_same_states(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    diff = [k for k in a if not torch.equal(a[k], b[k])]
    assert not diff, f"{len(diff)} of {len(a)} tensors differ, e.g. {diff[:5]}"


@pytest.mark.parametrize("variant", VARIANT_NAMES)
def test_train_cli_runs_every_variant(variant, tmp_path):
    args = ["--device", "cpu", "--num-envs", "8", "--max-iterations", "2", "--num-steps-per-env", "6"]
    args += ["--dynamics", variant, "--log-dir", str(tmp_path), "--no-progress", "--no-export", *TINY_ARGS]
    assert train_main(args) == 0
    (run,) = tmp_path.iterdir()
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["train"]["dreamer"]["dynamics"] == variant and (run / "train.log").is_file()
    ckpt = load_checkpoint_file(run / "model_1.pt")
    assert {"encoder_state_dict", "dreamer_state_dict", "dreamer_optimizer_state_dict"} <= set(ckpt)
    assert "sim" in ckpt["infos"]["env_state"]
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    want = {f"Loss/dynamics_{variant}", "Loss/encoder", "Loss/dreamer_policy", "Loss/dreamer_reward"}
    want |= {"Loss/dreamer_value", "Loss/surrogate", "Perf/dreamer_time", "Perf/ppo_time", "Perf/env_steps_per_s"}
    assert want <= tags, want - tags


def test_actor_sees_proprioception_z_hat_and_the_dream(env4):
    runner = make_runner(env4, tiny_cfg(horizon=3))
    obs = runner.env.get_observations()
    assert obs["z_hat"].shape == (4, 36) and obs["dream"].shape == (4, 3 * 36)
    assert runner.cfg["obs_groups"]["actor"] == ["policy", "z_hat", "dream"]
    assert runner.cfg["obs_groups"]["critic"] == ["critic"]
    first = runner.alg.actor.mlp[0]
    assert first.in_features == 45 + 36 + 3 * 36
    assert float(obs["dream"].abs().sum()) > 0, "the attached Dreamer's dream is zero"


def test_dreamer_and_encoder_losses_fall_on_a_fixed_batch(env4):
    torch.manual_seed(0)
    runner = make_runner(env4, tiny_cfg(also_train=("onn", "delan")))
    runner.learn(1, progress=False)
    alg = runner.alg
    batch = alg.rollout_batch()
    first = alg.update_dreamer(batch)
    for _ in range(60):
        last = alg.update_dreamer(batch)
    assert set(first) == {"encoder", "dreamer_policy", "dreamer_reward", "dreamer_value"} | {
        "dynamics_ours", "dynamics_onn", "dynamics_delan"
    }  # fmt: skip
    for key in first:
        assert last[key] < 0.6 * first[key], (key, first[key], last[key])


def test_no_transition_across_a_reset_reaches_the_dynamics_loss(env4, monkeypatch):
    runner = make_runner(env4, tiny_cfg(steps=6))
    seen = []
    step = env4.step

    def spy(actions):
        obs, rewards, dones, extras = step(actions)
        seen.append((extras["terminal_state"].clone(), obs["state"].clone(), dones.clone()))
        return obs, rewards, dones, extras

    monkeypatch.setattr(env4, "step", spy)
    env4.episode_length_buf = torch.full_like(env4.episode_length_buf, env4.max_episode_length - 3)
    runner.learn(1, progress=False)
    alg = runner.alg
    batch = alg.rollout_batch()
    z_world = alg.storage.observations["state"]
    done = torch.stack([d for _, _, d in seen])
    assert int(done.sum()) == 4, "every env should time out once in the rollout"
    terminal = torch.stack([t for t, _, _ in seen])
    reset_state = torch.stack([s for _, s, _ in seen])
    z_next = batch["z_next"].reshape(6, 4, 36)
    torch.testing.assert_close(z_next, to_heading_frame(terminal, z_world), rtol=0, atol=1e-6)
    crossing = to_heading_frame(reset_state, z_world)[done]
    assert (z_next[done] - crossing).abs().amax(-1).min() > 1e-3, "a reset state entered as z_next"
    # a transition whose next state is not finite is masked out of the dynamics loss
    alg.transitions.valid[2, 1] = False
    alg.transitions.z_next[2, 1] = 1e6
    batch = alg.rollout_batch()
    bad = 2 * 4 + 1
    assert batch["dones"][bad] == 1 and float(batch["dones"].sum()) == 1
    keep = torch.ones(24, dtype=torch.bool)
    keep[bad] = False
    dyn = alg.dreamer.dynamics
    with torch.no_grad():
        torch.testing.assert_close(dyn.loss(batch), dyn.loss({k: v[keep] for k, v in batch.items()}))


def test_rollout_loss_trains_the_forward_variants_on_reset_free_windows(env4, monkeypatch):
    """``dreamer.rollout_horizon`` = 3: the forward-trained variants (``ours``, ``onn``) get the 3-step
    rollout loss on the rollout's windows, none across a reset; ``lnn_inverse`` keeps its one-step loss."""
    import pepc_warp.training.dreamer_ppo as dreamer_ppo

    runner = make_runner(env4, tiny_cfg(steps=6, rollout_horizon=3, rollout_ramp=0, also_train=("onn", "lnn_inverse")))
    env4.episode_length_buf = torch.full_like(env4.episode_length_buf, env4.max_episode_length - 3)
    runner.learn(1, progress=False)  # every env times out at step 2 of the 6
    alg = runner.alg
    assert int(alg.transitions.resets.sum()) == 4 and bool(alg.transitions.resets[2].all())
    z0, us, truth = alg.rollout_windows(3)
    assert z0.shape[0] == 4, "only the windows starting at step 3 miss the reset"  # 16 if resets were ignored
    world = alg.storage.observations["state"][3]
    torch.testing.assert_close(z0, to_heading_frame(world, world))
    torch.testing.assert_close(truth[:, 2], to_heading_frame(alg.transitions.z_next[5], world))
    calls, original = [], dreamer_ppo.rollout_loss

    def spy(model, *window):
        calls.append(model.name)
        return original(model, *window)

    monkeypatch.setattr(dreamer_ppo, "rollout_loss", spy)
    losses = alg.update_dreamer(alg.rollout_batch())
    minis = alg.dreamer_cfg.num_mini_batches
    assert sorted(calls) == sorted(["ours", "onn"] * minis)
    assert all(math.isfinite(v) for v in losses.values()) and "dynamics_lnn_inverse" in losses
    with pytest.raises(ValueError, match="rollout_horizon=7 exceeds the rollout's 6 steps"):
        make_runner(env4, tiny_cfg(steps=6, rollout_horizon=7))
    with pytest.raises(ValueError, match="rollout_horizon must be >= 1"):
        DreamerConfig(rollout_horizon=0)
    with pytest.raises(ValueError, match="rollout_ramp must be >= 0"):
        DreamerConfig(rollout_ramp=-1)
    # with a ramp the first update is one-step, and the count survives a checkpoint
    calls.clear()
    ramped = make_runner(env4, tiny_cfg(steps=6, rollout_horizon=3, rollout_ramp=4, also_train=("onn",)))
    ramped.learn(1, progress=False)
    assert calls == [] and ramped.alg.dreamer_updates == 1
    restored = make_runner(env4, tiny_cfg(steps=6, rollout_horizon=3, rollout_ramp=4, also_train=("onn",)))
    restored.alg.load(ramped.alg.save(), None, True)
    assert restored.alg.dreamer_updates == 1


def test_checkpoint_round_trip_restores_every_module_and_optimizer(env4, tmp_path):
    cfg = tiny_cfg(also_train=("onn",))
    runner = make_runner(env4, cfg, log_dir=str(tmp_path))
    runner.learn(1, progress=False)
    ckpt = tmp_path / "model_0.pt"
    again = make_runner(env4, cfg)
    assert any(
        not torch.equal(a, b)
        for a, b in zip(module_states(again.alg).values(), module_states(runner.alg).values(), strict=False)
    )
    again.load(str(ckpt))
    assert_same_states(module_states(again.alg), module_states(runner.alg))
    assert again.alg.normalization_fitted and again.current_learning_iteration == 1
    other = make_runner(env4, tiny_cfg(also_train=("delan",)))
    with pytest.raises(ValueError, match="trained dynamics"):
        other.load(str(ckpt))
    plain = make_runner(
        env4,
        TrainConfig(num_steps_per_env=6, actor=TINY, critic=TINY, dreamer=DreamerConfig(enabled=False)),
        log_dir=str(tmp_path / "plain"),
    )
    plain.learn(1, progress=False)
    with pytest.raises(ValueError, match="not written by a Dreamer run"):
        again.load(str(tmp_path / "plain" / "model_0.pt"))


def test_resume_ends_with_the_states_of_the_uninterrupted_run(tmp_path):
    env_cfg = Go1EnvConfig(num_envs=4, device="cpu", seed=5)
    cfg = tiny_cfg(steps=5, also_train=("onn",))
    torch.manual_seed(0)
    whole = make_runner(Go1Env(env_cfg), cfg)
    whole.learn(4, init_at_random_ep_len=True, progress=False)
    torch.manual_seed(0)
    first = make_runner(Go1Env(env_cfg), cfg, log_dir=str(tmp_path))
    first.learn(2, init_at_random_ep_len=True, progress=False)
    second = make_runner(Go1Env(env_cfg), cfg)
    second.load(str(tmp_path / "model_1.pt"))
    assert second.current_learning_iteration == 2
    second.learn(2, progress=False)
    assert_same_states(module_states(second.alg), module_states(whole.alg))


def test_onnx_exports_match_torch(env4, tmp_path):
    runner = make_runner(env4, tiny_cfg(also_train=("delan", "lnn_inverse")))
    runner.learn(1, progress=False)
    manifest = export_run(runner.alg, tmp_path)
    written = {k for k, m in manifest.items() if m["file"]}
    assert {"actor", "encoder", "dreamer_policy", "dreamer_reward", "dreamer_value"} <= written
    assert {
        "dynamics_ours_step",
        "dynamics_ours_inverse",
        "dynamics_delan_step",
        "dynamics_lnn_inverse_inverse",
    } <= written
    assert set(manifest) - written == {"dynamics_lnn_inverse_step"}, "only the full-M Cholesky solve is not exportable"
    assert "cholesky" in manifest["dynamics_lnn_inverse_step"]["skipped"]
    for name in written:
        assert (tmp_path / manifest[name]["file"]).is_file()
        assert manifest[name]["max_rel_error"] < 1e-4, (name, manifest[name])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--num-envs", "0"], "must be >= 1"),
        (["--max-iterations", "-3"], "must be >= 1"),
        (["--dynamics", "lagrange"], "invalid choice"),
        (["--also-train", "ours"], "repeats a variant"),
        (["--resume", "missing/model_3.pt"], "does not exist"),
    ],
)
def test_train_cli_rejects_bad_input(args, message, capsys):
    with pytest.raises(SystemExit) as exc:
        train_main(args)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_train_cli_rejects_a_corrupt_resume_file_and_leaves_no_empty_run(tmp_path, capsys):
    bad = tmp_path / "model_3.pt"
    bad.write_bytes(b"\x00not a checkpoint")
    with pytest.raises(SystemExit):
        train_main(["--resume", str(bad)])
    assert "corrupt" in capsys.readouterr().err
    logs = tmp_path / "logs"
    args = ["--device", "cpu", "--num-envs", "2", "--log-dir", str(logs), "--no-progress"]
    args += ["--env", "actuator.kind=net", "--env", f"actuator.net_checkpoint={tmp_path / 'missing_net.pt'}"]
    with pytest.raises(Exception):  # noqa: B017 - the env's own error for the missing actuator network
        train_main(args)
    assert not logs.exists() or not any(logs.iterdir()), "a failed start left a run folder"
