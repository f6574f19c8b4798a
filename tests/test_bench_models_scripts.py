"""The evaluation and benchmark scripts run end to end on tiny inputs and fail clearly on bad ones."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pepc_warp.models.systems import PolarArm, simulate_episodes

ROOT = Path(__file__).resolve().parents[1]


def run(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args], capture_output=True, text=True, timeout=300
    )


@pytest.mark.parametrize(
    "script",
    [
        "eval_dynamics.py",
        "bench_models.py",
        "root_block_study.py",
        "dreamer_command_study.py",
        "mass_prior_study.py",
        "integration_study.py",
        "mass_structure_study.py",
        "multistep_study.py",
    ],
)
def test_help(script):
    r = run(script, "--help")
    assert r.returncode == 0 and "usage" in r.stdout


def test_root_block_study_rejects_too_few_robots():
    r = run("root_block_study.py", "--num-envs", "2")
    assert r.returncode == 2 and "--num-envs >= 4" in r.stderr


def test_mass_prior_study_writes_every_row(tmp_path):
    out = tmp_path / "rows.csv"
    r = run("mass_prior_study.py", "--out", str(out), "--episodes", "4", "--episode-steps", "12", "--hidden", "8",
            "--train-steps", "3", "--horizon", "4")  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = out.read_text().splitlines()
    assert len(rows) == 1 + 8 and rows[0].startswith("mass,objective,prior_weight,cart_mass")
    r = run("mass_prior_study.py", "--out", str(out), "--prior-weight", "0")
    assert r.returncode == 2 and "--prior-weight > 0" in r.stderr


def test_integration_study_writes_every_row(tmp_path):
    out = tmp_path / "rows.csv"
    r = run("integration_study.py", "--out", str(out), "--episodes", "2", "--episode-steps", "4", "--hidden", "8",
            "--train-steps", "2", "--horizon", "4", "--truth-substeps", "2")  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = out.read_text().splitlines()
    assert len(rows) == 1 + 2 * 5 + 1 and rows[0] == "model,scheme,train_s,nmse_h1,nmse_h2,nmse_h3,nmse_h4"
    r = run("integration_study.py", "--out", str(out), "--truth-substeps", "0")
    assert r.returncode == 2 and "--truth-substeps >= 1" in r.stderr


def test_integration_study_on_go1_rollouts_writes_state_and_base_errors(tmp_path):
    out = tmp_path / "go1.csv"
    r = run("integration_study.py", "--go1", "--out", str(out), "--num-envs", "4", "--steps", "8", "--hidden", "8",
            "--train-steps", "2", "--horizon", "3")  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = out.read_text().splitlines()
    head = "model,scheme,train_s,nmse_h1,nmse_h2,nmse_h3,base_h1,base_h2,base_h3"
    assert lines[0] == head and [line.split(",")[:2] for line in lines[1:]] == [
        ["lnn_forward", "euler x1"], ["lnn_forward", "euler x2"], ["lnn_forward", "midpoint x1"], ["onn", "-"]
    ]  # fmt: skip
    assert all(float(v) >= 0 for line in lines[1:] for v in line.split(",")[3:])
    r = run("integration_study.py", "--go1", "--out", str(out), "--steps", "2")
    assert r.returncode == 2 and "--steps >= --horizon" in r.stderr


def test_mass_structure_study_writes_errors_and_costs(tmp_path):
    out = tmp_path / "mass.csv"
    r = run("mass_structure_study.py", "--out", str(out), "--num-envs", "4", "--steps", "8", "--hidden", "8",
            "--train-steps", "2", "--horizon", "3", "--cost-batch", "8", "--cost-repeats", "1")  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = [line.split(",") for line in out.read_text().splitlines()]
    assert lines[0][:5] == ["step_ms", "inverse_ms", "model", "scheme", "train_s"]
    assert [line[2] for line in lines[1:]] == ["delan", "arrow", "lnn_forward", "onn"]
    assert all(float(v) > 0 for line in lines[1:4] for v in line[:2]) and lines[4][:2] == ["", ""]
    assert all(float(v) >= 0 for line in lines[1:] for v in line[5:])
    r = run("mass_structure_study.py", "--out", str(out), "--num-envs", "2")
    assert r.returncode == 2 and "--num-envs >= 4" in r.stderr


def test_multistep_study_writes_a_row_per_variant_and_horizon(tmp_path):
    out = tmp_path / "multistep.csv"
    r = run("multistep_study.py", "--out", str(out), "--num-envs", "4", "--steps", "8", "--hidden", "8",
            "--train-steps", "2", "--horizon", "3", "--train-horizons", "1", "3")  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = [line.split(",") for line in out.read_text().splitlines()]
    assert lines[0][:3] == ["model", "scheme", "train_s"] and "base_h3" in lines[0]
    assert [line[:2] for line in lines[1:]] == [["delan", "train H=1"], ["delan", "train H=3"],
                                                ["onn", "train H=1"], ["onn", "train H=3"]]  # fmt: skip
    assert all(float(v) >= 0 for line in lines[1:] for v in line[2:])
    r = run("multistep_study.py", "--out", str(out), "--variants", "lnn_inverse")
    assert r.returncode == 2 and "forward-trained variants" in r.stderr
    r = run("multistep_study.py", "--out", str(out), "--train-horizons", "0")
    assert r.returncode == 2 and "--train-horizons" in r.stderr


def test_dreamer_command_study_rejects_bad_settings():
    r = run("dreamer_command_study.py", "--num-envs", "1", "--out", "unused")
    assert r.returncode == 2 and "--num-envs must be >= 2" in r.stderr


def test_dreamer_command_study_finds_a_command_the_state_does_not_reveal():
    """Targets that depend on a command independent of the state: the fit with the command
    explains them on held-out robots, the fit without it cannot."""
    import torch

    from _scripts import load

    study_mod = load("benchmarks/dreamer_command_study.py")
    g = torch.Generator().manual_seed(int(np.random.SeedSequence().entropy % 2**31))
    t, n = 100, 16  # narrow stand-ins for z and u: the study does not depend on their widths
    z, u = torch.randn(t, n, 4, generator=g), torch.randn(t, n, 2, generator=g)
    command = torch.rand(t, n, 3, generator=g) * 2 - 1
    data = {
        "z": z,
        "u": u,
        "command": command,
        "reward": torch.exp(-((z[..., 0] - command[..., 0]) ** 2)),
        "action": z[..., :2] * 0.3 + command[..., 2:3],
    }

    class NoDreamer:
        dreamer = None

    rows, heads = study_mod.study(NoDreamer(), data, hidden=(32, 32), epochs=250, seed=0)
    err = {(r["target"], r["inputs"]): r["heldout_fraction"] for r in rows}
    assert err[("reward", "z+u+command")] < 0.2 * err[("reward", "z+u")]
    assert err[("action", "z+command")] < 0.2 * err[("action", "z")]
    assert set(heads) == {"z", "z+command"}


def test_eval_on_npz_prints_a_table(tmp_path):
    data = simulate_episodes(PolarArm(), 10, 6, seed=0)
    path = tmp_path / "t.npz"
    np.savez(path, **data)
    r = run(
        "eval_dynamics.py",
        *(
            "--data",
            str(path),
            "--steps",
            "3",
            "--hidden",
            "8,8",
            "--horizon",
            "3",
            "--json",
            str(tmp_path / "o.json"),
        ),
    )
    assert r.returncode == 0, r.stderr
    table = r.stdout.split("held-out errors")[1]
    for name in ("onn", "lnn_forward", "delan", "lnn_inverse", "com_lnn*", "ours", "onn_inverse"):
        assert f"\n{name} " in table
    assert (tmp_path / "o.json").exists()


def test_eval_rejects_bad_data(tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, z=np.zeros((5, 4)), u=np.zeros((5, 2)))
    r = run("eval_dynamics.py", "--data", str(path))
    assert r.returncode != 0 and "missing ['z_next', 'done']" in r.stderr
    r = run("eval_dynamics.py", "--data", str(tmp_path / "nope.npz"))
    assert r.returncode != 0 and "does not exist" in r.stderr
    r = run("eval_dynamics.py", "--system", "polar_arm", "--variants", "onn,lnn")
    assert r.returncode != 0 and "unknown variant" in r.stderr


def test_bench_cpu():
    r = run("bench_models.py", "--samples", "64", "--repeats", "2", "--warmup", "1", "--hidden", "8,8")
    assert r.returncode == 0, r.stderr
    last = r.stdout.strip().splitlines()[-7:]
    assert [line.split()[0] for line in last] == [
        "onn",
        "lnn_forward",
        "delan",
        "lnn_inverse",
        "com_lnn",
        "ours",
        "onn_inverse",
    ]
    r = run("bench_models.py", "--variants", "nope")
    assert r.returncode != 0 and "unknown variant" in r.stderr
