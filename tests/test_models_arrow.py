"""The arrow-shaped mass matrix (``LagrangianConfig.mass="arrow"``): coupling, capture safety, learning.

Its terms, SPD contract, g(f(z, u)) = u and eq. 3 are checked beside the other structures in
``test_models_derivatives.py``; here what sets it apart from ``"diagonal"``.
"""

from __future__ import annotations

import pytest
import torch

from pepc_warp.models._checks import set_finite_checks
from pepc_warp.models.lagrangian import LagrangianConfig, LagrangianDynamics
from pepc_warp.planning.networks import PlannerNetworks

from _host_sync import HostSyncSpy

DT = torch.float64


def _model(mass: str, nq: int = 18, nu: int = 12, hidden=(24, 24), seed: int = 0, dtype=DT) -> LagrangianDynamics:
    torch.manual_seed(seed)
    return LagrangianDynamics(LagrangianConfig(mass=mass, hidden=hidden, nq=nq, nu=nu)).to(dtype)


def test_joint_torques_move_the_base_only_with_coupling():
    """Diagonal M: ``M^-1 B u`` is zero on the root rows, so a torque cannot move the base within a
    step. Arrow M couples them, and its solve through the Schur complement equals the dense solve."""
    seed = int(torch.randint(1 << 30, ()))
    gen = torch.Generator().manual_seed(seed)
    q = torch.randn(16, 18, generator=gen, dtype=DT)
    qd = torch.randn(16, 18, generator=gen, dtype=DT)
    u = 10 * torch.randn(16, 12, generator=gen, dtype=DT)
    for mass, coupled in (("diagonal", False), ("arrow", True)):
        m = _model(mass, seed=seed)
        effect = m.forward_accel(q, qd, u) - m.forward_accel(q, qd, torch.zeros_like(u))
        root = effect[:, :6].abs().max()
        assert (root > 1e-3) if coupled else (root == 0), (mass, float(root))
        M = m.mass_matrix(q)
        direct = torch.linalg.solve(M, m.actuation(u)[..., None])[..., 0]
        torch.testing.assert_close(effect, direct, atol=1e-9, rtol=1e-9)


def test_arrow_costs_fewer_mass_outputs_than_full():
    sizes = {mass: _model(mass, hidden=(8,)).mass_net.layers[-1].out_features for mass in ("diagonal", "arrow", "full")}
    assert sizes == {"diagonal": 18, "arrow": 18 + 15 + 72, "full": 18 + 153}


def test_without_unactuated_coordinates_arrow_is_diagonal():
    m = _model("arrow", nq=4, nu=4)
    q = torch.randn(5, 4, dtype=DT)
    M = m.mass_matrix(q)
    torch.testing.assert_close(M, torch.diag_embed(torch.diagonal(M, dim1=-2, dim2=-1)), atol=0, rtol=0)
    u = torch.randn(5, 4, dtype=DT)
    qdd = m.forward_accel(q, torch.zeros_like(q), u)
    torch.testing.assert_close(m.inverse(q, torch.zeros_like(q), qdd), u, atol=1e-9, rtol=1e-9)


def test_the_arrow_step_reads_nothing_back():
    m = _model("arrow", dtype=torch.float32)
    z, u = torch.randn(8, 36), torch.randn(8, 12)
    spy = HostSyncSpy()
    set_finite_checks(False)  # as during a capture
    try:
        with spy, torch.no_grad():
            z_next = m.step(z, u)
    finally:
        set_finite_checks(True)
    assert spy.ops == [] and bool(torch.isfinite(z_next).all())


def test_the_warp_planners_refuse_an_arrow_model():
    m = _model("arrow", hidden=(8,), dtype=torch.float32)
    with pytest.raises(ValueError, match="full or a diagonal mass matrix.*'arrow'"):
        PlannerNetworks.from_models(m, None, None, None)


def _fit(model: LagrangianDynamics, data: dict, steps: int) -> LagrangianDynamics:
    model.fit_normalization(data["z"], data["torques"], data["z_next"])
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(steps):
        opt.zero_grad()
        model.loss(data).backward()
        opt.step()
    return model


def test_arrow_learns_coupled_dynamics_that_diagonal_cannot():
    """Data from a random arrow-M system (2 unactuated of 5): an arrow student beats a diagonal one on
    held-out next states, since only it lets the torques move the unactuated coordinates."""
    seed = int(torch.randint(1 << 30, ()))
    teacher = _model("arrow", nq=5, nu=3, hidden=(16, 16), seed=seed, dtype=torch.float32)
    with torch.no_grad():  # a strong root-joint coupling: W well away from zero
        teacher.mass_net.layers[-1].bias[5 + 1 :].normal_(0.0, 1.0)
    gen = torch.Generator().manual_seed(seed)

    def batch(n):
        z, u = torch.randn(n, 10, generator=gen), 3 * torch.randn(n, 3, generator=gen)
        with torch.no_grad():
            return {"z": z, "torques": u, "z_next": teacher.step(z, u)}

    train, test = batch(512), batch(512)
    errors = {}
    for mass in ("diagonal", "arrow"):
        student = _fit(_model(mass, nq=5, nu=3, hidden=(32, 32), seed=seed + 1, dtype=torch.float32), train, 60)
        with torch.no_grad():
            errors[mass] = float(((student.step(test["z"], test["torques"]) - test["z_next"]) / student.z_scale)
                                 .pow(2).mean())  # fmt: skip
    assert errors["arrow"] < 0.2 * errors["diagonal"], errors  # seen: 0.03-0.05x over 5 seeds
