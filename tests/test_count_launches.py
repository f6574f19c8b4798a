"""The launch counter runs on the CPU and sees the evaluation's launch cuts."""

from __future__ import annotations

from _scripts import load

SCRIPT = "benchmarks/count_launches.py"


def test_counts_one_evaluation(capsys):
    script = load(SCRIPT)
    assert script.main(["--hidden", "16", "16", "--horizon", "3", "--robots", "2"]) == 0
    out = capsys.readouterr().out.split("launches of one evaluation: ")[1]  # (after Warp's module messages)
    rows = [line.split() for line in out.splitlines()[1:]]
    lines = {r[1]: int(r[0]) for r in rows if len(r) == 2 and r[0].isdigit()}
    # one returns kernel with both heads (and, on this cuBLAS path, the last hidden layers' bias and
    # activation: two forward epilogues fewer), one kernel for the torques and the reward's first
    # layer, F with every input and its samples; no conversion copies
    assert lines["warp:feature_returns_kernel"] == 1 and lines["warp:head_torque_layer_kernel"] == 1
    assert "warp:torque_layer_kernel" not in lines and "warp:inverse_head_kernel" not in lines
    # the potential, force and value networks' two hidden layers and the reward's second, less the two pending
    assert lines["warp:forward_epilogue_vec8h_kernel"] == 5
    assert lines["warp:inverse_points_kernel"] == 1 and "torch.copy_" not in lines
    assert "warp:forward_epilogue_flat_kernel" not in lines  # the reward's state part: a bare product
    assert "warp:sample_kernel" not in lines  # F draws the samples
    assert "warp:lagrangian_inputs_kernel" not in lines and "warp:reward_inputs_kernel" not in lines
    assert sum(lines.values()) == int(out.split()[0])


def test_counts_one_control_step_by_stage(capsys):
    """With --step the counter also splits one whole control step by stage: the stages add up to
    the total, and the evaluations to the iterations times one evaluation's count."""
    script = load(SCRIPT)
    assert script.main(["--hidden", "16", "16", "--horizon", "3", "--robots", "2", "--step"]) == 0
    text = capsys.readouterr().out
    one = int(text.split("launches of one evaluation: ")[1].split()[0])
    out = text.split("launches of one control step: ")[1]
    total, iterations = int(out.split()[0]), int(out.split("(")[1].split()[0])
    stages = {}
    for line in out.splitlines()[1:]:
        n, rest = line.split(None, 1)
        stages[rest.split(":")[0]] = int(n)
    assert set(stages) == {"other", "dreamer_rollout", "sample_and_evaluate", "refit", "command"}
    assert sum(stages.values()) == total
    assert stages["sample_and_evaluate"] == iterations * one
