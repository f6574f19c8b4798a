"""The reward's split first layer and its fusion with the inverse dynamics' last launch against
the whole layer and the separate launches."""

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels import torque_layer
from pepc_warp.kernels.lagrangian import input_stats
from pepc_warp.kernels.mlp import dense_forward, mlp_weights_from_torch
from pepc_warp.models.mlp import MLP
from pepc_warp.planning import random_networks, warp_networks

DEV = "cpu"

TOL = 1e-4


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def warr(x, dtype=float):
    return wp.array(np.asarray(x), dtype=dtype, device=DEV)


@pytest.mark.parametrize(("width", "dtype"), [(40, wp.float32), (37, wp.float16)])
def test_split_input_layer_matches_the_whole_layer(width, dtype):
    """The first layer split by its inputs (a product over the standardised states, then the
    torque kernel adding the raw torques with their standardisation folded in) equals the whole
    layer on ``[z_std, u_std]``, for widths that fill whole vec4 columns or not."""
    rng = np.random.default_rng()
    torch.manual_seed(int(rng.integers(1 << 30)))
    model = MLP(48, 1, [width, 8], "tanh")
    with torch.no_grad():
        model.in_mean.copy_(torch.randn(48))
        model.in_std.copy_(0.5 + torch.rand(48))
    net = mlp_weights_from_torch(model, DEV)
    split = torque_layer.split_input_layer(net)
    rows = 23
    z_std = rng.standard_normal((rows, 36)).astype(np.float32)
    tau = (5.0 * rng.standard_normal((rows, 18))).astype(np.float32)
    pre = torque_layer.torque_layer_pre(split, rows, DEV)
    dense_forward(split.state, (36, width), "linear", warr(z_std), pre)
    y = wp.zeros((rows, width), dtype=dtype, device=DEV)
    torque_layer.torque_layer(split, pre, warr(tau), y)
    mean, sd = model.in_mean.double()[36:], model.in_std.double()[36:]
    x = torch.cat([torch.as_tensor(z_std, dtype=torch.float64), (torch.as_tensor(tau[:, 6:], dtype=torch.float64)
                   - mean) / sd], 1)  # fmt: skip
    lin = model.layers[0]
    y_ref = torch.tanh(x @ lin.weight.double().T + lin.bias.double()).detach()
    assert rel_err(y.numpy(), y_ref) < (TOL if dtype == wp.float32 else 2e-3)
    with pytest.raises(ValueError, match="torque_layer_pre view"):
        torque_layer.torque_layer(split, warr(np.zeros((rows, width), np.float32)), warr(tau), y)
    with pytest.raises(ValueError, match="12 inputs"):
        torque_layer.split_input_layer(mlp_weights_from_torch(MLP(40, 1, [8]), DEV))


@pytest.mark.parametrize(("full", "dtype"), [(1, wp.float32), (1, wp.float16), (0, wp.float32)])
def test_head_torque_layer_is_the_head_then_the_torque_layer(full, dtype):
    """The fused launch writes the torques and the reward's first layer bit for bit as the inverse
    dynamics' head followed by the torque layer, on fresh random terms (full or diagonal mass,
    float32 or half adjoints and activations), for one to the most points per block, with the
    state part holding its bias or as a bare product; it rejects terms that are not the head's,
    products of the wrong shape and block sizes out of range."""
    from pepc_warp.kernels.lagrangian import inverse_head_kernel

    rng = np.random.default_rng()
    torch.manual_seed(int(rng.integers(1 << 30)))
    model = MLP(48, 1, [37, 8], "tanh")
    with torch.no_grad():
        model.in_mean.copy_(torch.randn(48))
        model.in_std.copy_(0.5 + torch.rand(48))
    split = torque_layer.split_input_layer(mlp_weights_from_torch(model, DEV))
    rows = 29
    nets = warp_networks(random_networks(hidden=(8,), seed=int(rng.integers(1 << 30))), DEV)
    st = input_stats(nets.dynamics)
    for a in (st.mass_std, st.pot_std):  # stds away from one, so that a misplaced one shows
        a.assign((0.5 + rng.random(a.shape[0])).astype(np.float32))

    def r(*shape, dt=float, scale=1.0):
        return warr((scale * rng.standard_normal(shape)).astype(np.float32), dt)

    terms = [r(rows, 171), r(rows, 18), r(rows, 18), r(rows, 18), r(rows, 18, dt=dtype), r(rows, scale=0.3),
             r(rows, 18, dt=dtype), r(rows, 18), st, full, 0.01]  # fmt: skip
    pre = torque_layer.torque_layer_pre(split, rows, DEV)
    pre._pre_base.assign(rng.standard_normal(pre._pre_base.shape).astype(np.float32))
    tau_ref = wp.zeros((rows, 18), dtype=float, device=DEV)
    wp.launch(inverse_head_kernel, dim=(rows, 18), inputs=terms, outputs=[tau_ref], device=DEV)
    y_ref = wp.zeros((rows, 37), dtype=dtype, device=DEV)
    torque_layer.torque_layer(split, pre, tau_ref, y_ref)
    for points in (1, 3, torque_layer.TORQUE_POINTS, torque_layer.TORQUE_MAX_POINTS):  # 29 rows: a partial last block
        tau = wp.full((rows, 18), np.nan, dtype=float, device=DEV)
        y = wp.full((rows, 37), np.nan, dtype=dtype, device=DEV)
        torque_layer.head_torque_layer(split, pre, terms, tau, y, points=points)
        np.testing.assert_array_equal(tau.numpy(), tau_ref.numpy())
        np.testing.assert_array_equal(y.numpy(), y_ref.numpy())
    assert np.abs(y.numpy()).max() > 0.1
    with pytest.raises(ValueError, match="the 11 inputs of inverse_terms"):
        torque_layer.head_torque_layer(split, pre, terms[:-1], tau, y)
    # the state part as a bare product (float32 or half), the bias added in the kernel: the same
    # bits as the torque layer on pre = product + bias in float32
    prod = rng.standard_normal((rows, 37)).astype(np.float32 if dtype == wp.float32 else np.float16)
    base = np.zeros(pre._pre_base.shape, np.float32)
    base[:, :37] = prod.astype(np.float32) + split.bias4.numpy().reshape(-1)[:37]
    pre._pre_base.assign(base)
    torque_layer.torque_layer(split, pre, tau_ref, y_ref)
    for points in (1, torque_layer.TORQUE_MAX_POINTS):  # a block per point, and the kernel over blocks of points
        y = wp.full((rows, 37), np.nan, dtype=dtype, device=DEV)
        torque_layer.head_torque_layer(split, warr(prod, dtype), terms, tau, y, points=points, product=True)
        np.testing.assert_array_equal(y.numpy(), y_ref.numpy())
    with pytest.raises(ValueError, match="state product must be"):
        torque_layer.head_torque_layer(split, warr(prod[:, :36], dtype), terms, tau, y, product=True)
    assert torque_layer.torque_points(8480) == 1 and torque_layer.torque_points(1 << 19) == torque_layer.TORQUE_POINTS
    for points in (0, torque_layer.TORQUE_MAX_POINTS + 1):
        with pytest.raises(ValueError, match="points per block must be"):
            torque_layer.head_torque_layer(split, pre, terms, tau, y, points=points)
