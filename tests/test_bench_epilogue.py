"""The epilogue benchmark runs end to end on the CPU, and every layout gives the 2D kernels' values."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_epilogue.py"


def _script():
    spec = importlib.util.spec_from_file_location("bench_epilogue", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_layout_is_timed_and_agrees(tmp_path):
    rows = _script().main(["--out", str(tmp_path), "--device", "cpu", "--rows", "5", "--widths", "12", "7",
                           "--launches", "1", "--repeats", "1"])  # fmt: skip
    # width 12: vec4, flat, 2d; width 7: flat, 2d; three epilogues and the copy each
    assert len(rows) == 4 * (3 + 2)
    with open(tmp_path / "epilogue.csv") as f:
        table = list(csv.DictReader(f))
    assert {(r["width"], r["layout"]) for r in table} == {
        ("12", "vec4"), ("12", "flat"), ("12", "2d"), ("7", "flat"), ("7", "2d")
    }
    assert all(float(r["us"]) > 0 and float(r["max_diff"]) == 0.0 for r in table)


def test_bad_sizes_name_the_problem():
    with pytest.raises(SystemExit):
        _script().parse_args(["--out", "x", "--rows", "0"])
