"""The fused MLP forward and forward mode against float64 NumPy on Warp's CPU, and its benchmark end to end."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.kernels.fused_mlp import FusedMLP, FusedShape, dual_reference, forward_reference, vjp_reference
from pepc_warp.kernels.mlp import mlp_weights_from_torch
from pepc_warp.models.mlp import MLP

from _scripts import load

DEV = "cpu"
TOL = 3e-3
"""Float16 activations and weights, float32 sums: relative to the output's largest magnitude."""


def _net(n_in, n_out, hidden, seed, activation="tanh"):
    torch.manual_seed(seed)
    model = MLP(n_in, n_out, (hidden, hidden), activation)
    return mlp_weights_from_torch(model, DEV)


@pytest.mark.parametrize(("n_in", "n_out", "hidden", "rows", "chunk"),
                         [(18, 40, 32, 8, 16), (36, 18, 48, 16, 8), (5, 1, 16, 8, 16)])  # fmt: skip
def test_fused_forward_matches_float64(n_in, n_out, hidden, rows, chunk):
    seed = int(np.random.SeedSequence().generate_state(1)[0])  # fresh each run, printed on failure
    rng = np.random.default_rng(seed)
    net = _net(n_in, n_out, hidden, seed % (1 << 30))
    fused = FusedMLP(net, FusedShape(rows=rows, chunk=chunk, block_dim=1))
    points = 3 * rows + 5  # a partial last block
    x = rng.uniform(-2.0, 2.0, (points, n_in)).astype(np.float32)
    y = fused.output(points)
    fused.forward(fused.inputs(x), y)
    ref = forward_reference(net, x)
    got = y.numpy()[:points, :n_out]
    err = np.abs(got - ref).max() / np.abs(ref).max()
    assert err < TOL, f"seed {seed}: relative error {err:.2e}"
    assert np.all(y.numpy()[:, n_out:] == 0.0)  # padded columns stay zero

    t = rng.uniform(-1.0, 1.0, (points, n_in)).astype(np.float32)
    y2, ty = fused.output(points), fused.output(points)
    fused.dual(fused.inputs(x), fused.inputs(t), y2, ty)
    ref2, t_ref = dual_reference(net, x, t)
    np.testing.assert_array_equal(ref2, ref)
    assert np.array_equal(y2.numpy(), y.numpy()), f"seed {seed}: the dual kernel's outputs differ from forward's"
    t_err = np.abs(ty.numpy()[:points, :n_out] - t_ref).max() / np.abs(t_ref).max()
    assert t_err < TOL, f"seed {seed}: tangent relative error {t_err:.2e}"

    gy = rng.uniform(-1.0, 1.0, (points, n_out)).astype(np.float32)
    y3, gx = fused.output(points), wp.zeros((fused.padded_rows(points), fused.k_in), dtype=float, device=DEV)
    fused.vjp(fused.inputs(x), fused.seeds(gy), y3, gx)
    assert np.array_equal(y3.numpy(), y.numpy())
    g_ref = vjp_reference(net, x, gy)[1]
    g_err = np.abs(gx.numpy()[:points, :n_in] - g_ref).max() / np.abs(g_ref).max()
    assert g_err < TOL, f"seed {seed}: adjoint relative error {g_err:.2e}"
    assert np.all(gx.numpy()[:, n_in:] == 0.0)


def test_bad_networks_and_arrays_are_refused():
    with pytest.raises(ValueError, match="tanh networks"):
        FusedMLP(_net(4, 2, 16, 0, activation="elu"))
    torch.manual_seed(0)
    with pytest.raises(ValueError, match="tanh networks"):
        FusedMLP(mlp_weights_from_torch(MLP(4, 2, (16, 32), "tanh"), DEV))
    with pytest.raises(ValueError, match="multiple of 8"):
        FusedShape(rows=12)
    fused = FusedMLP(_net(4, 2, 16, 1), FusedShape(rows=8, chunk=16, block_dim=1))
    with pytest.raises(ValueError, match=r"shape \(P, 4\)"):
        fused.inputs(np.zeros((3, 5), np.float32))
    with pytest.raises(ValueError, match="NaN"):
        fused.inputs(np.full((3, 4), np.nan, np.float32))
    x = fused.inputs(np.zeros((9, 4), np.float32))
    with pytest.raises(ValueError, match="y must have shape"):
        fused.forward(x, fused.output(3))
    with pytest.raises(ValueError, match=r"seeds must have shape \(P, 2\)"):
        fused.seeds(np.zeros((9, 3), np.float32))
    with pytest.raises(ValueError, match="gx must be float32"):
        fused.vjp(x, fused.seeds(np.zeros((9, 2), np.float32)), fused.output(9), x)
    with pytest.raises(ValueError, match="t must be float16"):
        fused.dual(x, fused.inputs(np.zeros((20, 4), np.float32)), fused.output(9), fused.output(9))


def test_benchmark_runs_and_checks(tmp_path):
    script = load("benchmarks/bench_fused_mlp.py")
    assert script.main(["--out", str(tmp_path), "--device", "cpu", "--quick", "--seed", "3"]) == 0
    with open(tmp_path / "fused_mlp.csv") as f:
        table = list(csv.DictReader(f))
    per_net = [(p, v) for p in ("forward", "dual", "vjp") for v in ("layers float16", "fused 16x16/1")]
    assert [(r["pass"], r["variant"]) for r in table] == per_net * 2
    assert all(float(r["ms"]) > 0 and "rel err" in r["check"] and "MISMATCH" not in r["check"] for r in table)
    with pytest.raises(SystemExit):
        script.parse_args(["--out", "x", "--shapes", "12x64/128"])


def test_shared_memory_is_warps_count_and_a_block_over_it_is_refused():
    """The count grows with the tile sizes; on the CPU a block over the 256 KiB arena (which would
    abort the process) is refused by name before the launch, and one under it runs."""
    from pepc_warp.kernels.fused_mlp import CPU_SHARED_LIMIT

    net = _net(18, 171, 256, 2)
    small, big = FusedMLP(net, FusedShape(16, 32, 1)), FusedMLP(net, FusedShape(64, 64, 1))
    for mode in ("forward", "dual", "vjp"):
        assert 0 < small.shared_bytes(mode) < big.shared_bytes(mode)
    assert small.shared_bytes("forward") < small.shared_bytes("dual") < small.shared_bytes("vjp")
    assert big.shared_bytes("vjp") > CPU_SHARED_LIMIT and not big.fits("vjp")
    x = big.inputs(np.zeros((5, 18), np.float32))
    with pytest.raises(ValueError, match=r"64x64/1 .* vjp mode, over 262144"):
        big.vjp(x, big.seeds(np.zeros((5, 171), np.float32)), big.output(5), wp.zeros(x.shape, dtype=float))
    with pytest.raises(ValueError, match="mode must be one of"):
        small.shared_bytes("backward")
    assert small.fits("vjp")
