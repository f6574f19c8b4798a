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


@pytest.mark.parametrize("script", ["eval_dynamics.py", "bench_models.py", "root_block_study.py"])
def test_help(script):
    r = run(script, "--help")
    assert r.returncode == 0 and "usage" in r.stdout


def test_root_block_study_rejects_too_few_robots():
    r = run("root_block_study.py", "--num-envs", "2")
    assert r.returncode == 2 and "--num-envs >= 4" in r.stderr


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
