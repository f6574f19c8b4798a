"""The Dreamer-rollout benchmark runs end to end on the CPU, and its two paths agree."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_dreamer.py"


def test_quick_run_writes_agreeing_rows(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("bench_dreamer", SCRIPT)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    argv = ["--out", str(tmp_path), "--quick", "--device", "cpu", "--grid-factor-ahead", "off", "on"]
    assert bench.main(argv) == 0
    rows = list(csv.DictReader(open(tmp_path / "dreamer.csv")))
    assert [(int(r["robots"]), int(r["horizon"])) for r in rows] == [(1, 4), (3, 4)]
    for r in rows:
        assert float(r["layers_ms"]) > 0 and float(r["fused1_ms"]) > 0
        assert float(r["fused1_rel_diff"]) < 1e-4
        for fa in ("off", "on"):  # the grid rollout with and without the factor blocks
            assert int(r[f"grid256_ahead_{fa}_factor_ahead"]) == (fa == "on")
            assert float(r[f"grid256_ahead_{fa}_rel_diff"]) < 1e-4
    assert "=== Dreamer rollout" in capsys.readouterr().out
