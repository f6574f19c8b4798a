"""The fall-cause diagnostic names each termination rule from an end state, and runs end to end."""

from __future__ import annotations

import csv

import torch

from pepc_warp.envs.config import TerminationConfig

from _scripts import load

SCRIPT = "benchmarks/fall_causes.py"


def state(height: float = 0.3, roll: float = 0.0, pitch: float = 0.0) -> torch.Tensor:
    z = torch.zeros(36)
    z[2], z[3], z[4] = height, roll, pitch
    return z


def test_causes_name_each_rule():
    causes = load(SCRIPT).causes
    rules = TerminationConfig()
    assert causes(state(), 0.0, set(), rules) == ["other"]
    assert causes(state(roll=1.2), 0.0, set(), rules) == ["tilt"]
    assert causes(state(height=0.25), 0.16, set(), rules) == ["low_base"], "height is over the ground under the base"
    assert causes(state(height=-0.7), -1.0, {"head_chin"}, rules) == ["trunk_contact"]
    body_only = TerminationConfig(head_contact=False)
    assert causes(state(height=-0.7), -1.0, {"head_chin"}, body_only) == ["other"], "the chin ends nothing then"
    assert causes(state(height=-0.7), -1.0, {"head_chin", "box at x=+0.000 z=+0.000"}, body_only) == ["trunk_contact"]
    assert causes(state(0.05, pitch=1.3), 0.0, {"box"}, rules) == ["tilt", "low_base", "trunk_contact"]


def test_runs_and_writes_falls_csv(tiny_models, tmp_path, capsys):
    argv = ["--checkpoint", str(tiny_models[1]), "--terrain", "stairs_16", "--num-envs", "2", "--seconds", "0.3"]
    assert load(SCRIPT).main(argv + ["--start", "standing", "--out", str(tmp_path)]) == 0
    with open(tmp_path / "falls.csv") as f:
        rows = list(csv.DictReader(f))
    assert all(r["causes"] for r in rows) and len(rows) <= 2
    assert "=== stairs_16, 2 robots" in capsys.readouterr().out
