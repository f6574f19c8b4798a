"""The fall-cause diagnostic runs end to end and names each fall by the env's termination rules."""

from __future__ import annotations

import csv

from pepc_warp.envs import TERMINATION_CAUSES

from _scripts import load

SCRIPT = "benchmarks/fall_causes.py"


def test_runs_and_writes_falls_csv(tiny_models, tmp_path, capsys):
    argv = ["--checkpoint", str(tiny_models[1]), "--terrain", "stairs_16", "--num-envs", "2", "--seconds", "0.3"]
    # a tilt limit that no base meets: every robot falls at its first step, by that rule at least
    argv += ["--env", "termination.max_tilt_cos=1.5"]
    assert load(SCRIPT).main(argv + ["--start", "standing", "--out", str(tmp_path)]) == 0
    with open(tmp_path / "falls.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["robot"]) for r in rows] == [0, 1]
    for r in rows:
        names = r["causes"].split("+")
        assert "tilt" in names and set(names) <= set(TERMINATION_CAUSES), r["causes"]
    assert "=== stairs_16, 2 robots" in capsys.readouterr().out
