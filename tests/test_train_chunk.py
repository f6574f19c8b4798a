"""scripts/train_chunk.py: a run carried between machine leases as tar parts; train.py --time-limit."""

import json

import pytest
import torch

from pepc_warp.cli.train import main as train_main
from pepc_warp.training import DreamerConfig, Go1Runner, TrainConfig, load_checkpoint_file, to_rsl_rl_dict

from _scripts import load

SCRIPT = "scripts/train_chunk.py"
TINY_ARGS = [
    "--device", "cpu", "--num-envs", "4", "--num-steps-per-env", "4", "--no-progress",
    "--train", "actor.hidden_dims=(32, 32)", "--train", "critic.hidden_dims=(32, 32)",
    "--train", "dreamer.hidden=(32, 32)", "--train", "dreamer.encoder_hidden=(32, 32)",
]  # fmt: skip


@pytest.fixture(scope="module")
def chunk():
    return load(SCRIPT)


def fake_run(root, name="2026-01-01_00-00-00"):
    """A run folder with checkpoints of iterations 2, 9 and 10 (10 is newest: numeric, not lexical)."""
    run = root / name
    (run / "git").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"train": {"max_iterations": 11}}))
    (run / "train.log").write_text("Learning iteration 10/11\n" * 50)
    (run / "git" / "run.diff").write_text("diff --git a b\n")
    (run / "events.out.tfevents.1.host.0").write_bytes(bytes(range(256)) * 40)
    for it in (2, 9, 10):
        (run / f"model_{it}.pt").write_bytes(torch.randint(0, 256, (30_000,), dtype=torch.uint8).numpy().tobytes())
    return run


def files_of(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_newest_checkpoint_is_by_iteration_number(chunk, tmp_path):
    assert chunk.newest_checkpoint(tmp_path) is None
    run = fake_run(tmp_path)
    (run / "model_final.pt").write_bytes(b"not an iteration")
    assert chunk.newest_checkpoint(run).name == "model_10.pt"
    assert chunk.checkpoint_iteration(run / "model_10.pt") == 10


def test_pack_unpack_round_trip_keeps_only_the_newest_checkpoint(chunk, tmp_path):
    run = fake_run(tmp_path / "logs")
    parts = chunk.pack(run, tmp_path / "out", part_mib=0.02)
    manifest = json.loads((tmp_path / "out" / "run.tar.json").read_text())
    assert manifest["parts"] == [p.name for p in parts]
    assert manifest["bytes"] == sum(p.stat().st_size for p in parts)
    size = int(0.02 * 2**20)
    assert len(parts) >= 3, "the run should span several parts"
    assert [p.name for p in parts] == [f"run.tar.part{i:02d}" for i in range(len(parts))]
    assert all(p.stat().st_size == size for p in parts[:-1]) and 0 < parts[-1].stat().st_size <= size
    back = chunk.unpack(tmp_path / "out", tmp_path / "back")
    assert back == tmp_path / "back" / run.name
    want = {k: v for k, v in files_of(run).items() if k not in ("model_2.pt", "model_9.pt")}
    got = files_of(back)
    assert sorted(got) == sorted(want) and "model_10.pt" in got
    for name, data in want.items():
        assert got[name] == data, f"{name} changed in the round trip"
    assert chunk.newest_checkpoint(back).name == "model_10.pt"


def copy_parts(src, dst, manifest=True):
    dst.mkdir()
    for p in src.iterdir():
        if p.name.startswith("run.tar.part") or (manifest and p.name == "run.tar.json"):
            (dst / p.name).write_bytes(p.read_bytes())
    return dst


def test_unpack_of_missing_or_cut_parts_raises(chunk, tmp_path):
    with pytest.raises(FileNotFoundError, match="no run.tar.part"):
        chunk.unpack(tmp_path, tmp_path / "back")
    run = fake_run(tmp_path / "logs")
    parts = chunk.pack(run, tmp_path / "out", part_mib=0.02)
    assert len(parts) >= 3
    # cut_data leaves a tar that reads without an error (a member's data shifted, the rest dropped),
    # cut_padding one with every file intact: the manifest catches both
    for case in ("first", "middle", "last", "cut_data", "cut_padding"):
        state = copy_parts(tmp_path / "out", tmp_path / case)
        if case.startswith("cut"):
            victim = state / (parts[1] if case == "cut_data" else parts[-1]).name
            victim.write_bytes(victim.read_bytes()[:-700])
        else:
            (state / {"first": parts[0], "middle": parts[1], "last": parts[-1]}[case].name).unlink()
        with pytest.raises(ValueError, match="a part missing or cut"):
            chunk.unpack(state, tmp_path / f"back_{case}")
        assert not (tmp_path / f"back_{case}" / run.name / "model_10.pt").exists(), case


def test_a_lost_last_part_cut_in_a_header_is_not_taken_for_a_shorter_run(chunk, tmp_path):
    """The tar reader ends an archive at a cut header without an error: the manifest must catch it."""
    import tarfile

    run = fake_run(tmp_path / "logs")
    (whole,) = chunk.pack(run, tmp_path / "whole", part_mib=1.0)
    with tarfile.open(whole) as tar:
        offset = tar.getmember(f"{run.name}/train.log").offset  # the last member's header
    parts = chunk.pack(run, tmp_path / "out", part_mib=(offset + 100) / 2**20)
    assert len(parts) == 2
    parts[-1].unlink()
    with pytest.raises(ValueError, match="a part missing or cut"):
        chunk.unpack(tmp_path / "out", tmp_path / "back")


def test_more_than_a_hundred_parts_join_in_order(chunk, tmp_path):
    run = fake_run(tmp_path / "logs")
    parts = chunk.pack(run, tmp_path / "out", part_mib=300 / 2**20)
    assert len(parts) > 100 and parts[100].name == "run.tar.part100"
    want = files_of(run)
    for state in (tmp_path / "out", copy_parts(tmp_path / "out", tmp_path / "bare", manifest=False)):
        got = files_of(chunk.unpack(state, tmp_path / f"back_{state.name}"))
        assert all(got[k] == want[k] for k in got) and "model_10.pt" in got


def test_pack_replaces_the_parts_of_an_earlier_pack(chunk, tmp_path):
    run = fake_run(tmp_path / "logs")
    many = chunk.pack(run, tmp_path / "out", part_mib=0.005)
    few = chunk.pack(run, tmp_path / "out", part_mib=0.05)
    assert len(many) > len(few)
    assert sorted(p.name for p in (tmp_path / "out").glob("run.tar.part*")) == [p.name for p in few]
    back = chunk.unpack(tmp_path / "out", tmp_path / "back")
    assert (back / "model_10.pt").read_bytes() == (run / "model_10.pt").read_bytes()


def test_chunk_cli_rejects_bad_limits(chunk, capsys):
    for bad in (["--time-limit", "0"], ["--iterations", "0"], ["--part-mib", "0"]):
        args = {"--time-limit": "10", "--iterations": "3", **dict(zip(bad[::2], bad[1::2], strict=True))}
        argv = ["run", "--out", "x", *[s for kv in args.items() for s in kv]]
        with pytest.raises(SystemExit) as exc:
            chunk.parse_args(argv)
        assert exc.value.code == 2
        assert "must be > 0" in capsys.readouterr().err


@pytest.mark.parametrize(("value", "message"), [("0", "must be > 0"), ("-1", "must be > 0"), ("abc", "expected")])
def test_train_cli_rejects_bad_time_limits(value, message, capsys):
    with pytest.raises(SystemExit) as exc:
        train_main(["--time-limit", value])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_runner_time_limit_stops_after_one_iteration_and_saves(env4, tmp_path):
    cfg = TrainConfig(num_steps_per_env=4, save_interval=1000, dreamer=DreamerConfig(enabled=False))
    rsl = to_rsl_rl_dict(cfg)
    rsl["actor"]["hidden_dims"] = rsl["critic"]["hidden_dims"] = [32, 32]
    runner = Go1Runner(env4, rsl, log_dir=str(tmp_path / "short"), device="cpu")
    runner.learn(50, progress=False, time_limit=1e-3)  # the first iteration always runs, then the limit stops it
    assert runner.out_of_time and not runner.interrupted
    assert runner.current_learning_iteration == 0
    saved = sorted(p.name for p in (tmp_path / "short").glob("model_*.pt"))
    assert saved == ["model_0.pt"]
    infos = load_checkpoint_file(tmp_path / "short" / "model_0.pt")["infos"]
    assert infos["obs_dims"] == {k: int(v.shape[-1]) for k, v in env4.get_observations().items()}
    assert infos["obs_dims"]["policy"] == 45
    runner = Go1Runner(env4, rsl, log_dir=str(tmp_path / "long"), device="cpu")
    runner.learn(2, progress=False, time_limit=1e6)
    assert not runner.out_of_time and runner.current_learning_iteration == 1
    assert (tmp_path / "long" / "model_1.pt").is_file()


def test_train_cli_time_limit_saves_and_skips_the_export(tmp_path, capsys):
    args = [*TINY_ARGS, "--no-dreamer", "--max-iterations", "30", "--time-limit", "0.001", "--log-dir", str(tmp_path)]
    assert train_main(args) == 0
    (run,) = tmp_path.iterdir()
    assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_0.pt"]
    assert not (run / "onnx").exists(), "a run stopped by its time limit is not finished: no export"
    out = capsys.readouterr().out
    assert "time limit of 0.001 s reached" in out and f"--resume {run / 'model_0.pt'}" in out


def scalar_steps(run_dir, tag="Perf/iteration_time"):
    """The iterations logged under ``tag`` by each TensorBoard events file of ``run_dir``."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    steps = []
    for events in sorted(run_dir.glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
        acc.Reload()
        steps.append(sorted(e.step for e in acc.Scalars(tag)))
    return steps


def test_a_run_in_chunks_resumes_and_reaches_the_target(chunk, tmp_path):
    empty, work = tmp_path / "empty", tmp_path / "work"
    empty.mkdir()
    first, second, third = tmp_path / "c1", tmp_path / "c2", tmp_path / "c3"
    common = ["--iterations", "3", "--work", str(work), "--part-mib", "0.05"]
    # chunk 1: a new run that its (tiny) time limit stops after one iteration
    argv = ["run", "--state", str(empty), "--out", str(first), "--time-limit", "0.001", *common, "--", *TINY_ARGS]
    assert chunk.main(argv) == 0
    s1 = json.loads((first / "chunk.json").read_text())
    assert s1["iterations_done"] == 1 and s1["iterations_target"] == 3 and s1["chunk_seconds"] > 0
    assert s1["parts"] == sorted(p.name for p in first.glob("run.tar.part*")) and len(s1["parts"]) > 1
    saved = load_checkpoint_file(next(chunk.unpack(first, tmp_path / "peek").glob("model_*.pt")))
    assert "sim" not in saved["infos"]["env_state"], "a chunked run keeps the simulation state out (carry size)"
    assert saved["infos"]["env_state"]["common_step_counter"] > 0, "the rest of the env state is kept"
    # chunk 2: resumes from chunk 1's checkpoint and trains the remaining two iterations
    argv = ["run", "--state", str(first), "--out", str(second), "--time-limit", "600", *common, "--", *TINY_ARGS]
    assert chunk.main(argv) == 0
    s2 = json.loads((second / "chunk.json").read_text())
    assert s2["run"] == s1["run"] and s2["iterations_done"] == 3
    run = chunk.unpack(second, tmp_path / "final")
    assert run.name == s1["run"]
    assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_2.pt"], "only the newest checkpoint is carried"
    assert load_checkpoint_file(run / "model_2.pt")["iter"] == 2
    assert scalar_steps(run) == [[0], [1, 2]], "each chunk's TensorBoard events, the second continuing the first"
    assert json.loads((run / "config.json").read_text())["env"]["num_envs"] == 4
    # chunk 3: the target is reached, nothing is trained, the run is passed on unchanged
    argv = ["run", "--state", str(second), "--out", str(third), "--time-limit", "600", *common]
    assert chunk.main(argv) == 0
    s3 = json.loads((third / "chunk.json").read_text())
    assert s3["iterations_done"] == 3 and s3["chunk_seconds"] == 0.0
    assert files_of(chunk.unpack(third, tmp_path / "again")) == files_of(run)
    assert chunk.main(["unpack", "--state", str(third), "--to", str(tmp_path / "cli")]) == 0
    assert (tmp_path / "cli" / run.name / "model_2.pt").is_file()


def test_a_chunked_run_keeps_the_sim_state_when_asked(chunk, tmp_path):
    out, work = tmp_path / "c1", tmp_path / "work"
    sim_on = [*TINY_ARGS, "--no-dreamer", "--train", "checkpoint_sim_state=True"]
    argv = ["run", "--out", str(out), "--time-limit", "0.001", "--iterations", "2", "--work", str(work), "--", *sim_on]
    assert chunk.main(argv) == 0
    saved = load_checkpoint_file(next(chunk.unpack(out, tmp_path / "back").glob("model_*.pt")))
    sim = saved["infos"]["env_state"]["sim"]
    assert sim["obs.policy"].shape[0] == 4 and any(k.startswith("state_0.") for k in sim)
