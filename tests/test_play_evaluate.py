"""play.py and evaluate.py on a tiny trained run, headless on the CPU."""

import csv
import json
import math

import numpy as np
import pytest

from pepc_warp.cli.play import main as play_main

from _scripts import load

TINY_PLANNER = ["--planner", "samples=8", "--planner", "policy_samples=2", "--planner", "elites=3",
                "--planner", "iterations=1"]  # fmt: skip
"""A planner small enough for the CPU."""


def test_play_mpc_runs_headless_and_records_a_usd_that_pxr_opens(tiny_models, tmp_path, capsys):
    from pxr import Usd

    usd = tmp_path / "go1.usda"
    args = [str(tiny_models[1]), "--controller", "mpc", "--dynamics", "delan", "--terrain", "stairs_16",
            "--num-envs", "2", "--seconds", "0.1", "--command", "0.5", "0", "0", "--horizon", "3",
            "--print-every", "2", "--record", str(usd), "--device", "cpu", *TINY_PLANNER]  # fmt: skip
    assert play_main(args) == 0
    out = capsys.readouterr().out
    assert "mpc (delan, warp_forward, H = 3)" in out and "[play] step 2: tick" in out and "planner" in out
    assert "falls =" in out and "budget 20 ms missed" in out
    stage = Usd.Stage.Open(str(usd))
    assert stage is not None and stage.GetEndTimeCode() > stage.GetStartTimeCode()


def test_play_writes_an_animation_of_env_0(tiny_models, tmp_path, capsys):
    from PIL import Image

    gif = tmp_path / "go1.gif"
    args = [str(tiny_models[0]), "--terrain", "stairs_16", "--num-envs", "2", "--seconds", "0.2", "--device", "cpu",
            "--animation", str(gif)]  # fmt: skip
    assert play_main(args) == 0
    assert "animation" in capsys.readouterr().out
    with Image.open(gif) as image:  # 10 control steps, a frame every 2nd
        assert image.n_frames == 5 and image.size[0] > 100
        first = np.asarray(image.convert("L"), dtype=float)
        image.seek(image.n_frames - 1)
        assert np.abs(np.asarray(image.convert("L"), dtype=float) - first).mean() > 0, "the robot moves"


def test_play_refuses_an_animation_format_it_cannot_write(capsys):
    with pytest.raises(SystemExit):
        play_main(["--animation", "go1.avi"])
    assert "must end in one of ['.gif', '.mp4']" in capsys.readouterr().err


def test_play_policy_on_a_run_checkpoint(tiny_models, capsys):
    assert play_main([str(tiny_models[0]), "--num-envs", "2", "--seconds", "0.06", "--device", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "[play] 2 robots, policy, cpu" in out and "2 envs x 0.06 s: mean |v_cmd - v|" in out
    # a tilt limit no base meets ends every episode at every step: the summary names the rule
    tilt = ["--env", "termination.max_tilt_cos=1.01"]
    assert play_main([str(tiny_models[0]), "--num-envs", "2", "--seconds", "0.06", "--device", "cpu", *tilt]) == 0
    assert "falls = 6 (tilt 6)" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--terrain", "moon"], "unknown terrain 'moon'"),
        (["--controller", "mpc", "--planner", "elites=999"], "elites"),
    ],
)
def test_play_rejects_bad_input(tiny_models, extra, message, capsys):
    with pytest.raises(SystemExit, match=message):
        play_main([str(tiny_models[1]), "--num-envs", "1", "--seconds", "0.02", "--device", "cpu", *extra])


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def assert_finite(rows, skip=()):
    """Every non-empty cell that reads as a number is finite (empty: not measured)."""
    for row in rows:
        for key, value in row.items():
            if key in skip or value == "":
                continue
            try:
                number = float(value)
            except ValueError:
                continue
            assert math.isfinite(number), (key, row)


def test_evaluate_writes_tables_and_plots_with_finite_numbers(tiny_models, tmp_path):
    evaluate = load("scripts/evaluate.py")
    out = tmp_path / "eval"
    args = ["--checkpoint", str(tiny_models[1]), "--terrains", "flat", "--methods", "policy", "mpc:ours",
            "--num-envs", "2", "--seconds", "0.1", "--horizon", "2", "--prediction-steps", "4",
            "--horizons", "2", "3", "--root-force-weights", "0", "100", "--device", "cpu", "--no-progress",
            "--start", "standing", "--env", "termination.head_contact=False", "--out", str(out),
            *TINY_PLANNER]  # fmt: skip
    assert evaluate.main(args) == 0
    for name in ("README.md", "settings.json", "episodes.csv", "prediction_errors.csv", "prediction_errors.png",
                 "horizons.csv", "horizons.png", "root_force.csv", "root_force.png"):  # fmt: skip
        assert (out / name).is_file(), name
    episodes = read_csv(out / "episodes.csv")
    assert [(r["terrain"], r["method"]) for r in episodes] == [("flat", "policy"), ("flat", "mpc:ours")]
    assert episodes[0]["planner_ms_median"] == "" and float(episodes[1]["planner_ms_median"]) > 0
    assert episodes[1]["horizon"] == "9", "MPC runs at the paper's evaluation horizon"
    assert_finite(episodes)
    horizons = read_csv(out / "horizons.csv")
    assert [(r["method"], r["horizon"]) for r in horizons] == [("mpc:ours", "2"), ("mpc:ours", "3")]
    assert_finite(horizons)
    assert all(float(r["planner_ms_median"]) > 0 for r in horizons)
    assert_finite(read_csv(out / "prediction_errors.csv"))
    study = read_csv(out / "root_force.csv")
    assert [(r["method"], float(r["root_force_weight"])) for r in study] == [("mpc:ours", 0.0), ("mpc:ours", 100.0)]
    assert_finite(study)
    force = [float(r["root_force_mean"]) for r in study]
    assert all(0 <= float(r["discarded_share"]) <= 1 for r in study)
    assert 0 < force[1] < force[0], f"a heavy root-force penalty must plan a smaller root force: {force}"
    report = (out / "README.md").read_text()
    assert "Table II analog" in report and "| mpc:ours |" in report and "Fig. 6 analog" in report
    assert "Root-force penalty" in report
    settings = json.loads((out / "settings.json").read_text())
    assert settings["methods"] == ["policy", "mpc:ours"] and settings["start"] == "standing"
    assert settings["env_overrides"] == ["termination.head_contact=False"]
    assert "starting standing at rest" in report
    # --replot redraws every plot from its CSV
    pngs = ("prediction_errors.png", "horizons.png", "root_force.png")
    for name in pngs:
        (out / name).unlink()
    assert evaluate.main(["--out", str(out), "--replot"]) == 0
    assert all((out / name).is_file() for name in pngs)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--methods", "mpc:nope"], "unknown method 'mpc:nope'"),
        (["--methods", "policy", "--horizons", "4"], "--horizons needs at least one mpc"),
        (["--methods", "mpc:delan", "--root-force-weights", "1"], "needs an inverse-planner method"),
        (["--methods", "mpc:ours", "--root-force-weights", "-1"], "must be finite and >= 0"),
    ],
)
def test_evaluate_rejects_bad_methods(tiny_models, tmp_path, extra, message, capsys):
    evaluate = load("scripts/evaluate.py")
    with pytest.raises(SystemExit):
        evaluate.main(["--checkpoint", str(tiny_models[1]), "--out", str(tmp_path), *extra])
    assert message in capsys.readouterr().err


def test_evaluate_rejects_a_cell_size_that_does_not_divide_the_tiles(tiny_models, tmp_path):
    evaluate = load("scripts/evaluate.py")
    argv = ["--checkpoint", str(tiny_models[1]), "--out", str(tmp_path), "--terrains", "stairs_12"]
    with pytest.raises(SystemExit, match="whole number of cells"):
        evaluate.main([*argv, "--device", "cpu", "--cell-size", "0.07"])
    with pytest.raises(SystemExit):
        evaluate.main([*argv, "--cell-size", "-0.1"])


def test_evaluate_rejects_an_unknown_env_override(tiny_models, tmp_path):
    evaluate = load("scripts/evaluate.py")
    argv = ["--checkpoint", str(tiny_models[1]), "--out", str(tmp_path), "--env", "termination.no_such_rule=1"]
    with pytest.raises(SystemExit, match="no_such_rule"):
        evaluate.main([*argv, "--device", "cpu"])


def test_evaluate_rejects_a_checkpoint_without_the_variant(tmp_path, tiny_models):
    """A plain-PPO run has no Dreamer: MPC cannot run on it."""
    from pepc_warp.cli.train import main as train_main

    logs = tmp_path / "logs"
    args = ["--device", "cpu", "--num-envs", "2", "--num-steps-per-env", "2", "--max-iterations", "1", "--no-export",
            "--no-progress", "--no-dreamer", "--train", "actor.hidden_dims=(16,)", "--train",
            "critic.hidden_dims=(16,)", "--log-dir", str(logs)]  # fmt: skip
    assert train_main(args) == 0
    (run,) = logs.iterdir()
    evaluate = load("scripts/evaluate.py")
    with pytest.raises(SystemExit, match="without the Dreamer"):
        evaluate.main(["--checkpoint", str(run / "model_0.pt"), "--methods", "mpc:ours", "--out", str(tmp_path / "e")])
