"""cuBLAS-path epilogues in every operand layout against PyTorch float64, on Warp's CPU."""

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels import dense_epilogue as ep
from pepc_warp.models.mlp import activation_fn

DEV = "cpu"
TOL = 1e-5


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def arr(x: np.ndarray) -> wp.array:
    return wp.array(x.astype(np.float32), dtype=float, device=DEV)


def grad_of(activation, z: torch.Tensor) -> torch.Tensor:
    z = z.clone().requires_grad_(True)
    activation_fn(activation)(z).sum().backward()
    return z.grad


def test_layout_picks_the_fastest_allowed():
    a = wp.zeros((10, 256), dtype=float, device=DEV)
    b = wp.zeros((10, 171), dtype=float, device=DEV)
    assert ep.layout(a, a) == "vec"
    assert ep.layout(b, b) == "flat"  # width not a multiple of 4
    wide = wp.zeros((10, 512), dtype=float, device=DEV)
    assert ep.layout(wide[:, :256], wide[:, :256]) == "2d"  # strided rows
    assert ep.layout(a[1:], a[1:]) == "vec"  # offset by a whole 1 KB row: still aligned
    with pytest.raises(ValueError, match="layout"):
        ep.scale_epilogue(a, a, a, force="simd")


@pytest.mark.parametrize("layout", ep.LAYOUTS)
@pytest.mark.parametrize("cols", [256, 171])
@pytest.mark.parametrize("activation", ["tanh", "softplus", "elu"])
def test_epilogues_match_torch(layout, cols, activation):
    rng = np.random.default_rng()
    rows = int(rng.integers(3, 40))
    z, zt, s_in = (rng.standard_normal((rows, cols)) * 2.0 for _ in range(3))
    bias = rng.standard_normal(cols)
    zb = torch.from_numpy(z.astype(np.float32).astype(np.float64) + bias.astype(np.float32))
    y_ref = activation_fn(activation)(zb).numpy()
    s_ref = grad_of(activation, zb).numpy()

    y, s = (wp.zeros((rows, cols), dtype=float, device=DEV) for _ in range(2))
    ep.forward_epilogue(arr(z), arr(bias), activation, y, s, force=layout)
    assert rel_err(y.numpy(), y_ref) < TOL and rel_err(s.numpy(), s_ref) < TOL
    y2 = wp.zeros((rows, cols), dtype=float, device=DEV)
    ep.forward_epilogue(arr(z), arr(bias), activation, y2, None, force=layout)
    assert rel_err(y2.numpy(), y_ref) < TOL

    y, s, t = (wp.zeros((rows, cols), dtype=float, device=DEV) for _ in range(3))
    ep.dual_epilogue(arr(z), arr(zt), arr(bias), activation, y, s, t, force=layout)
    t_ref = zt.astype(np.float32) * s_ref
    assert rel_err(y.numpy(), y_ref) < TOL and rel_err(s.numpy(), s_ref) < TOL and rel_err(t.numpy(), t_ref) < TOL

    g = wp.zeros((rows, cols), dtype=float, device=DEV)
    ep.scale_epilogue(arr(z), arr(s_in), g, force=layout)
    assert rel_err(g.numpy(), z.astype(np.float32) * s_in.astype(np.float32)) < TOL


def test_strided_operands_take_the_2d_kernels():
    rng = np.random.default_rng()
    rows, cols = 7, 64
    big = wp.zeros((rows, 2 * cols), dtype=float, device=DEV)
    y = big[:, cols:]  # a column block: not contiguous
    z, bias = rng.standard_normal((rows, cols)), rng.standard_normal(cols)
    ep.forward_epilogue(arr(z), arr(bias), "tanh", y, None)
    ref = np.tanh(z.astype(np.float32) + bias.astype(np.float32))
    assert rel_err(big.numpy()[:, cols:], ref) < TOL
    assert np.all(big.numpy()[:, :cols] == 0.0)  # nothing written beside the view


def harr(x: np.ndarray) -> wp.array:
    return wp.array(x.astype(np.float16), dtype=wp.float16, device=DEV)


@pytest.mark.parametrize("layout", ep.LAYOUTS)
@pytest.mark.parametrize("cols", [256, 171])
def test_half_storage_epilogues_match_torch(layout, cols):
    """float16 operands (the hidden activations of float16 layers): float32 arithmetic on the
    half inputs, results rounded once to half (relative error within half's 2^-11)."""
    rng = np.random.default_rng()
    rows = int(rng.integers(3, 40))
    z, zt, s_in = (rng.standard_normal((rows, cols)) * 2.0 for _ in range(3))
    bias = rng.standard_normal(cols)
    zh, zth, sh = (torch.from_numpy(a.astype(np.float16).astype(np.float64)) for a in (z, zt, s_in))
    zb = zh + torch.from_numpy(bias.astype(np.float32).astype(np.float64))
    y_ref, s_ref = torch.tanh(zb).numpy(), grad_of("tanh", zb).numpy()
    half_tol = 2.0**-10

    y, s, t = (wp.zeros((rows, cols), dtype=wp.float16, device=DEV) for _ in range(3))
    ep.forward_epilogue(harr(z), arr(bias), "tanh", y, s, force=layout)
    assert rel_err(y.numpy(), y_ref) < half_tol and rel_err(s.numpy(), s_ref) < half_tol
    ep.dual_epilogue(harr(z), harr(zt), arr(bias), "tanh", y, s, t, force=layout)
    assert rel_err(y.numpy(), y_ref) < half_tol and rel_err(t.numpy(), zth.numpy() * s_ref) < half_tol
    g = wp.zeros((rows, cols), dtype=wp.float16, device=DEV)
    ep.scale_epilogue(harr(z), harr(s_in), g, force=layout)
    assert rel_err(g.numpy(), (zh * sh).numpy()) < half_tol
    # the output layer: half product in, float32 out (no rounding of the result)
    y32 = wp.zeros((rows, cols), dtype=float, device=DEV)
    ep.forward_epilogue(harr(z), arr(bias), "linear", y32, None, force=layout)
    assert rel_err(y32.numpy(), zb.numpy()) < TOL
    ep.cast(harr(zt), y32)
    assert np.array_equal(y32.numpy(), zth.numpy().astype(np.float32))


def test_half_layout_needs_one_dtype_and_16_byte_groups():
    h = wp.zeros((10, 256), dtype=wp.float16, device=DEV)
    f = wp.zeros((10, 256), dtype=float, device=DEV)
    assert ep.layout(h, h) == "vec"
    assert ep.layout(h, f) == "flat"  # mixed dtypes: element by element
    assert ep.layout(wp.zeros((10, 260), dtype=wp.float16, device=DEV)) == "flat"  # 260 halves: not 16-byte groups
    with pytest.raises(TypeError, match="float32 or float16"):
        ep.layout(wp.zeros((4, 8), dtype=wp.float64, device=DEV))
    with pytest.raises(ValueError, match="equal shapes"):
        ep.cast(h, wp.zeros((10, 128), dtype=float, device=DEV))


@pytest.mark.parametrize("layout", ["flat", "2d"])
def test_dual_linear_epilogue_adds_the_bias_and_copies_the_tangent(layout):
    rng = np.random.default_rng()
    rows, cols = int(rng.integers(3, 30)), 171
    z, zt, bias = rng.standard_normal((rows, cols)), rng.standard_normal((rows, cols)), rng.standard_normal(cols)
    y, t = (wp.zeros((rows, cols), dtype=float, device=DEV) for _ in range(2))
    ep.dual_linear_epilogue(harr(z), harr(zt), arr(bias), y, t, force=layout)  # half products, float32 outputs
    zh, zth = z.astype(np.float16).astype(np.float32), zt.astype(np.float16).astype(np.float32)
    assert rel_err(y.numpy(), zh + bias.astype(np.float32)) < TOL
    assert np.array_equal(t.numpy(), zth)
