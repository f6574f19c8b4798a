"""The forward step (:mod:`~pepc_warp.kernels.forward_dynamics`: mass-matrix solves in registers or
by block, in place, with work beside the solve) against an autodiff float64 reference."""

import pytest
import torch
import warp as wp
from lagrangian_cases import DEV, ROWS, TOL, f32, random_setup, random_state, rel_err, rounded

from pepc_warp.kernels.forward_dynamics import forward_step
from pepc_warp.planning import reference as ref


@pytest.fixture(scope="module", params=["full", "diagonal"])
def setup(request):
    return random_setup(request.param)


def assert_reference_step(nets, q, qd, u, q_out: wp.array, qd_out: wp.array) -> None:
    """``(q_out, qd_out)`` is the float64 reference's forward step from ``(q, qd)`` under ``u``."""
    q_ref, qd_ref = ref.forward_step(nets, q, qd, u)
    assert rel_err(q_out.numpy(), q_ref.detach()) < TOL
    assert rel_err(qd_out.numpy(), qd_ref.detach()) < TOL


@pytest.mark.parametrize("solve", ["thread", "block"])
def test_forward_step_inverts_inverse(setup, solve):
    nets, ws = setup
    q, qd = random_state(3)
    u = rounded(torch.randn(ROWS, 12, dtype=torch.float64) * 5.0)
    q_out, qd_out = (
        wp.zeros((ROWS, 18), dtype=float, device=DEV),
        wp.zeros((ROWS, 18), dtype=float, device=DEV),
    )
    qdd = forward_step(ws, f32(q), f32(qd), f32(u), nets.dt, q_out, qd_out, solve=solve).numpy()
    qdd_ref = ref.forward_accel(nets, q, qd, u).detach()
    assert rel_err(qdd, qdd_ref) < TOL
    assert_reference_step(nets, q, qd, u, q_out, qd_out)
    # the forward map's acceleration has zero root force under the inverse map
    tau = ref.inverse_dynamics(nets, q, qd, torch.as_tensor(qdd, dtype=torch.float64)).detach()
    assert tau[:, :6].abs().max() < 1e-3 * tau.abs().max()
    assert rel_err(tau[:, 6:], u) < 1e-3


@pytest.mark.parametrize("solve", ["thread", "block"])
def test_forward_step_in_place(setup, solve):
    nets, ws = setup
    q, qd = random_state(4)
    u = rounded(torch.randn(ROWS, 12, dtype=torch.float64))
    qa, qda = f32(q), f32(qd)
    forward_step(ws, qa, qda, f32(u), nets.dt, qa, qda, solve=solve)
    assert_reference_step(nets, q, qd, u, qa, qda)


def test_forward_step_runs_beside_before_the_solve(setup):
    """``beside`` fills the torques the solve uses (here: copies them in); same step as given u."""
    nets, ws = setup
    q, qd = random_state(6)
    u = rounded(torch.randn(ROWS, 12, dtype=torch.float64) * 2.0)
    u_src, u_buf = f32(u), wp.zeros((ROWS, 12), dtype=float, device=DEV)
    calls = []

    def beside():
        calls.append(1)
        wp.copy(u_buf, u_src)

    qa, qda = f32(q), f32(qd)
    forward_step(ws, qa, qda, u_buf, nets.dt, qa, qda, beside=beside)
    assert calls == [1]
    assert_reference_step(nets, q, qd, u, qa, qda)


def test_forward_step_rejects_unknown_solve(setup):
    nets, ws = setup
    q, qd = random_state(6)
    with pytest.raises(ValueError, match="solve must be one of"):
        forward_step(ws, f32(q), f32(qd), f32(torch.zeros(ROWS, 12)), nets.dt, f32(q), f32(qd), solve="lu")
