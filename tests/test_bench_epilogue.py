"""The epilogue benchmark runs end to end on the CPU in the layout each width allows, with NumPy's values."""

from __future__ import annotations

import csv

import pytest

from _scripts import load

SCRIPT = "benchmarks/bench_epilogue.py"


def _script():
    return load(SCRIPT)


def test_each_width_runs_in_its_layout_and_agrees(tmp_path):
    rows = _script().main(["--out", str(tmp_path), "--device", "cpu", "--rows", "5", "--widths", "16", "12",
                           "--dtypes", "float32", "float16", "--launches", "1", "--repeats", "1"])  # fmt: skip
    assert len(rows) == 4 * 4  # two widths, two dtypes; three epilogues and the copy each
    with open(tmp_path / "epilogue.csv") as f:
        table = list(csv.DictReader(f))
    # 12 halves are not 16-byte groups: float16 at width 12 runs flat, the rest as vectors
    assert {(r["dtype"], r["width"], r["layout"]) for r in table} == {
        ("float32", "16", "vec"), ("float16", "16", "vec"), ("float32", "12", "vec"), ("float16", "12", "flat")
    }  # fmt: skip
    for r in table:
        tol = 1e-5 if r["dtype"] == "float32" else 5e-3
        assert float(r["us"]) > 0 and float(r["max_diff"]) < tol * 4


def test_bad_sizes_name_the_problem():
    with pytest.raises(SystemExit):
        _script().parse_args(["--out", "x", "--rows", "0"])
