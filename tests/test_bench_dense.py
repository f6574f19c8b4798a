"""The dense-layer sweep runs end to end on the CPU and rejects bad tile shapes."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_dense.py"


def _script():
    spec = importlib.util.spec_from_file_location("bench_dense", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sweep_writes_one_row_per_configuration(tmp_path):
    bench = _script()
    from pepc_warp.kernels.mlp import set_tile_config, tile_config

    before = tile_config()
    try:
        rows = bench.main(["--out", str(tmp_path), "--device", "cpu", "--rows", "3", "40", "--width", "20", "24",
                           "--tiles", "16,32,16,64", "--precisions", "float32", "float16", "--launches", "1",
                           "--repeats", "1"])  # fmt: skip
    finally:
        set_tile_config(before)
    assert len(rows) == 2 * 2 * 3  # precisions x rows x passes (no torch reference on the CPU)
    with open(tmp_path / "dense.csv") as f:
        table = list(csv.DictReader(f))
    assert {r["pass"] for r in table} == {"forward", "dual", "reverse"}
    assert all(float(r["us"]) > 0 and float(r["tflops"]) > 0 for r in table)


def test_warp_nn_modules_are_timed_on_the_same_layer(tmp_path):
    """warp-nn's Linear + Tanh get the layer's weights: same values as float64 torch."""
    pytest.importorskip("warp_nn")
    rows = _script().main(["--out", str(tmp_path), "--device", "cpu", "--rows", "3", "70", "--width", "20", "24",
                           "--tiles", "16,32,16,64", "--precisions", "float32", "--passes", "forward",
                           "--launches", "1", "--repeats", "1", "--warp-nn"])  # fmt: skip
    nn_rows = [r for r in rows if r["impl"] == "warp_nn"]
    assert [r["rows"] for r in nn_rows] == [3, 70]
    assert all(r["us"] > 0 and r["rel_err"] < 1e-5 for r in nn_rows)


def test_bad_tile_shapes_name_the_problem():
    bench = _script()
    with pytest.raises(SystemExit):
        bench.parse_args(["--out", "x", "--tiles", "32,64,32"])
    with pytest.raises(SystemExit):
        bench.parse_args(["--out", "x", "--tiles", "32,64,32,100"])
