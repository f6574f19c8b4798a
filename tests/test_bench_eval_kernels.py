"""The evaluation-kernel benchmark runs end to end on the CPU and its checks hold."""

from __future__ import annotations

import csv

import pytest

from _scripts import load

SCRIPT = "benchmarks/bench_eval_kernels.py"


def _script():
    return load(SCRIPT)


def test_every_variant_is_timed_and_checked(tmp_path):
    script = _script()
    assert script.main(["--out", str(tmp_path), "--device", "cpu", "--quick", "--points", "1", "3", "8",
                        "--hidden", "24", "--seed", "5"]) == 0  # fmt: skip
    with open(tmp_path / "eval_kernels.csv") as f:
        table = list(csv.DictReader(f))
    kernels = [r["kernel"] for r in table]
    assert kernels == ["inverse_head + torque_layer"] + ["head_torque_layer"] * 6 + ["feature_returns"]
    assert [r["variant"] for r in table[1:7]] == [f"{n} points, {w}" for n in (1, 3, 8)
                                                  for w in ("float32 pre", "half product")]  # fmt: skip
    assert all(float(r["us"]) > 0 for r in table)
    assert all(float(r["error"]) == 0.0 for r in table[:7])  # bit-equal to the two launches
    assert 0.0 < float(table[7]["error"]) < script.RETURNS_TOL


def test_bad_arguments_name_the_problem(capsys):
    script = _script()
    for bad in (["--points", "0"], ["--points", "9"], ["--repeats", "0"]):
        with pytest.raises(SystemExit):
            script.parse_args(["--out", "x", *bad])
    assert "--points must be 1..8" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="no device"):
        script.main(["--out", "x", "--device", "cuda:7", "--quick"])
