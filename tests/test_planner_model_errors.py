"""The planner-model re-score: the shipped planner model and its dream model on fresh rollouts, and a
clear error for a checkpoint that ships no planner model."""

from __future__ import annotations

import csv
import math

import pytest

from _scripts import load

SCRIPT = "benchmarks/planner_model_errors.py"


def test_rescores_the_shipped_planner_model(tmp_path):
    out = tmp_path / "errors.csv"
    argv = ["--terrains", "flat", "--num-envs", "4", "--steps", "40", "--horizon", "8", "--seed", "5"]
    assert load(SCRIPT).main([*argv, "--device", "cpu", "--out", str(out)]) == 0
    with open(out) as f:
        rows = {(r["variant"], r["model"]): r for r in csv.DictReader(f)}
    assert set(rows) == {("ours", "dream"), ("ours", "planner")}
    for r in rows.values():
        assert all(math.isfinite(float(r[k])) for k in ("state_h1", "state_h8", "base_h8", "torque_rel_rmse"))
    # the fine-tuned model was trained on 16-step rollouts: it must be ahead at 8 steps already
    assert float(rows[("ours", "planner")]["state_h8"]) < float(rows[("ours", "dream")]["state_h8"])


def test_a_checkpoint_without_planner_models_is_refused(tiny_models, tmp_path):
    with pytest.raises(SystemExit, match="ships no planner models"):
        load(SCRIPT).main(["--checkpoint", str(tiny_models[1]), "--device", "cpu", "--out", str(tmp_path / "e.csv")])


def test_bad_sizes_are_refused(tmp_path):
    with pytest.raises(SystemExit):
        load(SCRIPT).main(["--steps", "8", "--horizon", "16", "--out", str(tmp_path / "e.csv")])
