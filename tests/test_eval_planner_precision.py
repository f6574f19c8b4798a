"""The precision check on trained dynamics runs end to end on the CPU and measures what it says."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from _scripts import load

SCRIPT = "benchmarks/eval_planner_precision.py"


def _script():
    return load(SCRIPT)


def _go1_like(path: Path, t: int = 40, e: int = 20) -> None:
    """Go1-shaped transitions (z 36, u 12) of a smooth random walk."""
    rng = np.random.default_rng(0)
    z = np.cumsum(0.05 * rng.standard_normal((t + 1, e, 36)), axis=0).astype(np.float32)
    u = (5.0 * rng.standard_normal((t, e, 12))).astype(np.float32)
    np.savez(path, z=z[:-1], u=u, z_next=z[1:], done=np.zeros((t, e), np.float32))


def test_float16_is_measured_against_float32_and_float64(tmp_path):
    _go1_like(tmp_path / "d.npz")
    rows = _script().main(["--data", str(tmp_path / "d.npz"), "--variants", "ours", "--steps", "5", "--hidden",
                           "16,16", "--points", "80", "--robots", "2", "--samples", "16", "--horizon", "3",
                           "--device", "cpu", "--out", str(tmp_path / "p.json")])  # fmt: skip
    by = {r["precision"]: r for r in rows}
    assert set(by) == {"float32", "tf32", "float16"}
    assert by["float32"]["torque_err_max"] < 1e-4  # the kernels in float32 against the float64 model
    # 80 points > the SIMT batch size: float16 runs the cuBLAS path with half storage, and it shows
    assert by["float32"]["torque_err_max"] < by["float16"]["torque_err_max"] < 5e-2
    assert by["float16"]["finite"] and by["float16"]["elite_overlap"] >= 0.5
    assert by["tf32"]["return_err_max_over_std"] == 0.0  # TF32 computes float32 on the CPU
    assert json.loads((tmp_path / "p.json").read_text()) == rows


def test_missing_data_names_the_problem(tmp_path):
    with pytest.raises(SystemExit):
        _script().parse_args(["--data", str(tmp_path / "none.npz")])
