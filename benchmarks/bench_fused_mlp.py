"""The fused MLP forward (``kernels/fused_mlp.py``) against the layer-by-layer path at the planner's
sizes (issue 31): does keeping the activations in shared memory beat the byte floor of the
layer-by-layer passes?

For each network (the mass network 18 -> 256 -> 256 -> 171 and the force network 36 -> 256 -> 256
-> 18, tanh, random weights) and each size (trajectory points per CEM iteration: 8480 at B = 1,
H = 16 and 524288 at B = 4096, H = 8 with the 2^19-point cap), it times:

- ``layers float16``: :func:`~pepc_warp.kernels.mlp.mlp_forward` at ``precision="float16"`` (cuBLAS
  float16 products, Warp epilogues, the inputs in zero-padded rows as the planner stores them);
- ``torch float16``: the same network as ``torch.nn.functional.linear`` and ``tanh`` in half (CUDA);
- ``fused RxC/T``: one launch of the fused kernel with R rows per block, C columns per tile product
  and T threads per block (``--shapes``).

each for the forward pass, forward mode (``dual``: the outputs and the tangents ``J(x) t``) and
reverse mode (``vjp``: the outputs and ``g J(x)``), the last two at twice the forward's FLOPs.

It prints the median time, the achieved TFLOP/s and the speedup over ``layers float16``, and checks
every fused result against float64 NumPy (relative error below ``TOL``). Writes <out>/fused_mlp.csv;
exits 1 if a check fails.

  python benchmarks/bench_fused_mlp.py --out bench_out                     # GPU
  python benchmarks/bench_fused_mlp.py --out /tmp/f --quick --device cpu   # CPU smoke test
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)
import numpy as np
import torch
import warp as wp
from bench_eval_kernels import open_device, timer, write_table

from pepc_warp.kernels.dense_cublas import aligned_width, zero_padded_view
from pepc_warp.kernels.fused_mlp import FusedMLP, FusedShape, dual_reference, vjp_reference
from pepc_warp.kernels.mlp import (
    Scratch,
    dense_dual,
    dense_forward,
    dense_reverse,
    hidden_dtype,
    mlp_forward,
    mlp_weights_from_torch,
)
from pepc_warp.models.mlp import MLP

NETWORKS = {"mass": (18, 171), "force": (36, 18)}
"""Name -> (inputs, outputs) of the planner's networks that are timed ([256, 256] tanh)."""

SIZES = {"B=1 H=16": 8480, "B=4096 H=8": 524288}
"""Label -> trajectory points per CEM iteration."""

QUICK_SIZES = {"quick": 100}

TOL = 1e-2
"""Largest error of the fused result relative to the float64 output's largest magnitude (float16
activations)."""

CHECK_ROWS = 2048
"""Rows checked against float64."""


def parse_shape(text: str) -> FusedShape:
    try:
        return FusedShape.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="folder for fused_mlp.csv")
    p.add_argument("--networks", nargs="+", default=list(NETWORKS), choices=list(NETWORKS))
    p.add_argument("--shapes", nargs="+", type=parse_shape, default=[parse_shape(s) for s in
                   ("16x32/128", "32x32/128", "16x64/128", "32x64/128")], help="fused tile shapes RxC/T")  # fmt: skip
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--device", default=None, help="Warp device (default: cuda:0 if present, else cpu)")
    p.add_argument("--quick", action="store_true", help="one small size, a [32, 32] network, 2 repeats")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.repeats < 1 or args.hidden < 8:
        p.error("--repeats must be >= 1 and --hidden >= 8")
    return args


def flops(dims) -> int:
    """Multiply-adds x 2 per point of a dense network of widths ``dims``."""
    return 2 * sum(a * b for a, b in zip(dims[:-1], dims[1:], strict=False))


def rel_err(got: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(got[: len(ref), : ref.shape[1]] - ref).max() / np.abs(ref).max())


def layers_dual(net, x, t, scratch: Scratch):
    """``() -> (y, ty)``: the layer path's forward mode over the network, the pairs stacked in
    memory so that each layer's two products are one float16 GEMM (as the planner lays them out)."""
    points, device = x.shape[0], x.device
    dims, half = net.dims, hidden_dtype("float16", x.shape[0])

    def pair(cols, dtype):
        buf = wp.zeros((2 * points, cols), dtype=dtype, device=device)
        return buf[:points], buf[points:]

    hidden = [(*pair(dims[i + 1], half), wp.zeros((points, dims[i + 1]), dtype=half, device=device)) for i in (0, 1)]
    (y, ty), s = pair(dims[3], float), wp.zeros((points, dims[3]), dtype=float, device=device)

    def run():
        a, ta = x, t
        for i, (h, th, sh) in enumerate(hidden):
            dense_dual(net.layers[i], dims[i : i + 2], "tanh", a, ta, h, sh, th, precision="float16", temps=scratch)
            a, ta = h, th
        dense_dual(net.layers[2], dims[2:4], "linear", a, ta, y, s, ty, precision="float16", temps=scratch)
        return y, ty

    return run


def layers_vjp(net, x, gy, scratch: Scratch):
    """``() -> (y, gx)``: the layer path's forward pass keeping the activations' derivatives, then
    the adjoint layers (as the planner's inverse dynamics runs them)."""
    points, device = x.shape[0], x.device
    dims, half = net.dims, hidden_dtype("float16", x.shape[0])
    h = [wp.zeros((points, dims[i + 1]), dtype=half, device=device) for i in (0, 1)]
    s = [wp.zeros((points, dims[i + 1]), dtype=half, device=device) for i in (0, 1)]
    g = [wp.zeros((points, dims[i + 1]), dtype=half, device=device) for i in (0, 1)]
    y = wp.zeros((points, dims[3]), dtype=float, device=device)
    gx = wp.zeros((points, dims[0]), dtype=float, device=device)

    def run():
        kw = {"precision": "float16", "temps": scratch}
        dense_forward(net.layers[0], dims[0:2], "tanh", x, h[0], s[0], **kw)
        dense_forward(net.layers[1], dims[1:3], "tanh", h[0], h[1], s[1], **kw)
        dense_forward(net.layers[2], dims[2:4], "linear", h[1], y, **kw)
        dense_reverse(net.layers[2], dims[2:4], gy, g[1], s[1], **kw)
        dense_reverse(net.layers[1], dims[1:3], g[1], g[0], s[0], **kw)
        dense_reverse(net.layers[0], dims[0:2], g[0], gx, **kw)
        return y, gx

    return run


def fits(f: FusedMLP, mode: str) -> bool:
    """Whether a block of ``f`` in ``mode`` fits its device's shared memory (else skipped)."""
    if not f.fits(mode):
        print(f"  skipped: {mode} {f.shape} needs {f.shared_bytes(mode) // 1024} KiB of shared memory")
        return False
    return True


def bench_network(name: str, points: int, hidden: int, shapes, rng, device, timed, repeats) -> list[dict]:
    """The rows of the table for network ``name`` over ``points`` points: forward, forward mode,
    then reverse mode."""
    n_in, n_out = NETWORKS[name]
    torch.manual_seed(int(rng.integers(1 << 30)))
    model = MLP(n_in, n_out, (hidden, hidden), "tanh")
    net = mlp_weights_from_torch(model, device)
    x = rng.uniform(-2.0, 2.0, (points, n_in)).astype(np.float32)
    t = rng.uniform(-1.0, 1.0, (points, n_in)).astype(np.float32)
    gy = rng.uniform(-1.0, 1.0, (points, n_out)).astype(np.float32)
    ref, t_ref = dual_reference(net, x[:CHECK_ROWS], t[:CHECK_ROWS])
    g_ref = vjp_reference(net, x[:CHECK_ROWS], gy[:CHECK_ROWS])[1]
    gflop = flops(net.dims) * points / 1e9
    rows = []

    def row(variant, ms, err=None, pass_="forward"):
        check = "" if err is None else f"rel err {err:.1e}" + ("" if err < TOL else " MISMATCH")
        work = gflop * (1 if pass_ == "forward" else 2)
        rows.append({"network": name, "points": points, "pass": pass_, "variant": variant, "ms": ms,
                     "tflops": work / ms, "check": check})  # fmt: skip
        print(f"  ({name}, {points} points, {pass_}) {variant}: {ms:.4f} ms {check}", flush=True)  # as it goes

    # the layer-by-layer path, inputs in zero-padded rows as the planner writes them
    buf = wp.zeros((2 * points, aligned_width(n_in, wp.float32)), dtype=float, device=device)
    xv, tv = zero_padded_view(buf, points, n_in), zero_padded_view(buf, points, n_in, start=points)
    xv.assign(wp.array(x, dtype=float, device=device))
    tv.assign(wp.array(t, dtype=float, device=device))
    y = wp.zeros((points, n_out), dtype=float, device=device)
    scratch = Scratch(2, points * hidden, device)
    ms = timed(lambda: mlp_forward(net, xv, y, scratch, precision="float16"), repeats) / 1e3
    row("layers float16", ms, rel_err(y.numpy(), ref))
    if device.is_cuda:
        layers = [(lin.weight.detach().half().to(device.alias), lin.bias.detach().half().to(device.alias))
                  for lin in model.layers]  # fmt: skip
        xt = torch.from_numpy(x).half().to(device.alias)

        def torch_forward():
            h = xt
            for i, (w, b) in enumerate(layers):
                h = torch.nn.functional.linear(h, w, b)
                if i < len(layers) - 1:
                    h = torch.tanh(h)
            return h

        with torch.cuda.stream(wp.stream_to_torch(wp.get_stream(device))):
            row("torch float16", timed(torch_forward, repeats) / 1e3)
    fused = [FusedMLP(net, shape) for shape in shapes]
    for f in fused:
        if not fits(f, "forward"):
            continue
        xf, yf = f.inputs(x), f.output(points)
        ms = timed(lambda f=f, a=xf, b=yf: f.forward(a, b), repeats) / 1e3
        row(f"fused {f.shape}", ms, rel_err(yf.numpy(), ref))
    dual = layers_dual(net, xv, tv, scratch)
    ms = timed(dual, repeats) / 1e3
    y, ty = dual()
    row("layers float16", ms, max(rel_err(y.numpy(), ref), rel_err(ty.numpy(), t_ref)), "dual")
    for f in fused:
        if not fits(f, "dual"):
            continue
        xf, tf, yf, tyf = f.inputs(x), f.inputs(t), f.output(points), f.output(points)
        ms = timed(lambda f=f, a=(xf, tf, yf, tyf): f.dual(*a), repeats) / 1e3
        err = max(rel_err(yf.numpy(), ref), rel_err(tyf.numpy(), t_ref))
        row(f"fused {f.shape}", ms, err, "dual")
    gbuf = wp.zeros((points, aligned_width(n_out, wp.float32)), dtype=float, device=device)
    gv = zero_padded_view(gbuf, points, n_out)
    gv.assign(wp.array(gy, dtype=float, device=device))
    vjp = layers_vjp(net, xv, gv, scratch)
    ms = timed(vjp, repeats) / 1e3
    y, gx = vjp()
    row("layers float16", ms, max(rel_err(y.numpy(), ref), rel_err(gx.numpy(), g_ref)), "vjp")
    for f in fused:
        if not fits(f, "vjp"):
            continue
        xf, gf, yf = f.inputs(x), f.seeds(gy), f.output(points)
        gxf = wp.zeros(xf.shape, dtype=float, device=device)
        ms = timed(lambda f=f, a=(xf, gf, yf, gxf): f.vjp(*a), repeats) / 1e3
        err = max(rel_err(yf.numpy(), ref), rel_err(gxf.numpy(), g_ref))
        row(f"fused {f.shape}", ms, err, "vjp")
    for r in rows:
        base = next(b for b in rows if b["pass"] == r["pass"])["ms"]
        r["speedup"] = base / r["ms"]
    return rows


def main(argv=None) -> int:
    args = parse_args(argv)
    device = open_device(args.device, "bench_fused_mlp")
    sizes = QUICK_SIZES if args.quick else SIZES
    hidden = 32 if args.quick else args.hidden
    repeats = 2 if args.quick else args.repeats
    shapes = [FusedShape(16, 16, 64)] if args.quick else args.shapes
    shapes = [s.on(device) for s in shapes]
    rng = np.random.default_rng(args.seed)
    timed = timer(device)
    rows = []
    with wp.ScopedDevice(device):
        for label, points in sizes.items():
            for net in args.networks:
                rows += [{"size": label, **r} for r in bench_network(net, points, hidden, shapes, rng, device, timed,
                                                                      repeats)]  # fmt: skip
    write_table(args.out / "fused_mlp.csv", device, rows)
    print(f"=== MLP passes, median ms ({device.name}, [{hidden}, {hidden}] tanh) ===")
    for r in rows:
        what = f"{r['size']:11s} {r['network']:6s} {r['pass']:7s} {r['variant']:20s}"
        print(f"  {what} {r['ms']:9.4f} ms {r['tflops']:7.2f} TFLOP/s {r['speedup']:6.2f}x  {r['check']}")
    return 1 if any("MISMATCH" in r["check"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
