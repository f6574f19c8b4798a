"""The command-tracking experiment runs end to end on the CPU and reports what it measured."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from _scripts import load

SCRIPT = "benchmarks/eval_tracking.py"


@pytest.fixture(scope="module")
def script():
    return load(SCRIPT)


def _log(path: Path, t: int = 30, e: int = 6, drop: str | None = None) -> None:
    """A Go1-shaped log (z 36, a and u 12, reward) of a smooth random walk around the default pose."""
    from pepc_warp.robots import go1

    rng = np.random.default_rng(0)
    z = np.cumsum(0.01 * rng.standard_normal((t + 1, e, 36)), axis=0).astype(np.float32)
    z[..., 2] += go1.NOMINAL_BASE_HEIGHT
    z[..., 6:18] += go1.DEFAULT_JOINT_POS
    arrays = {"z": z[:-1], "z_next": z[1:], "a": 0.3 * rng.standard_normal((t, e, 12)),
              "u": 3.0 * rng.standard_normal((t, e, 12)), "done": np.zeros((t, e)),
              "reward": rng.random((t, e))}  # fmt: skip
    arrays = {k: np.asarray(v, np.float32) for k, v in arrays.items() if k != drop}
    np.savez(path, **arrays)


def test_rewards_to_go_discount_and_stop_at_episode_ends(script):
    r = torch.tensor([[1.0], [2.0], [4.0]])
    done = torch.tensor([[0.0], [1.0], [0.0]])
    np.testing.assert_allclose(script.rewards_to_go(r, done, 0.5)[:, 0].numpy(), [2.0, 2.0, 4.0])


def test_both_commands_are_measured_in_closed_loop(script, tmp_path):
    _log(tmp_path / "go1.npz")
    out = tmp_path / "tracking"
    result = script.main(["--data", str(tmp_path / "go1.npz"), "--train-steps", "3", "--hidden", "8,8", "--robots",
                          "2", "--control-steps", "3", "--first-steps", "2", "--horizon", "2", "--iterations", "1",
                          "--samples", "16", "--torque-limit-weight", "0.5", "--device", "cpu", "--out",
                          str(out)])  # fmt: skip
    assert result["setup"]["planner"]["torque_limit_weight"] == 0.5
    mass = result["setup"]["root_mass"]  # the diagonal shift (1e-3) bounds the block's eigenvalues below
    assert 1e-3 * (1 - 1e-6) <= mass["min_eig_kg"] <= mass["max_eig_kg"] < 1e3 and mass["go1_mass_kg"] > 10
    summary = result["summary"]
    assert [(s["window"], s["command"], s["steps"]) for s in summary] == [
        ("first", "pd_inversion", 2), ("first", "joint_position", 2), ("all", "pd_inversion", 3),
        ("all", "joint_position", 3)]  # fmt: skip
    assert len(result["steps"]) == 2 * 3
    for s in summary:
        assert 0.0 <= s["planned_beyond_limit"] <= 1.0 and s["falls"] >= 0
        if s["falls"] < 2 * s["steps"]:  # some robot stood through a step: its errors are measured
            assert np.isfinite([s[k] for k in script.METRICS]).all() and s["planned_joint_motion_rad"] > 0
    assert json.loads(out.with_suffix(".json").read_text())["summary"] == summary
    assert out.with_suffix(".png").stat().st_size > 0


def test_a_log_without_rewards_names_the_missing_array(script, tmp_path):
    _log(tmp_path / "bad.npz", drop="reward")
    with pytest.raises(SystemExit, match="reward"):
        script.main(["--data", str(tmp_path / "bad.npz"), "--device", "cpu"])


def test_bad_torque_limit_weights_fail_clearly(script, tmp_path, capsys):
    _log(tmp_path / "go1.npz")
    for bad in ("-1", "nan", "inf"):
        with pytest.raises(SystemExit):
            script.parse_args(["--data", str(tmp_path / "go1.npz"), "--torque-limit-weight", bad])
        assert "--torque-limit-weight must be finite and >= 0" in capsys.readouterr().err
