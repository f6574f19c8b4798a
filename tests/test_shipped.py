"""training.shipped (float32 files + card, one loader) and scripts/ship_checkpoint.py, on a tiny Dreamer run."""

import hashlib
import json
import math
import shutil

import pytest
import torch
from tensordict import TensorDict

from pepc_warp.robots import go1
from pepc_warp.training import DreamerConfig, TrainConfig, load_checkpoint_file, make_runner, train_config_from_saved
from pepc_warp.training.shipped import SHIPPED_DIR, TrainedGo1, load_trained, ship_checkpoint

from _scripts import load

SHIPPED_FILES = {"policy.pt", "encoder.pt", "dreamer.pt", "dynamics_onn.pt"}


@pytest.fixture(scope="module")
def shipped(tiny_run, tmp_path_factory):
    """``(folder, card)``: the tiny run's model_1.pt shipped (an extra card field; ``files`` cannot be overridden)."""
    out = tmp_path_factory.mktemp("shipped")
    card = ship_checkpoint(tiny_run / "model_1.pt", out, {"device": "test-cpu", "files": "overridden?"})
    return out, card


def random_obs(dims: dict, n: int = 7, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict({k: torch.randn(n, d, generator=g) for k, d in dims.items()}, batch_size=[n])


def copy_shipped(shipped, dst, hashes=True):
    """A copy of the shipped folder; ``hashes=False`` drops the files' SHA-256 from its card."""
    shutil.copytree(shipped[0], dst)
    if not hashes:
        card = json.loads((dst / "card.json").read_text())
        card["files"] = {k: {"bytes": v["bytes"]} for k, v in card["files"].items()}
        (dst / "card.json").write_text(json.dumps(card))
    return dst


def test_card_records_the_run_and_each_file(tiny_run, shipped):
    out, card = shipped
    ckpt = load_checkpoint_file(tiny_run / "model_1.pt")
    assert card == json.loads((out / "card.json").read_text())
    assert card["iterations"] == 2 and ckpt["iter"] == 1
    assert card["env_steps"] == 2 * 4 * 4 and card["num_envs"] == 4 and card["terrain"] == "flat"
    assert card["variants"] == ["ours", "onn"]
    assert card["obs_dims"] == ckpt["infos"]["obs_dims"]
    horizon = json.loads((tiny_run / "config.json").read_text())["train"]["dreamer"]["horizon"]
    assert card["obs_dims"]["policy"] == 45 and card["obs_dims"]["z_hat"] == go1.NZ
    assert card["obs_dims"]["dream"] == horizon * go1.NZ and card["obs_dims"]["history"] % 45 == 0
    assert card["source_checkpoint"] == "model_1.pt" and card["device"] == "test-cpu"
    assert set(card["files"]) == SHIPPED_FILES
    for name, entry in card["files"].items():
        blob = (out / name).read_bytes()
        assert entry["bytes"] == len(blob) and entry["sha256"] == hashlib.sha256(blob).hexdigest(), name
    assert json.loads((out / "config.json").read_text()) == json.loads((tiny_run / "config.json").read_text())
    shipped_bytes = sum(e["bytes"] for e in card["files"].values())
    assert shipped_bytes < (tiny_run / "model_1.pt").stat().st_size, "shipped files carry no optimizer state"


def test_shipped_files_are_float32_state_dicts(shipped):
    out, _ = shipped
    policy = torch.load(out / "policy.pt", weights_only=True)
    assert set(policy) == {"actor_state_dict", "critic_state_dict"}
    tensors = [*policy["actor_state_dict"].values(), *policy["critic_state_dict"].values()]
    for name in SHIPPED_FILES - {"policy.pt"}:
        state = torch.load(out / name, weights_only=True)
        assert state and all(isinstance(v, torch.Tensor) for v in state.values()), name
        tensors += list(state.values())
    floats = [t for t in tensors if t.is_floating_point()]
    assert len(floats) > 20 and all(t.dtype == torch.float32 and t.device.type == "cpu" for t in floats)


def test_float64_weights_ship_as_float32(tiny_run, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(tiny_run / "config.json", run)
    data = load_checkpoint_file(tiny_run / "model_1.pt")
    original = {k: v.clone() for k, v in data["actor_state_dict"].items()}
    data["actor_state_dict"] = {k: v.double() if v.is_floating_point() else v for k, v in original.items()}
    torch.save(data, run / "model_1.pt")
    ship_checkpoint(run / "model_1.pt", tmp_path / "out")
    actor = torch.load(tmp_path / "out" / "policy.pt", weights_only=True)["actor_state_dict"]
    assert actor.keys() == original.keys()
    for k, v in original.items():
        assert actor[k].dtype == v.dtype and torch.equal(actor[k], v), k


def test_shipped_and_checkpoint_load_the_same_trained_modules(tiny_run, shipped, env4):
    out, card = shipped
    a, b = load_trained(out), load_trained(tiny_run / "model_1.pt")
    assert isinstance(a, TrainedGo1) and a.variants == b.variants == ("ours", "onn")
    assert a.card["iterations"] == b.card["iterations"] == 2 and b.card["obs_dims"] == card["obs_dims"]
    assert a.env_cfg == b.env_cfg and a.env_cfg.num_envs == 4 and a.train_cfg.dreamer.also_train == ("onn",)
    for m in (a.actor, a.critic, a.encoder, a.dreamer, *a.dynamics.values()):
        assert not m.training
    assert a.dynamics["ours"] is a.dreamer.dynamics
    # the weights are the checkpoint's, not a fresh initialisation
    ckpt = load_checkpoint_file(tiny_run / "model_1.pt")
    for module, key in ((a.actor, "actor_state_dict"), (a.encoder, "encoder_state_dict")):
        own = module.state_dict()
        assert all(torch.equal(own[k], v) for k, v in ckpt[key].items()), key
    # the training runner's own loader as the reference for every output
    saved = json.loads((tiny_run / "config.json").read_text())
    runner = make_runner(env4, train_config_from_saved(saved["train"]))
    runner.load(str(tiny_run / "model_1.pt"), load_env_state=False)
    ref = runner.alg
    obs = random_obs(card["obs_dims"])
    z = torch.randn(7, go1.NZ, generator=torch.Generator().manual_seed(1)) * 0.3
    u = torch.randn(7, go1.NU, generator=torch.Generator().manual_seed(2)) * 5.0
    with torch.no_grad():
        want_action = ref.actor(obs)
        assert want_action.shape == (7, go1.NU) and bool(torch.isfinite(want_action).all())
        for trained in (a, b):
            assert torch.equal(trained.actor(obs), want_action)
            assert torch.equal(trained.critic(obs), ref.critic(obs))
            assert torch.equal(trained.encoder(obs["history"]), ref.encoder(obs["history"]))
            assert torch.equal(trained.dreamer.dream(z, 3).states, ref.dreamer.dream(z, 3).states)
            assert torch.equal(trained.dynamics["ours"].step(z, u), ref.dreamer.dynamics.step(z, u))
            assert torch.equal(trained.dynamics["onn"].step(z, u), ref.extra_dynamics["onn"].step(z, u))
    assert not torch.equal(a.dynamics["ours"].step(z, u), a.dynamics["onn"].step(z, u))


def test_checkpoints_without_obs_dims_get_them_from_the_weights(tiny_run, shipped, tmp_path):
    """Checkpoints written before ``obs_dims`` were stored: the widths follow from the first layers."""
    run = tmp_path / "old_run"
    run.mkdir()
    shutil.copy(tiny_run / "config.json", run)
    data = load_checkpoint_file(tiny_run / "model_1.pt")
    del data["infos"]["obs_dims"]
    torch.save(data, run / "model_1.pt")
    want = shipped[1]["obs_dims"]
    old = load_trained(run / "model_1.pt")
    got = old.card["obs_dims"]
    assert {k: want[k] for k in got} == got and {"policy", "critic", "history", "z_hat", "dream"} <= set(got)
    card = ship_checkpoint(run / "model_1.pt", tmp_path / "out")
    assert card["obs_dims"] == got
    obs = random_obs(want)
    with torch.no_grad():
        assert torch.equal(load_trained(tmp_path / "out").actor(obs), load_trained(shipped[0]).actor(obs))


def test_plain_ppo_ships_only_the_policy(env4, tmp_path):
    from pepc_warp.config import to_dict

    cfg = TrainConfig(num_steps_per_env=4, dreamer=DreamerConfig(enabled=False))
    runner = make_runner(env4, cfg)
    runner.alg.actor.mlp[0].bias.data.uniform_(-1, 1)  # distinguishable from a fresh initialisation
    run = tmp_path / "run"
    run.mkdir()
    runner.save(str(run / "model_0.pt"))
    (run / "config.json").write_text(json.dumps({"env": to_dict(env4.cfg), "train": to_dict(cfg)}))
    card = ship_checkpoint(run / "model_0.pt", tmp_path / "out")
    assert card["variants"] == [] and set(card["files"]) == {"policy.pt"} and card["iterations"] == 1
    trained = load_trained(tmp_path / "out")
    assert trained.encoder is None and trained.dreamer is None and trained.dynamics == {}
    obs = env4.get_observations()
    with torch.no_grad():
        assert torch.equal(trained.actor(obs), runner.alg.actor(obs))


def test_bad_shipped_folders_name_the_file(shipped, tmp_path):
    with pytest.raises(FileNotFoundError, match="do not exist"):
        load_trained(tmp_path / "nowhere")
    assert SHIPPED_DIR.name == "go1" and SHIPPED_DIR.parent.name == "checkpoints"
    if not SHIPPED_DIR.exists():
        with pytest.raises(FileNotFoundError, match="do not exist"):
            load_trained()
    missing = copy_shipped(shipped, tmp_path / "missing")
    (missing / "dynamics_onn.pt").unlink()
    with pytest.raises(FileNotFoundError, match="dynamics_onn.pt"):
        load_trained(missing)
    for hashes in (True, False):  # without the card's hashes the file itself must fail to load or fit
        garbage = copy_shipped(shipped, tmp_path / f"garbage_{hashes}", hashes)
        (garbage / "encoder.pt").write_bytes(b"\x00 not a torch file")
        with pytest.raises(ValueError, match="encoder.pt" if hashes else "encoder.pt is corrupt"):
            load_trained(garbage)
        swapped = copy_shipped(shipped, tmp_path / f"swapped_{hashes}", hashes)
        shutil.copy(swapped / "encoder.pt", swapped / "dreamer.pt")
        with pytest.raises(ValueError, match="dreamer.pt" if hashes else "does not match its config.json"):
            load_trained(swapped)
    no_card = copy_shipped(shipped, tmp_path / "no_card")
    (no_card / "card.json").unlink()
    with pytest.raises(FileNotFoundError, match="card.json"):
        load_trained(no_card)
    no_config = copy_shipped(shipped, tmp_path / "no_config")
    (no_config / "config.json").unlink()
    with pytest.raises(FileNotFoundError, match="config.json"):
        load_trained(no_config)


def test_a_flipped_byte_in_a_shipped_file_is_caught(shipped, tmp_path):
    """A zip record's bytes can change without torch.load noticing: the card's SHA-256 must."""
    flipped = copy_shipped(shipped, tmp_path / "flipped")
    state = torch.load(flipped / "policy.pt", weights_only=True)
    weight = state["actor_state_dict"]["mlp.0.weight"]
    blob = bytearray((flipped / "policy.pt").read_bytes())
    at = bytes(blob).find(weight[3].numpy().tobytes())
    assert at > 0
    blob[at + 1] ^= 0x40
    (flipped / "policy.pt").write_bytes(bytes(blob))
    changed = torch.load(flipped / "policy.pt", weights_only=True)["actor_state_dict"]["mlp.0.weight"]
    assert not torch.equal(changed, weight), "the flipped byte should land in the weights"
    with pytest.raises(ValueError, match="policy.pt"):
        load_trained(flipped)


def test_ship_checkpoint_script_fills_the_card_from_tensorboard(tiny_run, tmp_path, capsys):
    script = load("scripts/ship_checkpoint.py")
    out = tmp_path / "out"
    assert script.main([str(tiny_run), "--out", str(out), "--card", "device=cpu", "--card", "notes=a=b"]) == 0
    card = json.loads((out / "card.json").read_text())
    assert card["source_checkpoint"] == "model_1.pt", "a run folder ships its newest checkpoint"
    assert card["device"] == "cpu" and card["notes"] == "a=b"
    assert card["iterations"] == 2 and set(card["files"]) == SHIPPED_FILES
    wall, median = card["train_wall_time_s"], card["seconds_per_iteration_median"]
    assert math.isfinite(wall) and 0 < median and median <= wall + 0.1
    assert {"dynamics_ours", "dynamics_onn", "encoder", "surrogate"} <= set(card["final_losses"])
    assert all(math.isfinite(v) for v in card["final_losses"].values())
    assert "shipped" in capsys.readouterr().out
    one = tmp_path / "one"
    assert script.main([str(tiny_run / "model_0.pt"), "--out", str(one)]) == 0
    assert json.loads((one / "card.json").read_text())["iterations"] == 1
    with pytest.raises(SystemExit, match="KEY=VALUE"):
        script.main([str(tiny_run), "--out", str(tmp_path / "bad"), "--card", "novalue"])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SystemExit, match="no model_"):
        script.main([str(empty), "--out", str(tmp_path / "none")])


def test_card_losses_are_medians_that_one_exploded_batch_does_not_set(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    script = load("scripts/ship_checkpoint.py")
    losses = [0.1] * 8 + [2.7e6, 0.09]  # one batch with an exploded sim state among the last 10
    with SummaryWriter(str(tmp_path)) as w:
        for it, v in enumerate(losses):
            w.add_scalar("Loss/dynamics_ours", v, it)
            w.add_scalar("Perf/iteration_time", 1.0 + it, it)
    summary = script.run_summary(tmp_path)
    assert summary["final_losses"]["dynamics_ours"] == pytest.approx(0.1)
    assert summary["train_wall_time_s"] == pytest.approx(sum(1.0 + it for it in range(10)))


def test_init_from_starts_a_new_run_from_the_shipped_weights(tiny_run, shipped, tmp_path):
    """``train.py --init-from``: a new run (iteration 0, own folder, fresh optimizers) whose modules
    start as the source's, with this command's overrides applied to the source's config."""
    from pepc_warp.cli.train import main as train_main

    out, card = shipped
    logs = tmp_path / "logs"
    args = ["--init-from", str(out), "--device", "cpu", "--num-envs", "3", "--max-iterations", "1"]
    args += ["--log-dir", str(logs), "--no-progress", "--no-export", "--env", "terrain_max_init_level=2"]
    assert train_main(args) == 0
    (run,) = logs.iterdir()
    config = json.loads((run / "config.json").read_text())
    source = json.loads((out / "config.json").read_text())
    want = {"path": str(out), "source_iterations": card["iterations"], "source_env_steps": card["env_steps"]}
    assert config["init_from"] == want
    assert config["env"]["num_envs"] == 3 and config["env"]["terrain_max_init_level"] == 2
    assert config["train"]["dreamer"] == source["train"]["dreamer"]
    assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_0.pt"]
    ckpt = load_checkpoint_file(run / "model_0.pt")
    assert ckpt["iter"] == 0
    # the runner's own loader, before any update: every module is the source's, no optimizer state
    src = load_trained(out)
    from pepc_warp.config import from_dict
    from pepc_warp.envs import Go1Env, Go1EnvConfig
    from pepc_warp.training.shipped import config_of

    env = Go1Env(from_dict(Go1EnvConfig, {**config_of(out)["env"], "num_envs": 2, "device": "cpu"}))
    runner = make_runner(env, train_config_from_saved(source["train"]))
    fresh = {k: v.clone() for k, v in runner.alg.encoder.state_dict().items()}
    info = runner.init_from(out)
    assert info == config["init_from"] and runner.current_learning_iteration == 0
    assert not runner.alg.optimizer.state_dict()["state"], "the PPO optimizer starts fresh"
    for mine, theirs in (
        (runner.alg.actor, src.actor),
        (runner.alg.critic, src.critic),
        (runner.alg.encoder, src.encoder),
        (runner.alg.dreamer, src.dreamer),
        (runner.alg.extra_dynamics["onn"], src.dynamics["onn"]),
    ):
        own = mine.state_dict()
        assert all(torch.equal(own[k].cpu(), v) for k, v in theirs.state_dict().items())
    assert any(not torch.equal(fresh[k], v) for k, v in runner.alg.encoder.state_dict().items())
    # one update moved the weights away from the source's
    trained = load_trained(run / "model_0.pt")
    assert any(not torch.equal(p, q) for p, q in zip(trained.actor.parameters(), src.actor.parameters(), strict=True))
    # shipped again, the card says where the run started
    assert ship_checkpoint(run / "model_0.pt", tmp_path / "reshipped")["init_from"] == want


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--preset", "paper"], "drop --preset"),
        (["--dynamics", "delan", "--no-dreamer"], "drop --dynamics --no-dreamer"),
        (["--resume", "RUN"], "name only one"),
    ],
)
def test_init_from_rejects_settings_of_the_modules(tiny_run, shipped, extra, message, capsys):
    from pepc_warp.cli.train import main as train_main

    extra = [str(tiny_run / "model_1.pt") if a == "RUN" else a for a in extra]
    with pytest.raises(SystemExit) as exc:
        train_main(["--init-from", str(shipped[0]), *extra])
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_init_from_names_a_folder_that_is_not_shipped(tmp_path, capsys):
    from pepc_warp.cli.train import main as train_main

    with pytest.raises(SystemExit) as exc:
        train_main(["--init-from", str(tmp_path)])
    assert exc.value.code == 2 and "without card.json and config.json" in capsys.readouterr().err
