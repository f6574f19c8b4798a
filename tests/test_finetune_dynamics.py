"""Planner models trained apart from the dream (TrainedGo1.planner_dynamics, save_trained) and
scripts/finetune_dynamics.py, on a tiny trained run."""

import copy
import csv
import hashlib
import json

import pytest
import torch

from pepc_warp.training.shipped import load_trained, save_trained

from _scripts import load


def states_equal(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_planner_models_round_trip_and_leave_the_dream_alone(tiny_models, tmp_path, monkeypatch):
    source = tiny_models[1]
    trained = load_trained(source)
    model = copy.deepcopy(trained.dynamics["ours"])
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.01 * torch.randn_like(p))
    trained.planner_dynamics["ours"] = model
    card = save_trained(trained, tmp_path / "out", source, {"note": "perturbed"})
    assert card["planner_dynamics"] == ["ours"] and card["note"] == "perturbed"
    for name, entry in card["files"].items():
        blob = (tmp_path / "out" / name).read_bytes()
        assert entry["sha256"] == hashlib.sha256(blob).hexdigest(), name
    for name in ("policy.pt", "encoder.pt", "dreamer.pt", "dynamics_onn.pt"):  # unchanged modules: the same bytes
        assert (tmp_path / "out" / name).read_bytes() == (source / name).read_bytes(), name

    back = load_trained(tmp_path / "out")
    base = load_trained(source)
    assert list(back.planner_dynamics) == ["ours"]
    assert states_equal(back.planning_dynamics("ours"), model)
    assert not states_equal(back.planning_dynamics("ours"), base.dynamics["ours"])
    assert states_equal(back.dreamer, base.dreamer), "the dream that feeds the actor keeps its dynamics"
    assert back.planning_dynamics("onn") is back.dynamics["onn"]
    assert all(not m.training for m in back.planner_dynamics.values())

    from pepc_warp.deploy import _planners
    from pepc_warp.deploy._config import planner_config

    seen = []
    original = _planners.PlannerNetworks.from_models
    monkeypatch.setattr(_planners.PlannerNetworks, "from_models",
                        lambda dynamics, *nets: seen.append(dynamics) or original(dynamics, *nets))  # fmt: skip
    _planners.make_planner(back, "ours", planner_config("ours"), 1)
    _planners.make_planner(back, "delan", planner_config("delan"), 1)
    assert seen[0] is back.planning_dynamics("ours"), "the planner plans with the planner model"
    assert seen[1] is back.dynamics["delan"], "a variant without a planner model plans with its trained one"


def test_save_trained_refuses_its_source_and_a_tampered_planner_file(tiny_models, tmp_path):
    source = tiny_models[1]
    trained = load_trained(source)
    with pytest.raises(ValueError, match="is the source folder"):
        save_trained(trained, source, source)
    trained.planner_dynamics["ours"] = copy.deepcopy(trained.dynamics["ours"])
    save_trained(trained, tmp_path / "out", source)
    with (tmp_path / "out" / "planner_ours.pt").open("ab") as f:
        f.write(b"x")
    with pytest.raises(ValueError, match="planner_ours.pt does not match its SHA-256"):
        load_trained(tmp_path / "out")


def test_finetune_dynamics_lowers_held_out_multistep_errors(tiny_models, tmp_path, capsys):
    script = load("scripts/finetune_dynamics.py")
    out = tmp_path / "ft"
    args = ["--checkpoint", str(tiny_models[1]), "--out", str(out), "--variants", "ours", "delan",
            "--num-envs", "4", "--steps", "24", "--test-terrains", "flat", "--test-envs", "2", "--test-steps", "20",
            "--train-steps", "30", "--ramp-steps", "10", "--rollout-horizon", "8", "--horizon", "6",
            "--lr", "1e-3", "--train-terrains", "flat", "--device", "cpu",
            "--rollouts", str(tmp_path / "rollouts.pt")]  # fmt: skip
    assert script.main(args) == 0
    for name in ("errors.csv", "errors.png", "summary.md", "models/card.json", "models/planner_ours.pt"):
        assert (out / name).is_file(), name
    rows = list(csv.DictReader((out / "errors.csv").open()))
    stages = {(v, s) for v in ("ours", "delan") for s in ("before", "after")}
    assert {(r["variant"], r["stage"]) for r in rows} == stages
    err = {(r["variant"], r["stage"]): float(r["state_h6"]) for r in rows}
    for v in ("ours", "delan"):
        assert err[(v, "after")] < err[(v, "before")], f"{v}: 6-step error {err[(v, 'before')]} -> {err[(v, 'after')]}"
    card = json.loads((out / "models" / "card.json").read_text())
    assert card["planner_dynamics"] == ["ours", "delan"]
    assert card["finetune"]["settings"]["rollout_horizon"] == 8 and card["finetune"]["windows"] > 0
    trained, base = load_trained(out / "models"), load_trained(tiny_models[1])
    assert states_equal(trained.dreamer, base.dreamer)
    assert states_equal(trained.dynamics["delan"], base.dynamics["delan"])
    assert not states_equal(trained.planning_dynamics("delan"), base.dynamics["delan"])

    # the same rollouts, read back, for another loss: the "before" rows are the first run's
    again = tmp_path / "ft_inverse"
    rerun = [again if a == str(out) else a for a in args] + ["--inverse-weight", "0.5", "--train-steps", "3"]
    assert script.main([str(a) for a in rerun]) == 0
    assert "rollouts: read from" in capsys.readouterr().out
    before = [r for r in csv.DictReader((again / "errors.csv").open()) if r["stage"] == "before"]
    assert before == [r for r in rows if r["stage"] == "before"]
    assert json.loads((again / "models" / "card.json").read_text())["finetune"]["settings"]["inverse_weight"] == 0.5
    other = [str(a) for a in rerun]
    other[other.index("--num-envs") + 1] = "3"
    with pytest.raises(SystemExit, match="recorded with other settings"):
        script.main(other)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--variants", "lnn_inverse"], "invalid choice: 'lnn_inverse'"),
        (["--rollout-horizon", "0"], "--rollout-horizon, --horizon and --train-steps must be >= 1"),
        (["--steps", "4"], "--steps must be >= --rollout-horizon"),
        (["--inverse-weight", "-1"], "--inverse-weight must be finite and >= 0"),
        (["--inverse-weight", "1", "--variants", "ours", "onn"], "onn has no inverse map"),
    ],
)
def test_finetune_dynamics_rejects_bad_arguments(extra, message, tmp_path, capsys):
    script = load("scripts/finetune_dynamics.py")
    with pytest.raises(SystemExit):
        script.main(["--out", str(tmp_path / "ft"), *extra])
    assert message in capsys.readouterr().err


def test_finetune_dynamics_rejects_an_unknown_terrain(tmp_path):
    script = load("scripts/finetune_dynamics.py")
    with pytest.raises(ValueError, match="unknown terrain 'moon'"):
        script.main(["--out", str(tmp_path / "ft"), "--train-terrains", "flat", "moon", "--device", "cpu"])
