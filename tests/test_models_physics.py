"""Physics test: on a NumPy-simulated polar (revolute-prismatic) arm, the Lagrangian variants trained
for a fixed small budget beat the opaque MLPs on held-out transitions, rollouts and torques.

Budget (same for every model): 256 training episodes of 12 steps (3072 transitions), MLPs
(64, 64) tanh, 600 Adam steps of 512 samples, lr 3e-3 (cosine). Held-out: 128 other episodes
starting inside the training box (``spread=0.8``). Margins were set from three seeds, where the
Lagrangian models were >= 4x better one-step, >= 2.7x at 10 steps and >= 2.3x on torques.
"""

from __future__ import annotations

import pytest
import torch

from pepc_warp.models.evaluation import as_dataset, rollout_errors, scored_state, torque_error, train_dynamics
from pepc_warp.models.onn import OnnConfig, OpaqueInverseDynamics
from pepc_warp.models.systems import PolarArm, simulate_episodes
from pepc_warp.models.variants import make_dynamics

LAGRANGIAN = ("lnn_forward", "delan", "lnn_inverse", "ours")
HIDDEN = (64, 64)
HORIZON = 10


@pytest.fixture(scope="module")
def results():
    system = PolarArm()
    train = as_dataset(simulate_episodes(system, 256, 12, seed=1))
    test = as_dataset(simulate_episodes(system, 128, 12, seed=2, spread=0.8))
    var = test["z"].reshape(-1, 4).var(0)
    q_test = test["z"].reshape(-1, 4)[:, :2]
    out = {}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for i, name in enumerate(("onn", "onn_inverse", *LAGRANGIAN, "com_lnn")):
            torch.manual_seed(i)
            if name == "onn_inverse":
                model = OpaqueInverseDynamics(OnnConfig(hidden=HIDDEN, nq=2, nu=2))
            else:
                extra = {"base_dims": 1} if name == "com_lnn" else {}
                model = make_dynamics(name, hidden=HIDDEN, nq=2, nu=2, dt=system.dt, **extra)
            losses = train_dynamics(model, train, steps=600, batch_size=512, lr=3e-3, seed=i)
            r = {"model": model, "losses": losses}
            if name != "onn_inverse":
                r["rollout"] = rollout_errors(model, test, HORIZON, normalize=scored_state(model, var[None])[0])
            if hasattr(model, "inverse"):
                r["torque"] = torque_error(model, test)[0]
            if hasattr(model, "mass_matrix"):
                with torch.no_grad():
                    r["M"] = model.mass_matrix(q_test)
                r["M_true"] = torch.as_tensor(system.mass_matrix(q_test.double().numpy()), dtype=torch.float32)
            out[name] = r
    finally:
        torch.set_num_threads(threads)
    return out


def test_training_reduces_the_loss(results):
    for name, r in results.items():
        first, last = sum(r["losses"][:10]) / 10, sum(r["losses"][-10:]) / 10
        # com_lnn sees only (theta, theta_dot): r is hidden from it, so its loss has a floor
        factor = 0.5 if name == "com_lnn" else 0.1
        assert last < factor * first, f"{name}: loss {first:.3g} -> {last:.3g}"


@pytest.mark.parametrize("name", LAGRANGIAN)
def test_lagrangian_one_step_and_rollout_beat_onn(results, name):
    lag, onn = results[name]["rollout"], results["onn"]["rollout"]
    assert torch.isfinite(lag).all()
    assert lag[0] < 0.5 * onn[0], f"one-step: {name} {lag[0]:.3g} vs onn {onn[0]:.3g}"
    assert lag[-1] < 0.6 * onn[-1], f"{HORIZON}-step: {name} {lag[-1]:.3g} vs onn {onn[-1]:.3g}"
    # the error grows slower: its increase over the one-step error is smaller at every horizon
    assert (lag[1:] - lag[0] < 0.7 * (onn[1:] - onn[0])).all(), f"{name} {lag} vs onn {onn}"


@pytest.mark.parametrize("name", LAGRANGIAN)
def test_lagrangian_inverse_torques_beat_opaque_inverse(results, name):
    lag, onn = results[name]["torque"], results["onn_inverse"]["torque"]
    assert lag < 0.6 * onn, f"torque MSE: {name} {lag:.3g} vs onn_inverse {onn:.3g}"


@pytest.mark.parametrize("name", LAGRANGIAN)
def test_learned_mass_matrix_is_spd_and_close_to_the_true_one(results, name):
    M, M_true = results[name]["M"], results[name]["M_true"]
    torch.testing.assert_close(M, M.transpose(-1, -2))
    assert torch.linalg.eigvalsh(M).min() > 0
    rel = ((M - M_true).norm(dim=(1, 2)) / M_true.norm(dim=(1, 2))).mean()
    assert rel < 0.1, f"{name}: mean relative error of M {rel:.3g}"


def test_com_lnn_learns_its_reduced_state(results):
    r = results["com_lnn"]["rollout"]
    assert torch.isfinite(r).all() and r[0] < 0.01  # normalised MSE on (theta, theta_dot)
