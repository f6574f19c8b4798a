"""Dense layers (forward, tangent, adjoint) on the SIMT and cuBLAS paths against PyTorch float64, on Warp's CPU."""

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels.mlp import (
    SMALL_BATCH_ROWS,
    Scratch,
    dense_dual,
    dense_forward,
    dense_reverse,
    mlp_forward,
    mlp_weights_from_torch,
    standardize,
)
from pepc_warp.models.mlp import MLP, activation_fn

DEV = "cpu"
TOL = 1e-4


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def f32(x: torch.Tensor) -> wp.array:
    return wp.array(x.detach().float().numpy(), dtype=float, device=DEV)


def layer_of(n_in, n_out, seed):
    torch.manual_seed(seed)
    net = MLP(n_in, n_out, (), "tanh").double()
    return net, mlp_weights_from_torch(net, DEV)


# widths off 16-byte rows on purpose (the cuBLAS path pads them)
SHAPES = [(18, 37), (37, 171), (70, 1)]

# rows: a small batch runs the SIMT kernels, a larger one cuBLAS (torch)
PATHS = [pytest.param(45, id="simt"), pytest.param(SMALL_BATCH_ROWS + 33, id="cublas")]


@pytest.mark.parametrize("rows", PATHS)
@pytest.mark.parametrize("activation", ["tanh", "elu", "softplus", "relu", "silu", "linear"])
def test_dense_forward_matches_torch(activation, rows):
    for n_in, n_out in SHAPES:
        net, w = layer_of(n_in, n_out, seed=n_in)
        x = torch.randn(rows, n_in, dtype=torch.float64)
        y, s = (
            wp.zeros((rows, n_out), dtype=float, device=DEV),
            wp.zeros((rows, n_out), dtype=float, device=DEV),
        )
        dense_forward(w.layers[0], (n_in, n_out), activation, f32(x), y, s)
        z = net.layers[0](x.float().double()).requires_grad_(True)
        act = (lambda t: t) if activation == "linear" else activation_fn(activation)
        ref = act(z)
        (grad,) = torch.autograd.grad(ref.sum(), z)
        assert rel_err(y.numpy(), ref.detach()) < TOL
        if activation != "relu":  # relu' is a step: compare away from the kink only
            assert rel_err(s.numpy(), grad) < TOL
        else:
            mask = z.detach().abs().numpy() > 1e-4
            assert np.allclose(s.numpy()[mask], grad.numpy()[mask])


@pytest.mark.parametrize("rows", PATHS)
@pytest.mark.parametrize("activation", ["tanh", "softplus", "linear"])
def test_dense_dual_is_jvp(activation, rows):
    for n_in, n_out in SHAPES[:2]:
        net, w = layer_of(n_in, n_out, seed=3 + n_in)
        x = torch.randn(rows, n_in, dtype=torch.float64)
        t = torch.randn(rows, n_in, dtype=torch.float64)
        outs = [wp.zeros((rows, n_out), dtype=float, device=DEV) for _ in range(3)]
        dense_dual(w.layers[0], (n_in, n_out), activation, f32(x), f32(t), *outs)
        act = (lambda a: a) if activation == "linear" else activation_fn(activation)
        lin = net.layers[0]
        y, ty = torch.func.jvp(lambda a, act=act, lin=lin: act(lin(a)), (x.float().double(),), (t.float().double(),))
        assert rel_err(outs[0].numpy(), y.detach()) < TOL
        assert rel_err(outs[2].numpy(), ty.detach()) < TOL


@pytest.mark.parametrize("activation", ["tanh", "linear"])
def test_dense_dual_on_adjacent_inputs_is_one_product(activation, monkeypatch):
    """cuBLAS path: x and t laid out back to back (Scratch.pair) go through one GEMM of 2P rows,
    with the same values as two separate products."""
    from pepc_warp.kernels import dense_cublas

    rows, (n_in, n_out) = SMALL_BATCH_ROWS + 9, SHAPES[1]
    net, w = layer_of(n_in, n_out, seed=11)
    x = torch.randn(rows, n_in, dtype=torch.float64)
    t = torch.randn(rows, n_in, dtype=torch.float64)
    xs, ts = Scratch(1, 2 * rows * n_in, DEV).pair(0, rows, n_in)
    xs.assign(x.float().numpy())
    ts.assign(t.float().numpy())
    products = []
    real = dense_cublas._product

    def spy(a, *rest, **kw):
        products.append(a.shape)
        return real(a, *rest, **kw)

    monkeypatch.setattr(dense_cublas, "_product", spy)
    outs = [wp.zeros((rows, n_out), dtype=float, device=DEV) for _ in range(3)]
    dense_dual(w.layers[0], (n_in, n_out), activation, xs, ts, *outs)
    assert products == [(2 * rows, n_in)]
    split = [wp.zeros((rows, n_out), dtype=float, device=DEV) for _ in range(3)]
    dense_dual(w.layers[0], (n_in, n_out), activation, f32(x), f32(t), *split)
    assert products[1:] == [(rows, n_in), (rows, n_in)]
    for a, b in zip(outs, split, strict=True):
        if activation != "linear" or a is not outs[1]:  # linear: s is not written
            assert rel_err(a.numpy(), b.numpy()) < 1e-6
    act = (lambda a: a) if activation == "linear" else activation_fn(activation)
    y, ty = torch.func.jvp(lambda a: act(net.layers[0](a)), (x.float().double(),), (t.float().double(),))
    assert rel_err(outs[0].numpy(), y.detach()) < TOL and rel_err(outs[2].numpy(), ty.detach()) < TOL


@pytest.mark.parametrize("rows", PATHS)
def test_dense_reverse_is_vjp(rows):
    for n_in, n_out in SHAPES:
        net, w = layer_of(n_in, n_out, seed=7 + n_in)
        g = torch.randn(rows, n_out, dtype=torch.float64)
        s = torch.rand(rows, n_in, dtype=torch.float64)
        out = wp.zeros((rows, n_in), dtype=float, device=DEV)
        dense_reverse(w.layers[0], (n_in, n_out), f32(g), out)
        ref = g.float().double() @ net.layers[0].weight.float().double()
        assert rel_err(out.numpy(), ref.detach()) < TOL
        dense_reverse(w.layers[0], (n_in, n_out), f32(g), out, f32(s))
        assert rel_err(out.numpy(), (ref * s.float().double()).detach()) < TOL


def test_mlp_forward_with_normalization():
    torch.manual_seed(0)
    net = MLP(36, 12, (40, 24), "elu").double()
    net.set_input_normalization(torch.randn(36, dtype=torch.float64), torch.rand(36, dtype=torch.float64) + 0.5)
    w = mlp_weights_from_torch(net, DEV)
    assert w.dims == (36, 40, 24, 12) and w.activation == "elu"
    rows = 50
    x = torch.randn(rows, 36, dtype=torch.float64)
    xn = wp.zeros((rows, 36), dtype=float, device=DEV)
    y = wp.zeros((rows, 12), dtype=float, device=DEV)
    standardize(w, f32(x), xn)
    mlp_forward(w, xn, y, Scratch(2, rows * 40, DEV))
    assert rel_err(y.numpy(), net(x.float().double()).detach()) < TOL


def test_shape_checks():
    _, w = layer_of(18, 37, seed=1)
    with pytest.raises(ValueError):
        dense_forward(
            w.layers[0],
            (18, 37),
            "tanh",
            wp.zeros((4, 17), dtype=float, device=DEV),
            wp.zeros((4, 37), dtype=float, device=DEV),
        )


def half(x: torch.Tensor) -> torch.Tensor:
    """The float16 value the ``float16`` GEMMs multiply, in float64."""
    return x.half().double()


def test_float16_passes_round_operands_and_sum_in_float32():
    """``precision="float16"``: operands rounded to half, products summed in float32 and rounded
    to half; exact to half against the rounded operands, and within half precision of the
    float64 layer."""
    rows = SMALL_BATCH_ROWS + 5
    tol = 2e-3
    n_in, n_out = 37, 171
    net, w = layer_of(n_in, n_out, seed=11)
    lin = net.layers[0]
    wt, b = half(lin.weight.detach()), lin.bias.detach().float().double()
    x = torch.randn(rows, n_in, dtype=torch.float64)
    t = torch.randn(rows, n_in, dtype=torch.float64)
    g = torch.randn(rows, n_out, dtype=torch.float64)
    s_in = torch.rand(rows, n_in, dtype=torch.float64)
    outs = [wp.zeros((rows, n_out), dtype=float, device=DEV) for _ in range(3)]
    dense_dual(w.layers[0], (n_in, n_out), "tanh", f32(x), f32(t), *outs, precision="float16")
    z = half(x.float()) @ wt.T + b
    y_ref, s_ref = torch.tanh(z), 1.0 - torch.tanh(z) ** 2
    t_ref = (half(t.float()) @ wt.T) * s_ref
    assert rel_err(outs[0].numpy(), y_ref) < tol
    assert rel_err(outs[2].numpy(), t_ref) < tol
    exact = torch.tanh(lin(x.float().double()))
    assert 1e-6 < rel_err(outs[0].numpy(), exact.detach()) < 5e-3  # rounded, but only to half precision
    y = wp.zeros((rows, n_out), dtype=float, device=DEV)
    dense_forward(w.layers[0], (n_in, n_out), "tanh", f32(x), y, precision="float16")
    assert rel_err(y.numpy(), y_ref) < tol
    g_out = wp.zeros((rows, n_in), dtype=float, device=DEV)
    dense_reverse(w.layers[0], (n_in, n_out), f32(g), g_out, f32(s_in), precision="float16")
    assert rel_err(g_out.numpy(), (half(g.float()) @ wt) * s_in.float().double()) < tol


def test_float16_cublas_layers_store_hidden_activations_in_half():
    """float16 on cuBLAS keeps the hidden activations in half (the values its GEMMs multiply);
    the network output stays float32 and within half precision of float64; the SIMT kernels
    keep float32 and reject half operands by name."""
    from pepc_warp.kernels.mlp import hidden_dtype

    rows = SMALL_BATCH_ROWS + 7
    assert hidden_dtype("float16", rows) == wp.float16
    assert hidden_dtype("float16", SMALL_BATCH_ROWS) == wp.float32  # SIMT kernels
    assert hidden_dtype("tf32", rows) == wp.float32
    torch.manual_seed(4)
    net = MLP(36, 12, (64, 48), "tanh").double()
    w = mlp_weights_from_torch(net, DEV)
    x = torch.randn(rows, 36, dtype=torch.float64)
    y16, y32 = (wp.zeros((rows, 12), dtype=float, device=DEV) for _ in range(2))
    scratch = Scratch(2, rows * 64, DEV)
    mlp_forward(w, f32(x), y32, scratch, precision="float32")
    mlp_forward(w, f32(x), y16, scratch, precision="float16")
    exact = net(x.float().double()).detach()
    assert rel_err(y32.numpy(), exact) < TOL
    assert 1e-5 < rel_err(y16.numpy(), exact) < 5e-3
    h = scratch.view(0, rows, 64, wp.float16)
    assert h.dtype == wp.float16 and h.ptr == scratch.buffers[0].ptr
    hidden = torch.tanh(net.layers[0](x.float().double())).detach().numpy()
    assert rel_err(h.numpy(), hidden) < 5e-3  # the first hidden layer, as stored
    with pytest.raises(TypeError, match="float32 operands"):
        dense_forward(w.layers[0], (36, 64), "tanh", f32(x[:4]), scratch.view(0, 4, 64, wp.float16))
    with pytest.raises(TypeError, match="float32 or float16"):
        scratch.view(0, 2, 2, wp.float64)


@pytest.mark.parametrize(("rows", "precision"), [
    (SMALL_BATCH_ROWS + 9, "float32"),
    (SMALL_BATCH_ROWS + 9, "float16"),
    (SMALL_BATCH_ROWS, "float32"),
])  # fmt: skip
def test_pending_features_stop_at_the_last_hidden_product(rows, precision):
    """On the cuBLAS path the last hidden layer's features are its product without bias and
    activation: adding them gives the activations of mlp_features (to float32 rounding, or half's
    in float16); the SIMT path returns the activations, not pending."""
    from pepc_warp.kernels.mlp import hidden_dtype, mlp_features, mlp_pending_features, on_cublas

    rng = np.random.default_rng()
    torch.manual_seed(int(rng.integers(1 << 30)))
    net = MLP(36, 1, (40, 24), "tanh").double()
    w = mlp_weights_from_torch(net, DEV)
    x = f32(torch.randn(rows, 36, dtype=torch.float64))
    scratch = Scratch(2, rows * 40, DEV)
    feats = mlp_features(w, x, scratch, precision=precision).numpy().astype(np.float64)
    got, pending = mlp_pending_features(w, x, scratch, precision=precision)
    assert pending == on_cublas(rows) and got.shape == (rows, 24)
    exact = torch.tanh(net.layers[1](torch.tanh(net.layers[0](torch.from_numpy(x.numpy()).double())))).detach()
    if not pending:
        np.testing.assert_array_equal(got.numpy(), feats)
        return
    assert got.dtype == hidden_dtype(precision, rows)
    act = np.tanh(got.numpy().astype(np.float32) + w.layers[1].bias.numpy())
    if precision == "float32":
        assert rel_err(act, feats) < 1e-6 and rel_err(act, exact) < TOL
    else:
        assert rel_err(act, exact) < 5e-3 and rel_err(act, feats) < 5e-3
    first, pending = mlp_pending_features(w, scratch.view(0, rows, 40, hidden_dtype(precision, rows)),
                                          scratch, precision=precision, first=2)  # fmt: skip
    assert not pending and first.shape == (rows, 40)  # no hidden layer left to run: the input back
