"""The training benchmark times plain PPO and PPO + Dreamer end to end on the CPU and writes their ratio."""

from __future__ import annotations

import csv
import math

from _scripts import load

SCRIPT = "benchmarks/bench_training.py"


def test_tiny_run_writes_both_rows_with_the_ratio(tmp_path, capsys):
    bench = load(SCRIPT)
    argv = ["--num-envs", "4", "--num-steps-per-env", "8", "--iterations", "2", "--warmup", "1"]
    argv += ["--variants", "none", "onn", "--device", "cpu", "--out", str(tmp_path), "--dream-graph", "both"]
    assert bench.main(argv) == 0
    rows = {r["variant"]: r for r in csv.DictReader(open(tmp_path / "bench_training.csv"))}
    assert set(rows) == {"none", "onn", "onn (eager dream)"}, "plain PPO has no dream to time twice"
    assert float(rows["none"]["vs_plain_ppo"]) == 1.0
    for r in rows.values():
        assert float(r["iteration_s"]) > 0 and float(r["env_steps_per_s"]) > 0
    assert float(rows["onn"]["dreamer_s"]) > 0  # the Dreamer's update is timed on its own
    ratio = float(rows["onn"]["iteration_s"]) / float(rows["none"]["iteration_s"])
    assert math.isclose(float(rows["onn"]["vs_plain_ppo"]), ratio, rel_tol=1e-9)
    assert "| variant |" in capsys.readouterr().out


def test_a_run_where_every_variant_fails_returns_an_error(tmp_path, capsys):
    bench = load(SCRIPT)  # 2 envs x 4 steps cannot fill the paper preset's 25 mini-batches
    argv = ["--num-envs", "2", "--num-steps-per-env", "4", "--iterations", "2", "--warmup", "1"]
    assert bench.main(argv + ["--variants", "none", "--device", "cpu", "--out", str(tmp_path)]) == 1
    assert "no variant ran" in capsys.readouterr().err


def test_iterations_must_exceed_warmup(tmp_path, capsys):
    bench = load(SCRIPT)
    try:
        bench.main(["--iterations", "2", "--warmup", "3", "--out", str(tmp_path)])
    except SystemExit as e:
        assert e.code == 2
    else:
        raise AssertionError("accepted --iterations <= --warmup")
    assert "--iterations must exceed --warmup" in capsys.readouterr().err


def test_distributed_bench_times_one_process_and_refuses_missing_gpus(tmp_path, capsys):
    """The one-process row runs here (on the CPU); rows of several GPUs need that many CUDA devices."""
    import torch

    bench = load("benchmarks/bench_distributed.py")
    tiny = ["--train", "actor.hidden_dims=(32, 32)", "--train", "critic.hidden_dims=(32, 32)",
            "--train", "dreamer.hidden=(32, 32)", "--train", "dreamer.encoder_hidden=(32, 32)"]  # fmt: skip
    argv = ["--gpus", "1", "--device", "cpu", "--num-envs", "4", "--iterations", "3", "--warmup", "1", *tiny]
    assert bench.main([*argv, "--out", str(tmp_path)]) == 0
    (row,) = csv.DictReader(open(tmp_path / "bench_distributed.csv"))
    assert row["gpus"] == "1" and float(row["env_steps_per_s"]) > 0 and float(row["scaling"]) == 1.0
    assert row["modules_identical"] == "True" and "| gpus |" in capsys.readouterr().out
    if torch.cuda.device_count() < 2:
        try:
            bench.main(["--gpus", "1", "2", "--out", str(tmp_path)])
        except SystemExit as e:
            assert e.code == 2 and "needs that many CUDA GPUs" in capsys.readouterr().err
        else:
            raise AssertionError("accepted --gpus 2 without two GPUs")


def test_gpu_session_script_parses_and_names_its_commands():
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_session.sh"
    assert subprocess.run(["bash", "-n", str(script)], capture_output=True).returncode == 0
    r = subprocess.run(["bash", str(script), "nonsense"], capture_output=True, text=True)
    assert r.returncode == 2 and "pack|run" in r.stderr


def test_gpu_ab_script_parses_and_its_only_steps_exist():
    import re
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_ab.sh"
    assert subprocess.run(["bash", "-n", str(script)], capture_output=True).returncode == 0
    r = subprocess.run(["bash", str(script), "nonsense"], capture_output=True, text=True)
    assert r.returncode == 2 and "pack-warp" in r.stderr
    text = script.read_text()
    steps = set(re.findall(r'^\s*step "?([a-z0-9_]+)', text, flags=re.M))
    steps |= {f"{s}_{k}" for s in re.findall(r'step "([a-z_]+)_\$k"', text) for k in (1, 2)}
    example = re.search(r'e\.g\. ONLY="([^"]+)"', text.replace("\n# ", " ")).group(1).split()
    assert example and set(example) <= steps, set(example) - steps
