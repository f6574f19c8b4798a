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
    rows = _script().main(["--out", str(tmp_path), "--device", "cpu", "--rows", "5", "--widths", "16", "12",
                           "--dtypes", "float32", "float16", "--launches", "1", "--repeats", "1"])  # fmt: skip
    # width 16: vec, flat, 2d in both dtypes; width 12: vec (4 floats), flat, 2d in float32 and flat,
    # 2d in float16 (12 halves are not 16-byte groups); three epilogues and the copy each
    assert len(rows) == 4 * (3 + 3 + 3 + 2)
    with open(tmp_path / "epilogue.csv") as f:
        table = list(csv.DictReader(f))
    assert {(r["dtype"], r["width"], r["layout"]) for r in table} == {
        (d, w, lay) for d in ("float32", "float16") for w in ("16", "12") for lay in ("vec", "flat", "2d")
    } - {("float16", "12", "vec")}
    assert all(float(r["us"]) > 0 and float(r["max_diff"]) == 0.0 for r in table)


def test_bad_sizes_name_the_problem():
    with pytest.raises(SystemExit):
        _script().parse_args(["--out", "x", "--rows", "0"])
