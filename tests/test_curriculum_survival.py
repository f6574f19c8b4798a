"""The frontier diagnostic groups first episodes by tile type and row, and runs end to end."""

from __future__ import annotations

import csv

import pytest
import torch

from pepc_warp.evaluation import EpisodeStats
from pepc_warp.terrains import TerrainGridConfig

from _scripts import load

SCRIPT = "benchmarks/curriculum_survival.py"


def stats(survived, travel):
    n = len(survived)
    zeros = torch.zeros(n)
    return EpisodeStats(
        survived=torch.tensor(survived), returns=torch.arange(n, dtype=torch.float32), lin_vel_error=zeros,
        yaw_rate_error=zeros, steps=zeros, travel=torch.tensor(travel),
    )  # fmt: skip


def test_group_rows_counts_each_type_and_row():
    grid = TerrainGridConfig(num_rows=3, num_cols=2, proportions=(("stairs_up", 1.0), ("slope_up", 1.0)))
    types = torch.tensor([0, 0, 0, 1, 1])
    levels = torch.tensor([2, 2, 0, 1, 1])
    episodes = stats([True, False, True, True, True], [5.0, 1.0, 0.5, 4.5, 3.0])
    rows = load(SCRIPT).group_rows(grid, types, levels, episodes)
    by = {(r["type"], r["row"]): r for r in rows}
    assert set(by) == {("stairs_up", 0), ("stairs_up", 2), ("slope_up", 1)}, "empty (type, row) cells are left out"
    top = by[("stairs_up", 2)]
    assert top["robots"] == 2 and top["survival"] == 0.5 and top["return_mean"] == 0.5
    assert top["param"] == "step_height" and top["value"] == pytest.approx(0.05 + 0.18)
    assert top["walked_half_tile"] == 0.5, "walked more than half an 8 m tile: 5.0 m yes, 1.0 m no"
    assert top["survival_ci95_low"] < 0.5 < top["survival_ci95_high"]
    assert by[("slope_up", 1)]["value"] == pytest.approx(0.2) and by[("slope_up", 1)]["survival"] == 1.0
    assert sum(r["robots"] for r in rows) == 5


def test_runs_on_a_small_grid(tiny_models, tmp_path, capsys):
    grid = ["--env", "terrain.num_rows=2", "--env", "terrain.num_cols=3", "--env", "terrain.tile_size=4.0",
            "--env", "terrain.border=1.0"]  # fmt: skip
    argv = ["--checkpoint", str(tiny_models[1]), "--num-envs", "6", "--seconds", "0.2", "--no-progress", *grid]
    assert load(SCRIPT).main(argv + ["--out", str(tmp_path)]) == 0
    with open(tmp_path / "survival.csv") as f:
        rows = list(csv.DictReader(f))
    assert sum(int(r["robots"]) for r in rows) == 6
    assert all(0.0 <= float(r["survival"]) <= 1.0 and int(r["row"]) in (0, 1) for r in rows)
    assert (tmp_path / "survival.png").stat().st_size > 0
    assert "=== curriculum survival: 6 robots" in capsys.readouterr().out
    (tmp_path / "survival.png").unlink()
    assert load(SCRIPT).main(["--replot", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "survival.png").stat().st_size > 0, "redrawn from the CSV alone"


def test_bad_override_is_named(tiny_models, tmp_path):
    argv = ["--checkpoint", str(tiny_models[1]), "--num-envs", "2", "--env", "terrain.no_such=1"]
    argv += ["--out", str(tmp_path)]
    with pytest.raises(SystemExit, match="no_such"):
        load(SCRIPT).main(argv)
