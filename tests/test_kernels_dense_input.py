"""Fused input layers (standardisation + first dense layer + tangent) against PyTorch float64."""

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels.dense_input import input_dual, input_forward
from pepc_warp.kernels.mlp import mlp_weights_from_torch
from pepc_warp.models.mlp import MLP

DEV = "cpu"
TOL = 1e-5


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def f32(x: torch.Tensor) -> wp.array:
    return wp.array(x.detach().float().numpy(), dtype=float, device=DEV)


def net_of(n_in: int, activation: str, seed: int):
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    net = MLP(n_in, 5, (40,), activation).double()
    net.set_input_normalization(torch.randn(n_in, generator=g, dtype=torch.float64),
                                torch.rand(n_in, generator=g, dtype=torch.float64) + 0.5)  # fmt: skip
    return net


def state(rows: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    q, qd = (torch.randn(rows, 18, generator=g, dtype=torch.float64).float().double() for _ in range(2))
    return q, qd


def first_layer(net, x):
    """``act(W standardise(x) + b)`` and ``act'`` in float64 (weights as the kernels hold them)."""
    lin = net.layers[0]
    w, b = lin.weight.detach().float().double(), lin.bias.detach().float().double()
    xs = (x - net.in_mean.float().double()) / net.in_std.float().double()
    z = (xs @ w.T + b).requires_grad_(True)
    y = {"tanh": torch.tanh, "elu": torch.nn.functional.elu, "softplus": torch.nn.functional.softplus}[net.activation](
        z
    )
    (s,) = torch.autograd.grad(y.sum(), z)
    return y.detach(), s, w, xs


@pytest.mark.parametrize("n_in", [18, 36])
@pytest.mark.parametrize("activation", ["tanh", "elu", "softplus"])
def test_input_forward_matches_torch(n_in, activation):
    seed = int(np.random.default_rng().integers(1 << 30))
    net = net_of(n_in, activation, seed)
    w = mlp_weights_from_torch(net, DEV)
    rows = 23
    q, qd = state(rows, seed + 1)
    x = q if n_in == 18 else torch.cat([q, qd], dim=1)
    y_ref, s_ref, _, _ = first_layer(net, x)
    y, s = (wp.zeros((rows, 40), dtype=float, device=DEV) for _ in range(2))
    input_forward(w, f32(q), f32(qd), y, s)
    assert rel_err(y.numpy(), y_ref) < TOL and rel_err(s.numpy(), s_ref) < TOL
    lin = wp.zeros((rows, 40), dtype=float, device=DEV)
    input_forward(w, f32(q), f32(qd), lin, None, "linear")  # a network without hidden layers
    w64, b64 = net.layers[0].weight.detach().float().double(), net.layers[0].bias.detach().float().double()
    xs = (x - net.in_mean.float().double()) / net.in_std.float().double()
    assert rel_err(lin.numpy(), xs @ w64.T + b64) < TOL


def test_input_dual_is_the_jvp_along_qdot_and_stores_half():
    seed = int(np.random.default_rng().integers(1 << 30))
    net = net_of(18, "tanh", seed)
    w = mlp_weights_from_torch(net, DEV)
    rows = 17
    q, qd = state(rows, seed + 2)
    y_ref, s_ref, w64, _ = first_layer(net, q)
    t_ref = ((qd / net.in_std.float().double()) @ w64.T) * s_ref  # d/de of y(q + e qdot)
    for dtype, tol in ((wp.float32, TOL), (wp.float16, 2.0**-10)):
        y, s, t = (wp.zeros((rows, 40), dtype=dtype, device=DEV) for _ in range(3))
        input_dual(w, f32(q), f32(qd), y, s, t)
        assert rel_err(y.numpy(), y_ref) < tol and rel_err(s.numpy(), s_ref) < tol
        assert rel_err(t.numpy(), t_ref) < tol


def test_bad_shapes_name_the_problem():
    w = mlp_weights_from_torch(net_of(36, "tanh", 0), DEV)
    q = wp.zeros((4, 18), dtype=float, device=DEV)
    y = wp.zeros((4, 40), dtype=float, device=DEV)
    with pytest.raises(ValueError, match="q and qdot"):
        input_forward(w, wp.zeros((4, 17), dtype=float, device=DEV), q, y)
    with pytest.raises(ValueError, match="y must have shape"):
        input_forward(w, q, q, wp.zeros((4, 39), dtype=float, device=DEV))
    with pytest.raises(ValueError, match="reads"):
        input_dual(w, q, q, y, y, y)  # the dual input layer is the mass network's, on q only


def test_reward_input_layer_and_root_norm():
    """The reward's first layer on [q, qdot, tau[:, 6:]] (standardised in the kernel) and the root
    force norm ||tau[:, :6]||, against float64."""
    from pepc_warp.kernels.dense_input import reward_input

    seed = int(np.random.default_rng().integers(1 << 30))
    net = net_of(48, "elu", seed)
    w = mlp_weights_from_torch(net, DEV)
    rows = 13
    q, qd = state(rows, seed + 3)
    tau = torch.randn(rows, 18, generator=torch.Generator().manual_seed(seed), dtype=torch.float64).float().double()
    y_ref, _, _, _ = first_layer(net, torch.cat([q, qd, tau[:, 6:]], dim=1))
    y = wp.zeros((rows, 40), dtype=float, device=DEV)
    root = wp.zeros(rows, dtype=float, device=DEV)
    reward_input(w, f32(q), f32(qd), f32(tau), 6, y, root)
    assert rel_err(y.numpy(), y_ref) < TOL
    assert rel_err(root.numpy(), tau[:, :6].norm(dim=1)) < TOL
    with pytest.raises(ValueError, match="takes 48 inputs"):
        reward_input(w, f32(q), f32(qd), f32(tau), 0, y, root)


@pytest.mark.parametrize("dtype", [wp.float32, wp.float16])
def test_input_reverse_is_the_vjp(dtype):
    from pepc_warp.kernels.dense_input import input_reverse

    seed = int(np.random.default_rng().integers(1 << 30))
    net = net_of(18, "tanh", seed)
    w = mlp_weights_from_torch(net, DEV)
    rows = 11
    g = torch.randn(rows, 40, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    g_stored = g.half().double() if dtype == wp.float16 else g.float().double()
    ref = g_stored @ net.layers[0].weight.detach().float().double()  # d(g . W x)/dx
    g_x = wp.zeros((rows, 18), dtype=float, device=DEV)
    input_reverse(w, wp.array(g_stored.numpy(), dtype=dtype, device=DEV), g_x)
    assert rel_err(g_x.numpy(), ref) < TOL
    with pytest.raises(ValueError, match="g_x"):
        input_reverse(w, wp.zeros((rows, 40), dtype=dtype, device=DEV), wp.zeros((rows, 17), dtype=float, device=DEV))
