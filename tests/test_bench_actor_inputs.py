"""The actor-inputs benchmark runs on the CPU (eager column only) and rejects bad settings."""

from __future__ import annotations

import csv

import pytest

from _scripts import load

SCRIPT = "benchmarks/bench_actor_inputs.py"


def test_cpu_run_writes_eager_rows(tiny_models, tmp_path, capsys):
    bench = load(SCRIPT)
    argv = ["--out", str(tmp_path), "--checkpoint", str(tiny_models[1]), "--device", "cpu"]
    assert bench.main(argv + ["--robots", "1", "3", "--repeats", "2", "--warmup", "0"]) == 0
    rows = list(csv.DictReader(open(tmp_path / "actor_inputs.csv")))
    assert [int(r["robots"]) for r in rows] == [1, 3]
    assert all(float(r["eager_ms"]) > 0 for r in rows)
    assert "=== actor inputs" in capsys.readouterr().out
    from pepc_warp.models._checks import finite_checks_enabled

    assert finite_checks_enabled(), "the benchmark turns the finiteness checks off for its own run only"


def test_rejects_zero_robots(tmp_path):
    with pytest.raises(SystemExit) as e:
        load(SCRIPT).main(["--out", str(tmp_path), "--robots", "0"])
    assert e.value.code == 2
