"""Multi-step training (:mod:`pepc_warp.models.multistep`): the rollout loss and its training loop."""

import numpy as np
import pytest
import torch

from pepc_warp.evaluation import prediction_errors
from pepc_warp.evaluation.prediction import windows
from pepc_warp.models.frames import from_heading_frame, to_heading_frame
from pepc_warp.models.multistep import ramped_horizon, rollout_loss, train_dynamics_rollouts
from pepc_warp.models.variants import make_dynamics

NZ, NU = 36, 12


def teacher_log(steps: int, robots: int, seed: int) -> dict:
    """Rollouts (T, robots, ...) of a fixed random stable linear system under random torques, stepped
    in each state's heading frame, with one reset flagged in the middle of robot 0's log."""
    gen = torch.Generator().manual_seed(1234)  # the same system for every log
    A = -0.5 * torch.eye(NZ) + 0.1 * torch.randn(NZ, NZ, generator=gen)
    B = 0.3 * torch.randn(NZ, NU, generator=gen)
    gen = torch.Generator().manual_seed(seed)
    z = 0.3 * torch.randn(robots, NZ, generator=gen)
    log = {k: [] for k in ("z", "u", "z_next", "done")}
    for t in range(steps):
        u = torch.randn(robots, NU, generator=gen)
        zh = to_heading_frame(z, z)
        z_next = from_heading_frame(zh + 0.05 * (zh @ A.T + u @ B.T), z)
        done = torch.zeros(robots)
        if t == steps // 2:
            done[0] = 1.0
        for k, v in zip(log, (z, u, z_next, done), strict=True):
            log[k].append(v)
        z = z_next
    return {k: torch.stack(v) for k, v in log.items()}


def test_one_step_rollout_loss_is_the_one_step_loss():
    log = teacher_log(10, 6, seed=1)
    z0, us, truth = windows(log, 1)
    model = make_dynamics("delan", hidden=(8,))
    model.fit_normalization(z0, us[:, 0], truth[:, 0])
    one_step = model.loss({"z": z0, "torques": us[:, 0], "z_next": truth[:, 0]})
    torch.testing.assert_close(rollout_loss(model, z0, us, truth), one_step, rtol=1e-5, atol=0)


def test_windows_skip_the_reset_and_training_beats_the_untrained_model():
    seed = int(np.random.default_rng().integers(1 << 30))
    train, test = teacher_log(40, 32, seed), teacher_log(40, 8, seed + 1)
    z0, us, truth = windows(train, 8)
    assert z0.shape[0] == 31 * 33 + (33 - 8)  # robot 0 loses the 8 windows across its reset
    torch.manual_seed(seed)
    student = make_dynamics("onn", hidden=(32, 32))
    losses = train_dynamics_rollouts(student, z0, us, truth, steps=300, batch_size=64, lr=3e-3, seed=seed)
    assert np.mean(losses[-20:]) < 0.5 * np.mean(losses[:5])
    untrained = make_dynamics("onn", hidden=(32, 32))
    untrained.fit_normalization(z0, us[:, 0], truth[:, 0])
    errors = prediction_errors({"student": student, "untrained": untrained}, {k: v.numpy() for k, v in test.items()}, 8)
    assert errors["student"]["state"][-1] < 0.5 * errors["untrained"]["state"][-1]  # held out, 8 steps


def test_bad_input_is_refused():
    z0, us, truth = windows(teacher_log(12, 2, seed=0), 4)
    model = make_dynamics("onn", hidden=(8,))
    with pytest.raises(ValueError, match="us \\(W, H, nu\\)"):
        rollout_loss(model, z0, us[:, 0], truth)
    with pytest.raises(ValueError, match="does not predict the whole state"):
        rollout_loss(make_dynamics("com_lnn", hidden=(8,)), z0, us, truth)
    bad = truth.clone()
    bad[0, 1, 3] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        train_dynamics_rollouts(model, z0, us, bad, steps=1)
    with pytest.raises(ValueError, match="steps and batch_size"):
        train_dynamics_rollouts(model, z0, us, truth, steps=0)


def test_ramped_horizon_grows_from_one_step():
    assert [ramped_horizon(i, 16, 10) for i in (0, 1, 5, 9, 10, 100)] == [1, 2, 8, 14, 16, 16]
    assert ramped_horizon(0, 16, 0) == 16 and ramped_horizon(3, 1, 10) == 1
