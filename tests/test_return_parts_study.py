"""The return-parts study: its summary on constructed returns, and a run end to end whose reference
returns match the Warp planner's (the script raises otherwise)."""

from __future__ import annotations

import csv

import numpy as np

from _scripts import load

SCRIPT = "benchmarks/return_parts_study.py"


def test_summary_names_the_part_that_orders_the_samples():
    rng = np.random.default_rng()
    big, small = 100.0 * rng.standard_normal((3, 50)), 0.1 * rng.standard_normal((3, 50))
    parts = {"total": big + small, "reward_value": small, "root_force": big, "tracking": np.zeros((3, 50))}
    rows = {r["part"]: r for r in load(SCRIPT).summarize(parts)}
    assert rows["root_force"]["corr_with_total"] > 0.99 and abs(rows["reward_value"]["corr_with_total"]) < 0.5
    assert abs(rows["root_force"]["spread"] / np.median(big.std(1)) - 1) < 1e-12
    assert rows["tracking"]["spread"] == 0.0 and rows["tracking"]["corr_with_total"] == 0.0


def test_runs_and_splits_the_planner_returns(tiny_models, tmp_path, capsys):
    out = tmp_path / "parts.csv"
    small = ["samples=8", "policy_samples=4", "elites=4", "iterations=1", "horizon=3"]
    base = ["--checkpoint", str(tiny_models[1]), "--num-envs", "2", "--ticks", "2", "--out", str(out)]
    tracking = ["tracking_lin_weight=0.3", "tracking_ang_weight=0.15", "noise_integrations=2"]
    for extra in ([], tracking):
        assert load(SCRIPT).main(base + [arg for kv in small + extra for arg in ("--planner", kv)]) == 0
    with open(out) as f:
        rows = list(csv.DictReader(f))
    assert [r["part"] for r in rows] == ["total", "reward_value", "root_force", "tracking"] * 2
    plain, tracked = rows[:4], rows[4:]
    assert float(plain[3]["spread"]) == 0.0  # no tracking weight, no tracking part
    assert float(tracked[3]["spread"]) > 0.0 and float(tracked[2]["spread"]) > 0.0
    assert all(np.isfinite(float(r[k])) for r in rows for k in ("mean", "spread"))
