"""Multi-step training (:mod:`pepc_warp.models.multistep`): the rollout loss and its training loop."""

import numpy as np
import pytest
import torch

from pepc_warp.evaluation import prediction_errors
from pepc_warp.evaluation.prediction import windows
from pepc_warp.models.frames import from_heading_frame, to_heading_frame
from pepc_warp.models.lagrangian import LagrangianConfig, LagrangianDynamics
from pepc_warp.models.multistep import ramped_horizon, rollout_loss, train_dynamics_rollouts, window_inverse_loss
from pepc_warp.models.variants import make_dynamics

NZ, NU = 36, 12


def heading_frame_log(step, steps: int, robots: int, seed: int, reset_at: int | None = None) -> dict:
    """Rollouts (T, robots, ...) of ``step(zh, u) -> zh_next`` under random torques, stepped in each
    state's heading frame; robot 0's transition ``reset_at`` is flagged done (None: no reset)."""
    gen = torch.Generator().manual_seed(seed)
    z = 0.3 * torch.randn(robots, NZ, generator=gen)
    log = {k: [] for k in ("z", "u", "z_next", "done")}
    for t in range(steps):
        u = torch.randn(robots, NU, generator=gen)
        z_next = from_heading_frame(step(to_heading_frame(z, z), u), z)
        done = torch.zeros(robots)
        if t == reset_at:
            done[0] = 1.0
        for k, v in zip(log, (z, u, z_next, done), strict=True):
            log[k].append(v)
        z = z_next
    return {k: torch.stack(v) for k, v in log.items()}


def teacher_log(steps: int, robots: int, seed: int) -> dict:
    """Rollouts of a fixed random stable linear system, with one reset flagged in the middle of robot
    0's log (:func:`heading_frame_log`)."""
    gen = torch.Generator().manual_seed(1234)  # the same system for every log
    A = -0.5 * torch.eye(NZ) + 0.1 * torch.randn(NZ, NZ, generator=gen)
    B = 0.3 * torch.randn(NZ, NU, generator=gen)
    return heading_frame_log(lambda zh, u: zh + 0.05 * (zh @ A.T + u @ B.T), steps, robots, seed, steps // 2)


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
    with pytest.raises(ValueError, match="needs a model with an inverse map"):
        train_dynamics_rollouts(model, z0, us, truth, steps=1, inverse_weight=1.0)
    with pytest.raises(ValueError, match="inverse_weight must be finite"):
        train_dynamics_rollouts(make_dynamics("delan", hidden=(8,)), z0, us, truth, steps=1, inverse_weight=-1.0)
    with pytest.raises(ValueError, match="has no inverse map"):
        window_inverse_loss(model, z0, us, truth)


def test_ramped_horizon_grows_from_one_step():
    assert [ramped_horizon(i, 16, 10) for i in (0, 1, 5, 9, 10, 100)] == [1, 2, 8, 14, 16, 16]
    assert ramped_horizon(0, 16, 0) == 16 and ramped_horizon(3, 1, 10) == 1


def test_inverse_loss_is_the_inverse_objective_on_each_window_step():
    """``inverse_loss`` of a forward-trained model is the ``"inverse"`` objective's loss with the same
    weights, and ``window_inverse_loss`` is its mean over the windows' transitions, each in the heading
    frame of its start."""
    log = teacher_log(12, 4, seed=int(np.random.default_rng().integers(1 << 30)))
    z0, us, truth = windows(log, 3)
    forward = LagrangianDynamics(LagrangianConfig(mass="diagonal", hidden=(8,)))
    inverse = LagrangianDynamics(LagrangianConfig(mass="diagonal", hidden=(8,), objective="inverse"))
    forward.fit_normalization(z0, us[:, 0], truth[:, 0])
    inverse.load_state_dict(forward.state_dict())
    starts = torch.cat([z0[:, None], truth[:, :-1]], dim=1)
    z, z_next = to_heading_frame(starts, starts).flatten(0, 1), to_heading_frame(truth, starts).flatten(0, 1)
    batch = {"z": z, "torques": us.flatten(0, 1), "z_next": z_next}
    torch.testing.assert_close(forward.inverse_loss(z, batch["torques"], z_next).mean(), inverse.loss(batch))
    torch.testing.assert_close(window_inverse_loss(forward, z0, us, truth), inverse.loss(batch))
    with pytest.raises(ValueError, match="u"):
        forward.inverse_loss(z, us.flatten(0, 1)[:, :5], z_next)


def mechanical_log(steps: int, robots: int, seed: int) -> dict:
    """Rollouts of a random linear mechanical system stepped as eq. 3 (semi-implicit Euler at 20 ms) in
    each state's heading frame, the torques acting on the 12 joint accelerations only: data that a
    diagonal-M Lagrangian model can fit with its forward and its inverse map at once."""
    gen = torch.Generator().manual_seed(4321)
    nq = NZ // 2
    A = torch.cat([-4.0 * torch.eye(nq), -1.0 * torch.eye(nq)], dim=1) + 0.3 * torch.randn(nq, NZ, generator=gen)
    gain = 2.0 + torch.rand(NU, generator=gen)  # joint acceleration per unit torque, M^-1 = diag(gain)

    def step(zh: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        qddot = zh @ A.T + torch.cat([torch.zeros(u.shape[0], nq - NU), gain * u], dim=1)
        qdot = zh[:, nq:] + 0.02 * qddot
        return torch.cat([zh[:, :nq] + 0.02 * qdot, qdot], dim=1)

    return heading_frame_log(step, steps, robots, seed)


def fine_tuned(start, z0, us, truth, weight: float, seed: int):
    """A copy of ``start`` after 200 Adam steps of rollout training with the joint-torque inverse term
    at ``weight`` (the fine-tune script's default: no root term)."""
    model = make_dynamics("delan", hidden=(32, 32))
    model.load_state_dict(start.state_dict())
    train_dynamics_rollouts(model, z0, us, truth, steps=200, batch_size=64, lr=3e-3, seed=seed,
                            fit_normalization=False, inverse_weight=weight, inverse_root_weight=0.0)  # fmt: skip
    return model


@pytest.mark.parametrize("data", ["linear", "mechanical"])
def test_inverse_weight_keeps_the_inverse_map_while_the_rollouts_train(data):
    """The same rollout training with and without the inverse term, from the same weights. On data that
    a diagonal-M model cannot fit both ways (the linear teacher), the rollouts alone drive the inverse
    map far from the recorded torques and the term holds it; on data it can (the mechanical system),
    the term costs the rollouts nothing they need: they still train, and the inverse map is no worse."""
    seed = int(np.random.default_rng().integers(1 << 30))
    log = teacher_log if data == "linear" else mechanical_log
    z0, us, truth = windows(log(40, 32, seed), 4)
    t0, tu, tt = windows(log(40, 8, seed + 1), 4)
    torch.manual_seed(seed)
    start = make_dynamics("delan", hidden=(32, 32))
    start.fit_normalization(z0, us[:, 0], truth[:, 0])
    weight = 0.1 if data == "linear" else 1.0
    models = {w: fine_tuned(start, z0, us, truth, w, seed) for w in (0.0, weight)}
    with torch.no_grad():
        inverse = {w: float(window_inverse_loss(m, t0, tu, tt, root_weight=0.0)) for w, m in models.items()}
        rollout = {w: float(rollout_loss(m, t0, tu, tt)) for w, m in models.items()}
        untrained = (
            float(window_inverse_loss(start, t0, tu, tt, root_weight=0.0)),
            float(rollout_loss(start, t0, tu, tt)),
        )
    if data == "linear":
        assert inverse[0.0] > 3.0 * untrained[0], (inverse, untrained)  # the drift the term is for
        assert inverse[weight] < 0.1 * inverse[0.0] and inverse[weight] < untrained[0], (inverse, untrained)
    else:  # "no worse" up to the seed-to-seed spread (with/without: 0.65-0.93 over 36 seeds, once 1.07 in CI)
        assert inverse[weight] < 1.2 * inverse[0.0] and inverse[weight] < 0.1 * untrained[0], (inverse, untrained)
        assert rollout[weight] < 0.5 * untrained[1] and rollout[0.0] < 0.5 * untrained[1], (rollout, untrained)
