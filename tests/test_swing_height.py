"""The swing-height study: swings closed at touchdown, and the CLI."""

from __future__ import annotations

import csv

import numpy as np

from _scripts import load

SCRIPT = "benchmarks/swing_height.py"


def test_swing_tracker_keeps_each_swings_highest_point():
    swing = load(SCRIPT)
    tracker = swing.SwingTracker(2)
    # robot 0, foot 0: a three-step swing peaking at 0.10 m; foot 1: a one-step swing (chatter)
    # robot 1, foot 0: a swing cut off when its first episode ends (no longer counted)
    clear = [(0.0, 0.0, 0.0), (0.05, 0.02, 0.04), (0.10, 0.0, 0.08), (0.07, 0.0, 0.02), (0.0, 0.0, 0.0)]
    lifted = [(0, 0, 0), (1, 1, 1), (1, 0, 1), (1, 0, 1), (0, 0, 0)]
    counted = [(1, 1), (1, 1), (1, 1), (1, 0), (1, 0)]
    for c, up, k in zip(clear, lifted, counted, strict=True):
        clearance = np.zeros((2, 4))
        contact = np.ones((2, 4), dtype=bool)
        clearance[0, 0], clearance[0, 1], clearance[1, 0] = c
        contact[0, 0], contact[0, 1], contact[1, 0] = (not u for u in up)
        tracker.update(clearance, contact, np.array(k, dtype=bool))
    assert tracker.apex[0] == [0.10] and tracker.apex[1] == [] and tracker.apex[2] == tracker.apex[3] == []


def test_runs_and_writes_the_apex_table(tiny_models, tmp_path, capsys):
    argv = ["--checkpoint", f"tiny={tiny_models[1]}", "--terrain", "stairs_16", "--num-envs", "2", "--seconds", "0.6"]
    assert load(SCRIPT).main(argv + ["--out", str(tmp_path)]) == 0
    with open(tmp_path / "swing.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["models"], r["legs"]) for r in rows] == [("tiny", "front"), ("tiny", "rear")]
    for r in rows:
        assert float(r["step_height_m"]) == 0.16 and int(r["robots"]) == 2 and float(r["base_height_median_m"]) > 0.1
        if int(r["swings"]):
            assert float(r["apex_p10_m"]) <= float(r["apex_median_m"]) <= float(r["apex_p90_m"])
            assert 0.0 <= float(r["below_step_share"]) <= 1.0
    assert (tmp_path / "swing_apex.png").stat().st_size > 0
    assert "=== stairs_16, 2 robots" in capsys.readouterr().out
