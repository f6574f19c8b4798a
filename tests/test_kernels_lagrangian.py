"""Lagrangian dynamics kernels (:mod:`~pepc_warp.kernels.lagrangian`'s terms and inverse dynamics;
:mod:`~pepc_warp.kernels.forward_dynamics`'s step where the models' code or the cuBLAS path is
compared, the rest in ``test_kernels_forward_dynamics.py``) against an autodiff float64 reference
(and the models' own code)."""

import numpy as np
import pytest
import torch
import warp as wp
from lagrangian_cases import DEV, ROWS, TOL, f32, random_setup, random_state, rel_err, rounded

from pepc_warp.kernels.forward_dynamics import forward_step
from pepc_warp.kernels.fused_mlp import FusedShape
from pepc_warp.kernels.lagrangian import (
    LagrangianWorkspace,
    inverse_dynamics,
    lagrangian_inputs_kernel,
    lagrangian_terms,
)
from pepc_warp.planning import random_networks, warp_networks
from pepc_warp.planning import reference as ref


@pytest.fixture(scope="module", params=["full", "diagonal"])
def setup(request):
    return random_setup(request.param)


def test_terms_match_autodiff(setup):
    nets, ws = setup
    q, qd = random_state(1)
    lagrangian_terms(ws, f32(q), f32(qd))
    M, c, G, H = ref.dynamics_terms(nets, q, qd)
    mass_std = nets.mass_net.in_std.numpy()
    c_w = ws.mdv.numpy() - ws.gk.numpy() * ws.gk_scale.numpy()[:, None] / mass_std
    G_w = ws.gv.numpy() / nets.potential_net.in_std.numpy()
    assert rel_err(c_w, c.detach()) < TOL
    assert rel_err(G_w, G.detach()) < TOL
    assert rel_err(ws.h.numpy(), H.detach()) < TOL


def test_inverse_dynamics(setup):
    nets, ws = setup
    q, qd = random_state(2)
    qdd = rounded(torch.randn(ROWS, 18, dtype=torch.float64) * 3.0)
    tau = inverse_dynamics(ws, f32(q), f32(qd), f32(qdd)).numpy()
    tau_ref = ref.inverse_dynamics(nets, q, qd, qdd).detach()
    assert rel_err(tau, tau_ref) < TOL


def test_inverse_dynamics_reads_the_callers_inputs(setup):
    """With ``inputs_ready`` the networks read the inputs the caller wrote (here: zeros, then the
    right ones), not their own."""
    nets, ws = setup
    q, qd = random_state(7)
    qdd = rounded(torch.randn(ROWS, 18, dtype=torch.float64) * 3.0)
    tau_ref = ref.inverse_dynamics(nets, q, qd, qdd).detach().numpy()
    inputs = ws.point_inputs(ROWS, "float32")
    for a in inputs:
        a.zero_()
    tau_zero = inverse_dynamics(ws, f32(q), f32(qd), f32(qdd), inputs_ready=True).numpy().copy()
    assert rel_err(tau_zero, tau_ref) > 1e-2
    wp.launch(lagrangian_inputs_kernel, dim=(ROWS, 18), inputs=[f32(q), f32(qd), ws.stats], outputs=list(inputs),
              device=DEV)  # fmt: skip
    assert rel_err(inverse_dynamics(ws, f32(q), f32(qd), f32(qdd), inputs_ready=True).numpy(), tau_ref) < TOL


@pytest.mark.parametrize("variant", ["lnn_forward", "delan"])
def test_matches_models_lagrangian(variant):
    """Weights loaded from ``pepc_warp.models`` reproduce its ``inverse`` and its ``step``."""
    variants = pytest.importorskip("pepc_warp.models.variants")
    torch.manual_seed(11)
    dyn = variants.make_dynamics(variant, hidden=(24, 20), activation="tanh").double()
    with torch.no_grad():  # leave the M ~ I initialisation: make the mass network vary with q
        for lin in dyn.mass_net.layers:
            lin.weight.mul_(3.0)
    nets = random_networks(hidden=(8,), mass_kind=dyn.cfg.mass, seed=0)
    from pepc_warp.planning import PlannerNetworks

    nets = PlannerNetworks.from_models(dyn, nets.policy_net, nets.reward_net, nets.value_net)
    wn = warp_networks(nets, DEV)
    ws = LagrangianWorkspace(wn.dynamics, ROWS, DEV)
    q, qd = random_state(6)
    qdd = rounded(torch.randn(ROWS, 18, dtype=torch.float64))
    with torch.no_grad():
        tau_model = dyn.inverse(q, qd, qdd)
    tau = inverse_dynamics(ws, f32(q), f32(qd), f32(qdd)).numpy()
    assert rel_err(tau, tau_model) < TOL
    # and the independent autodiff reference agrees with the models' analytic derivatives
    assert rel_err(ref.inverse_dynamics(nets.to(torch.float64), q, qd, qdd).detach(), tau_model) < 1e-9
    # forward map: the scaled mass network above makes M too ill-conditioned for a float32
    # Cholesky at 1e-4, so compare on the model as initialised (M near I)
    torch.manual_seed(12)
    dyn = variants.make_dynamics(variant, hidden=(24, 20), activation="tanh").double()
    nets = PlannerNetworks.from_models(dyn, nets.policy_net, nets.reward_net, nets.value_net)
    ws = LagrangianWorkspace(warp_networks(nets, DEV).dynamics, ROWS, DEV)
    u = rounded(torch.randn(ROWS, 12, dtype=torch.float64))
    q_out, qd_out = (
        wp.zeros((ROWS, 18), dtype=float, device=DEV),
        wp.zeros((ROWS, 18), dtype=float, device=DEV),
    )
    forward_step(ws, f32(q), f32(qd), f32(u), nets.dt, q_out, qd_out)
    with torch.no_grad():
        z_next = dyn.step(torch.cat([q, qd], -1), u)
    assert rel_err(np.concatenate([q_out.numpy(), qd_out.numpy()], -1), z_next) < TOL


def test_rejects_wrong_networks():
    nets = random_networks(hidden=(8,), mass_kind="full", seed=0)
    import dataclasses

    bad = dataclasses.replace(nets, mass_kind="diagonal")
    with pytest.raises(ValueError):
        warp_networks(bad, DEV)


@pytest.mark.parametrize("mass_kind", ["full", "diagonal"])
def test_large_batches_on_cublas(mass_kind):
    """Batches above the SIMT size run their products on cuBLAS and match the reference."""
    from pepc_warp.kernels.mlp import SMALL_BATCH_ROWS

    rows = SMALL_BATCH_ROWS + 31
    nets = random_networks(hidden=(24, 20), mass_kind=mass_kind, activation="tanh", seed=9)
    n64 = nets.to(torch.float64)
    ws = LagrangianWorkspace(warp_networks(nets, DEV).dynamics, rows, DEV)
    g = torch.Generator().manual_seed(21)
    q = rounded(0.5 * torch.randn(rows, 18, generator=g, dtype=torch.float64))
    qd = rounded(torch.randn(rows, 18, generator=g, dtype=torch.float64))
    qdd = rounded(3.0 * torch.randn(rows, 18, generator=g, dtype=torch.float64))
    tau = inverse_dynamics(ws, f32(q), f32(qd), f32(qdd)).numpy()
    assert rel_err(tau, ref.inverse_dynamics(n64, q, qd, qdd).detach()) < TOL
    u = rounded(torch.randn(rows, 12, generator=g, dtype=torch.float64))
    q_out, qd_out = wp.zeros((rows, 18), dtype=float, device=DEV), wp.zeros((rows, 18), dtype=float, device=DEV)
    forward_step(ws, f32(q), f32(qd), f32(u), nets.dt, q_out, qd_out)
    q_ref, qd_ref = ref.forward_step(n64, q, qd, u)
    assert rel_err(q_out.numpy(), q_ref.detach()) < TOL
    assert rel_err(qd_out.numpy(), qd_ref.detach()) < TOL


@pytest.mark.parametrize("mass_kind", ["full", "diagonal"])
def test_float16_cublas_terms_within_half_precision(mass_kind):
    """float16 on cuBLAS (hidden activations, tangents and adjoints stored in half) gives the
    inverse dynamics within half precision of float64, and differs from float32."""
    from pepc_warp.kernels.mlp import SMALL_BATCH_ROWS

    rows = SMALL_BATCH_ROWS + 9
    nets = random_networks(hidden=(32, 24), mass_kind=mass_kind, activation="tanh", seed=12)
    n64 = nets.to(torch.float64)
    ws = LagrangianWorkspace(warp_networks(nets, DEV).dynamics, rows, DEV)
    g = torch.Generator().manual_seed(8)
    q = rounded(0.5 * torch.randn(rows, 18, generator=g, dtype=torch.float64))
    qd = rounded(torch.randn(rows, 18, generator=g, dtype=torch.float64))
    qdd = rounded(3.0 * torch.randn(rows, 18, generator=g, dtype=torch.float64))
    tau_ref = ref.inverse_dynamics(n64, q, qd, qdd).detach()
    tau32 = inverse_dynamics(ws, f32(q), f32(qd), f32(qdd), precision="float32").numpy().copy()
    tau16 = inverse_dynamics(ws, f32(q), f32(qd), f32(qdd), precision="float16").numpy()
    assert rel_err(tau32, tau_ref) < TOL
    assert 1e-5 < rel_err(tau16, tau_ref) < 1e-2


def test_float16_survives_fast_joints():
    """The adjoint seed of K grows with |qdot|^2; scaled by a power of two per point (exact in
    float32), the float16 reverse pass stays finite and within half precision at 300 rad/s
    (unscaled, the seed overflows half there)."""
    from pepc_warp.kernels.mlp import SMALL_BATCH_ROWS

    rows = SMALL_BATCH_ROWS + 5
    nets = random_networks(hidden=(32, 24), mass_kind="full", activation="tanh", seed=4)
    n64 = nets.to(torch.float64)
    ws = LagrangianWorkspace(warp_networks(nets, DEV).dynamics, rows, DEV)
    g = torch.Generator().manual_seed(6)
    q = rounded(0.5 * torch.randn(rows, 18, generator=g, dtype=torch.float64))
    qd = rounded(300.0 * torch.randn(rows, 18, generator=g, dtype=torch.float64))
    qdd = rounded(100.0 * torch.randn(rows, 18, generator=g, dtype=torch.float64))
    tau_ref = ref.inverse_dynamics(n64, q, qd, qdd).detach()
    tau32 = inverse_dynamics(ws, f32(q), f32(qd), f32(qdd), precision="float32").numpy().copy()
    scale = ws.gk_scale.numpy().copy()
    tau16 = inverse_dynamics(ws, f32(q), f32(qd), f32(qdd), precision="float16").numpy()
    assert rel_err(tau32, tau_ref) < TOL
    assert np.isfinite(tau16).all() and rel_err(tau16, tau_ref) < 1e-2
    assert np.all(scale >= 1.0 + (qd.numpy() ** 2).sum(1) - 1e-3) and np.all(np.log2(scale) % 1 == 0)


FUSED = FusedShape(16, 16, 64)
"""Tile shape of the fused-path tests (the planner tests' too, so that they share kernels)."""


@pytest.mark.parametrize("mass_kind", ["full", "diagonal"])
def test_fused_terms_within_half_precision(mass_kind):
    """The fused kernels (float16 activations in shared memory) give every term, the inverse
    dynamics and the forward step within half precision of float64, and differ from float32;
    the padding of their arrays stays zero."""
    rows = 37  # a partial last block
    nets = random_networks(hidden=(16, 16), mass_kind=mass_kind, activation="tanh", seed=12)
    n64 = nets.to(torch.float64)
    wn = warp_networks(nets, DEV).dynamics
    ws = LagrangianWorkspace(wn, rows, DEV, fused=FUSED)
    ws32 = LagrangianWorkspace(wn, rows, DEV)
    g = torch.Generator().manual_seed(int(np.random.SeedSequence().entropy % 2**31))
    q = rounded(0.5 * torch.randn(rows, 18, generator=g, dtype=torch.float64))
    qd = rounded(torch.randn(rows, 18, generator=g, dtype=torch.float64))
    qdd = rounded(3.0 * torch.randn(rows, 18, generator=g, dtype=torch.float64))
    lagrangian_terms(ws, f32(q), f32(qd))
    lagrangian_terms(ws32, f32(q), f32(qd), precision="float32")
    for name in ("do", "mdv", "gk", "gv", "h"):
        a, b = getattr(ws, name).numpy(), getattr(ws32, name).numpy()
        assert 1e-6 < rel_err(a, b) < 1e-2, name
    M, c, G, H = ref.dynamics_terms(n64, q, qd)
    c_w = ws.mdv.numpy() - ws.gk.numpy() * ws.gk_scale.numpy()[:, None] / n64.mass_net.in_std.numpy()
    assert rel_err(c_w, c.detach()) < 1e-2
    assert rel_err(ws.gv.numpy() / n64.potential_net.in_std.numpy(), G.detach()) < 1e-2
    tau = inverse_dynamics(ws, f32(q), f32(qd), f32(qdd)).numpy()
    tau_ref = ref.inverse_dynamics(n64, q, qd, qdd).detach()
    assert 1e-6 < rel_err(tau, tau_ref) < 1e-2
    f = ws.fused
    assert f.o.shape[0] == 48 and not np.any(f.o.numpy()[:, ws.o.shape[1] :]) and not np.any(f.gk.numpy()[:, 18:])
    u = rounded(torch.randn(rows, 12, generator=g, dtype=torch.float64))
    q_out, qd_out = wp.zeros((rows, 18), dtype=float, device=DEV), wp.zeros((rows, 18), dtype=float, device=DEV)
    forward_step(ws, f32(q), f32(qd), f32(u), nets.dt, q_out, qd_out)
    q_ref, qd_ref = ref.forward_step(n64, q, qd, u)
    assert rel_err(q_out.numpy(), q_ref.detach()) < 1e-2
    assert rel_err(qd_out.numpy(), qd_ref.detach()) < 1e-2


def test_fused_reads_the_callers_inputs():
    """On the fused path ``point_inputs`` are the kernels' float16 inputs, which ``inputs_ready``
    leaves as the caller wrote them."""
    nets = random_networks(hidden=(16, 16), mass_kind="full", activation="tanh", seed=3)
    ws = LagrangianWorkspace(warp_networks(nets, DEV).dynamics, ROWS, DEV, fused=FUSED)
    q, qd = random_state(8)
    qdd = rounded(torch.randn(ROWS, 18, dtype=torch.float64))
    tau_ref = ref.inverse_dynamics(nets.to(torch.float64), q, qd, qdd).detach().numpy()
    inputs = ws.point_inputs(ROWS, "tf32")
    assert all(a.dtype == wp.float16 for a in inputs)
    for a in inputs:
        a.zero_()
    assert rel_err(inverse_dynamics(ws, f32(q), f32(qd), f32(qdd), inputs_ready=True).numpy(), tau_ref) > 1e-2
    wp.launch(lagrangian_inputs_kernel, dim=(ROWS, 18), inputs=[f32(q), f32(qd), ws.stats], outputs=list(inputs),
              device=DEV)  # fmt: skip
    assert rel_err(inverse_dynamics(ws, f32(q), f32(qd), f32(qdd), inputs_ready=True).numpy(), tau_ref) < 1e-2


def test_fused_refuses_networks_it_cannot_run():
    nets = random_networks(hidden=(24, 20), mass_kind="full", activation="tanh", seed=0)
    with pytest.raises(ValueError, match="two equal tanh hidden layers"):
        LagrangianWorkspace(warp_networks(nets, DEV).dynamics, ROWS, DEV, fused=FUSED)
    wide = random_networks(hidden=(256, 256), mass_kind="full", activation="tanh", seed=0)
    with pytest.raises(ValueError, match=r"fused tile shape 64x64/1 .* dual mode"):  # over the CPU's tile arena
        LagrangianWorkspace(warp_networks(wide, DEV).dynamics, ROWS, DEV, fused=FusedShape(64, 64, 256))
