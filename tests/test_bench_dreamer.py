"""The Dreamer-rollout benchmark runs end to end on the CPU, and the grid rollout agrees with the layer path."""

from __future__ import annotations

import csv

from _scripts import load

SCRIPT = "benchmarks/bench_dreamer.py"


def test_quick_run_writes_agreeing_rows(tmp_path, capsys):
    bench = load(SCRIPT)
    argv = ["--out", str(tmp_path), "--quick", "--device", "cpu", "--grid-factor-ahead", "off", "on"]
    assert bench.main(argv) == 0
    rows = list(csv.DictReader(open(tmp_path / "dreamer.csv")))
    assert [(int(r["robots"]), int(r["horizon"])) for r in rows] == [(1, 4), (3, 4)]
    for r in rows:
        assert float(r["layers_ms"]) > 0
        for fa in ("off", "on"):  # the grid rollout with and without the factor blocks
            assert int(r[f"grid256_ahead_{fa}_factor_ahead"]) == (fa == "on")
            assert float(r[f"grid256_ahead_{fa}_rel_diff"]) < 1e-4
    assert "=== Dreamer rollout" in capsys.readouterr().out


def test_stamp_summary_recovers_known_phases():
    """The phase-stamp table recovers the periods, works and barrier waits of synthetic stamps
    whose block clocks are offset from one another (as SM clocks are)."""
    import numpy as np

    bench = load(SCRIPT)
    rng = np.random.default_rng()
    grid, horizon, names, per_us = 3, 4, ["forward 0", "solve"], 2.0
    period = np.array([10.0, 30.0])  # cycles per phase within a step
    work = rng.uniform(1.0, 9.0, (grid, 2)) * np.array([1.0, 3.0])  # block b's work in phase p, < period
    total = 1 + horizon * len(names)
    release = np.zeros(total + 1)  # barrier g's release; the init phase lasts 5 cycles
    release[1] = 5.0
    for g in range(1, total):
        release[g + 1] = release[g] + period[(g - 1) % 2]
    offset = rng.uniform(0.0, 1e6, grid)
    st = np.zeros((grid, total + 1, 2))
    for g in range(total + 1):
        p = (g - 2) % 2  # the phase before barrier g
        st[:, g, 1] = release[g] + offset
        st[:, g, 0] = (release[g - 1] + work[:, p] if g >= 2 else release[g]) + offset
    rows = bench.stamp_summary([st, st], per_us, names, horizon)
    assert [r["name"] for r in rows] == names
    for p, r in enumerate(rows):
        np.testing.assert_allclose(r["period_us"], period[p] / per_us)
        np.testing.assert_allclose(r["work_slowest_us"], work[:, p].max() / per_us)
        np.testing.assert_allclose(r["work_median_us"], np.median(work[:, p]) / per_us)
        np.testing.assert_allclose(r["barrier_us"], (period[p] - work[:, p].max()) / per_us)
