"""cuBLAS-path products with widths padded to 16-byte rows, against PyTorch float64 (Warp's CPU)."""

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels import dense_cublas
from pepc_warp.kernels.mlp import (
    SMALL_BATCH_ROWS,
    Scratch,
    dense_dual,
    dense_forward,
    dense_reverse,
    mlp_weights_from_torch,
)
from pepc_warp.models.mlp import MLP

DEV = "cpu"
# the planner's misaligned widths: joint coordinates (18), mass factor (171), a value head (1)
SHAPES = [(18, 256), (256, 171), (171, 256), (256, 18), (256, 1), (24, 64)]  # the last: aligned
TOL = {"float32": 1e-5, "float16": 2e-3}


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def layer(n_in, n_out, seed):
    torch.manual_seed(seed)
    net = MLP(n_in, n_out, (), "tanh").double()
    return net.layers[0], mlp_weights_from_torch(net, DEV).layers[0]


def test_aligned_width():
    assert [dense_cublas.aligned_width(n, torch.float16) for n in (1, 8, 18, 171, 256)] == [8, 8, 24, 176, 256]
    assert [dense_cublas.aligned_width(n, torch.float32) for n in (1, 4, 18, 171)] == [4, 4, 20, 172]


@pytest.mark.parametrize("precision", ["float32", "float16"])
def test_padded_products_match_reference(precision):
    """Forward, dual and adjoint over misaligned widths on fresh random inputs; the rows shrink and
    grow between calls, so pad columns of reused buffers must stay zero (a stale pad column would
    move a result by O(1), far beyond the tolerance)."""
    seed = int(np.random.default_rng().integers(1 << 30))
    gen = torch.Generator().manual_seed(seed)
    for n_in, n_out in SHAPES:
        lin, w = layer(n_in, n_out, seed=seed % 1000 + n_in)
        scratch = Scratch(1, 1, DEV)
        inputs = [
            [torch.randn(rows, n, dtype=torch.float64, generator=gen) for n in (n_in, n_in, n_out)]
            for rows in (SMALL_BATCH_ROWS + 40, SMALL_BATCH_ROWS + 3, SMALL_BATCH_ROWS + 40)
        ]
        for x, t, g in inputs:
            rows = x.shape[0]
            xw, tw, gw = (wp.array(a.float().numpy(), dtype=float, device=DEV) for a in (x, t, g))
            y, s, ty = (wp.zeros((rows, n_out), dtype=float, device=DEV) for _ in range(3))
            yd = wp.zeros((rows, n_out), dtype=float, device=DEV)
            gx = wp.zeros((rows, n_in), dtype=float, device=DEV)
            dense_forward(w, (n_in, n_out), "tanh", xw, y, precision=precision, temps=scratch)
            z = lin(x.float().double()).detach()
            assert rel_err(y.numpy(), torch.tanh(z)) < TOL[precision], (n_in, n_out, rows, seed)
            dense_dual(w, (n_in, n_out), "linear", xw, tw, yd, s, ty, precision=precision, temps=scratch)
            assert rel_err(yd.numpy(), z) < TOL[precision]
            assert rel_err(ty.numpy(), (t.float().double() @ lin.weight.T).detach()) < TOL[precision]
            dense_reverse(w, (n_in, n_out), gw, gx, precision=precision, temps=scratch)
            ref = (g.float().double() @ lin.weight.float().double()).detach()
            assert rel_err(gx.numpy(), ref) < TOL[precision]
        misaligned = n_in % 4 or n_out % 4 or (precision == "float16" and (n_in % 8 or n_out % 8))
        padded = [wt for wt in (w.weight_t, w.weight_t_h, w.weight, w.weight_h) if wt in dense_cublas._PADDED_WEIGHTS]
        assert bool(padded) == bool(misaligned), (n_in, n_out, precision)


def test_padded_weight_has_zero_margin():
    _, w = layer(18, 171, seed=5)
    scratch = Scratch(1, 1, DEV)
    rows = SMALL_BATCH_ROWS + 8
    x = wp.array(np.random.default_rng().standard_normal((rows, 18)).astype(np.float32), dtype=float, device=DEV)
    y = wp.zeros((rows, 171), dtype=float, device=DEV)
    dense_forward(w, (18, 171), "linear", x, y, precision="float16", temps=scratch)
    wt = dense_cublas._PADDED_WEIGHTS[w.weight_t_h]
    assert tuple(wt.shape) == (24, 176)
    assert torch.equal(wt[:18, :171], wp.to_torch(w.weight_t_h))
    assert not wt[18:].any() and not wt[:, 171:].any()


def test_zero_padded_view_is_read_without_a_copy():
    """A float16 seed in a zero_padded_view (as the Lagrangian workspace stores it) goes into the
    adjoint GEMM as is: same result as a plain array, and no padded copy is made."""
    rng = np.random.default_rng()
    rows, n_in, n_out = SMALL_BATCH_ROWS + 5, 256, 171
    lin, w = layer(n_in, n_out, seed=int(rng.integers(1000)))
    g = rng.standard_normal((rows, n_out)).astype(np.float16)
    buf = wp.zeros((rows + 7, dense_cublas.aligned_width(n_out, wp.float16)), dtype=wp.float16, device=DEV)
    view = dense_cublas.zero_padded_view(buf, rows, n_out)
    view.assign(g)
    assert not buf.numpy()[:, n_out:].any()
    scratch = Scratch(1, 1, DEV)
    out = wp.zeros((rows, n_in), dtype=float, device=DEV)
    dense_reverse(w, (n_in, n_out), view, out, precision="float16", temps=scratch)
    assert not [role for role, _ in scratch._torch if "to176" in role]
    ref = torch.as_tensor(g, dtype=torch.float64) @ lin.weight.detach().half().double()
    assert rel_err(out.numpy(), ref) < TOL["float16"]
    plain = wp.array(g, dtype=wp.float16, device=DEV)
    out2 = wp.zeros((rows, n_in), dtype=float, device=DEV)
    dense_reverse(w, (n_in, n_out), plain, out2, precision="float16", temps=scratch)
    assert [role for role, _ in scratch._torch if "to176" in role]
    assert rel_err(out2.numpy(), out.numpy()) < 1e-6
    with pytest.raises(ValueError, match="aligned rows"):
        dense_cublas.zero_padded_view(wp.zeros((4, n_out), dtype=wp.float16, device=DEV), 4, n_out)
