"""``scripts/bench_planner.py`` (the issue's latency benchmark) on the CPU at tiny sizes, its timing
helpers, and the side studies of ``benchmarks/planner_studies.py``."""

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pepc_warp.planning import PlannerConfig
from pepc_warp.robots import go1

from _scripts import load

SCRIPT = "scripts/bench_planner.py"


@pytest.fixture(scope="module")
def script():
    return load(SCRIPT)


def read(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def quick_run(script, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_planner")
    rc = script.main(["--out", str(out), "--quick", "--device", "cpu", "--horizons", "4", "8"])
    assert rc == 0
    return out


def test_quick_run_times_every_method_at_every_size(quick_run):
    rows = read(quick_run / "latency.csv")
    methods = ["inverse_warp", "inverse_warp_fused", "inverse_torch", "forward_delan", "forward_lnn_forward"]
    assert [r["method"] for r in rows] == [m for m in methods for _ in (4, 8)]
    assert [int(r["horizon"]) for r in rows] == [4, 8] * len(methods)
    for r in rows:
        assert r["device"] == "cpu" and int(r["robots"]) == 1
        assert float(r["median_ms"]) > 0 and int(r["repeats"]) >= 5
        s = int(r["samples"]) + int(r["policy_samples"])
        assert int(r["points_per_iter"]) == int(r["horizon"]) * s
        assert float(r["gflop"]) > 0 and r["floor_fp32_ms"] == ""  # no peak known for a CPU
    # the FLOPs grow with the horizon, and DeLaN's diagonal mass costs fewer FLOPs than the full one
    gflop = {(r["method"], int(r["horizon"])): float(r["gflop"]) for r in rows}
    assert gflop["inverse_warp", 8] > gflop["inverse_warp", 4]
    assert gflop["forward_delan", 8] < gflop["forward_lnn_forward", 8]
    assert (quick_run / "latency.png").stat().st_size > 10_000


def test_studies_compare_commands_precisions_and_stages(tmp_path):
    studies = load("benchmarks/planner_studies.py")
    assert studies.main(["--out", str(tmp_path), "--quick", "--device", "cpu", "--precisions", "float32"]) == 0
    track = read(tmp_path / "tracking.csv")
    assert [r["command"] for r in track] == ["pd_inversion", "joint_position"]
    assert all(np.isfinite(float(r["joint_rms_rad"])) for r in track)
    (fid,) = read(tmp_path / "precision.csv")
    assert fid["precision"] == "inverse_warp_float32"
    # on the CPU tf32 is float32: the same samples give the same returns and elites
    assert float(fid["return_err_max_over_std"]) < 1e-4 and float(fid["elite_overlap"]) == 1.0
    stages = read(tmp_path / "profile.csv")
    assert {r["stage"] for r in stages} >= {"dreamer_rollout", "evaluate (1 iter)", "whole step (eager)"}


def test_replot_redraws_from_the_csv(script, quick_run, tmp_path):
    (tmp_path / "latency.csv").write_bytes((quick_run / "latency.csv").read_bytes())
    assert script.main(["--out", str(tmp_path), "--replot"]) == 0
    assert (tmp_path / "latency.png").stat().st_size > 10_000


def test_bad_arguments_and_devices_fail_clearly(script, capsys):
    with pytest.raises(SystemExit):
        script.parse_args(["--out", "x", "--horizons", "0", "8"])
    assert "--horizons must be positive" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        script.parse_args(["--out", "x", "--repeats", "0"])
    assert "--repeats >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        script.parse_args(["--out", "x", "--planner", "noise_integrations=5"])
    assert "noise_integrations must be one of" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="no device 'cuda:7'"):
        script.main(["--out", "x", "--device", "cuda:7", "--quick"])


def test_planner_overrides_reach_every_configuration_and_its_row(script):
    args = script.parse_args(["--out", "x", "--quick", "--planner", "noise_integrations=2", "--planner", "gamma=0.9"])
    base = script.base_config(args)
    assert (base.noise_integrations, base.gamma, base.samples) == (2, 0.9, 40)  # over --quick's sizes
    cfg = script.capped_config(base, 8, 4096, 1 << 19)
    assert cfg.noise_integrations == 2
    row = script.latency_row("inverse_warp", "cpu", cfg, 4096, 1.0, 3, 1e6, {}, None, None)
    assert row["noise_integrations"] == 2 and set(row) <= set(script.LATENCY_FIELDS)


def test_latency_row_floors(script):
    cfg = dataclasses.replace(PlannerConfig(), horizon=8, samples=10, policy_samples=2, elites=4, iterations=3)
    row = script.latency_row("inverse_warp", "H100", cfg, 4, 1.5, 7, 1e6, {"fp32": 1e12, "tf32": None}, 2e3, 1e9)
    points = 8 * 4 * 12
    assert row["points_per_iter"] == points
    assert row["floor_fp32_ms"] == pytest.approx(1e3 * 3 * points * 1e6 / 1e12, rel=1e-3)
    assert row["floor_tf32_ms"] == ""
    assert row["floor_hbm_ms"] == pytest.approx(1e3 * 3 * points * 2e3 / 1e9, rel=1e-3)
    assert script.method_mass("forward_delan", "full") == "diagonal"
    assert script.method_mass("inverse_torch", "diagonal") == "diagonal"
    assert script.method_mass("forward_lnn_forward", "diagonal") == "full"


@pytest.mark.parametrize("horizon,robots", [(8, 1), (8, 4096), (20, 1024), (4, 64)])
def test_capped_config_keeps_the_point_cap_and_the_proportions(script, horizon, robots):
    base = PlannerConfig()
    cap = 1 << 19
    cfg = script.capped_config(base, horizon, robots, cap)
    assert cfg.horizon == horizon
    if horizon * robots * base.total_samples <= cap:
        assert (cfg.samples, cfg.policy_samples, cfg.elites) == (base.samples, base.policy_samples, base.elites)
    else:
        assert horizon * robots * cfg.total_samples <= cap
        f = cap / (horizon * robots * base.total_samples)
        assert cfg.samples >= 4 and cfg.policy_samples >= 1 and 2 <= cfg.elites <= cfg.total_samples
        assert cfg.samples == max(4, int(base.samples * f))


def test_standing_states(script):
    z = script.standing_states(64, seed=3)
    assert z.shape == (64, 36) and z.dtype == np.float32
    assert np.all(z[:, 2] == np.float32(go1.NOMINAL_BASE_HEIGHT))
    dq = z[:, 6:18] - np.asarray(go1.DEFAULT_JOINT_POS, dtype=np.float32)
    assert 0.03 < dq.std() < 0.07 and 0.07 < z[:, 18:].std() < 0.13
    assert np.array_equal(z, script.standing_states(64, seed=3))
    assert not np.array_equal(z, script.standing_states(64, seed=4))


def test_median_time_repeats_within_the_budget(script):
    calls = []
    timer = script.DeviceTimer("cpu")
    ms, n = script.median_time(lambda: calls.append(1), timer, warmup=2, repeats=9, budget_s=10.0)
    assert n == 9 and len(calls) == 11 and ms >= 0
    calls.clear()
    import time

    ms, n = script.median_time(lambda: (calls.append(1), time.sleep(0.02)), timer, warmup=0, repeats=50, budget_s=0.1)
    assert n == 5 and len(calls) == 5 and ms >= 20.0  # the budget cuts 50 to the minimum of 5
    with pytest.raises(ValueError, match="timer kind"):
        script.DeviceTimer("gpu")
    assert script.peak_for("NVIDIA H100 80GB HBM3", {"A100": 1.0, "H100": 2.0}) == 2.0
    assert script.peak_for("cpu", {"H100": 2.0}) is None


def test_torch_planners_time_at_the_warp_planners_precision(script, monkeypatch):
    """The PyTorch planners' GEMMs run in TF32 beside a TF32 or float16 Warp planner and in float32
    beside a float32 one; the global setting comes back afterwards."""
    import argparse

    import torch
    import warp as wp

    from pepc_warp.planning import random_networks

    seen = []
    monkeypatch.setattr(
        script, "median_time", lambda *a, **k: (seen.append(torch.get_float32_matmul_precision()), (1.0, 5))[1]
    )
    nets = random_networks(hidden=(4,), seed=0)
    args = argparse.Namespace(warmup=0, repeats=5, budget_s=1.0)
    before = torch.get_float32_matmul_precision()
    for precision in ("tf32", "float16", "float32"):
        cfg = PlannerConfig(horizon=2, iterations=1, samples=4, policy_samples=1, elites=2, precision=precision)
        script.time_control_step("inverse_torch", cfg, nets, None, 1, wp.get_device("cpu"), "cpu", args)
    assert seen == ["high", "high", "highest"]
    assert torch.get_float32_matmul_precision() == before
