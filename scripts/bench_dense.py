"""Throughput of the dense-layer tile kernels (forward / dual / reverse) by tile shape and precision.

The planner's evaluation is a chain of 256-wide dense layers over H * B * S trajectory points
(8480 rows per iteration at H=16, B=1; 524288 at H=8, B=4096 under the point cap); this sweep
times one layer of each pass for every tile shape (``M,N,K,BLOCK``) and GEMM precision, the
``cublas`` backend (cuBLAS products + Warp epilogues), bare ``torch.mm`` + tanh and (``--warp-nn``)
warp-nn's ``Linear`` + ``Tanh`` modules, so that the planner's GEMM path is chosen by measurement.
Rows up to ``SMALL_BATCH_ROWS`` run the SIMT kernels whatever the tile shape (``impl`` = simt).
Each configuration is one CUDA graph of ``--launches`` launches, timed with CUDA events; the table
gives the median over ``--repeats`` graphs in microseconds per launch and the achieved TFLOP/s
(2 * rows * in * out per product; the dual pass does two products).

  python scripts/bench_dense.py --out bench_dense                 # CUDA sweep, prints a table last
  python scripts/bench_dense.py --out /tmp/d --device cpu --rows 64 --launches 1 --repeats 1
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp_cache"))
try:  # a plain source checkout (no `pip install -e .`), e.g. on a bare GPU machine
    import pepc_warp.kernels  # noqa: F401
except ImportError:
    sys.path.insert(0, str(ROOT))
    import pepc_warp

    pepc_warp.__path__.append(str(ROOT))  # kernels/ installs as pepc_warp.kernels

import warp as wp  # noqa: E402

from pepc_warp.kernels.mlp import (  # noqa: E402
    PRECISIONS,
    SMALL_BATCH_ROWS,
    TileConfig,
    dense_dual,
    dense_forward,
    dense_reverse,
    mlp_weights_from_torch,
    set_tile_config,
)

PASSES = ("forward", "dual", "reverse")
DEFAULT_TILES = ("32,64,32,128", "32,64,64,128", "64,64,32,128", "64,64,64,256", "32,128,32,128", "64,128,32,256")


def parse_tiles(text: str) -> TileConfig:
    try:
        m, n, k, block = (int(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"tile shape must be 'M,N,K,BLOCK' integers, got {text!r}") from exc
    if min(m, n, k, block) < 1 or block % 32:
        raise argparse.ArgumentTypeError(f"tile sizes must be positive and BLOCK a multiple of 32, got {text!r}")
    return TileConfig(m, n, k, block)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="folder for dense.csv")
    p.add_argument("--rows", type=int, nargs="+", default=[1, 8480, 524288], help="points per launch")
    p.add_argument("--width", type=int, nargs=2, default=[256, 256], metavar=("IN", "OUT"))
    p.add_argument("--tiles", type=parse_tiles, nargs="+", default=[parse_tiles(t) for t in DEFAULT_TILES])
    p.add_argument("--precisions", nargs="+", default=list(PRECISIONS), choices=PRECISIONS)
    p.add_argument("--passes", nargs="+", default=list(PASSES), choices=PASSES)
    p.add_argument("--launches", type=int, default=20, help="launches per timed graph")
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--no-torch", action="store_true", help="skip the bare torch.mm reference")
    p.add_argument("--no-cublas", action="store_true", help="skip the cublas backend (products + Warp epilogues)")
    p.add_argument(
        "--warp-nn",
        action="store_true",
        help="also time warp-nn's Linear + Tanh modules on the same layer (forward only; float32; needs warp-nn)",
    )
    p.add_argument("--device", default=None, help="Warp device (default: cuda:0 if present)")
    args = p.parse_args(argv)
    if min(args.rows) < 1 or args.launches < 1 or args.repeats < 1:
        p.error("--rows, --launches and --repeats must be positive")
    return args


def _layer(n_in: int, n_out: int, device):
    import torch

    from pepc_warp.models.mlp import MLP

    torch.manual_seed(0)
    return mlp_weights_from_torch(MLP(n_in, n_out, (), "tanh"), device).layers[0]


def _error(pass_: str, rows: int, layer, inputs, outputs) -> float:
    """Largest relative error of the last launch's outputs against float64 torch on the same device."""
    import torch

    x, t, g, s_in = (wp.to_torch(a[:rows]).double() for a in inputs)
    y, _, t_out, g_out = (wp.to_torch(a[:rows]).double() for a in outputs)
    w = wp.to_torch(layer.weight).double()
    b = wp.to_torch(layer.bias).double()

    def rel(a, ref):
        return float((a - ref).abs().max() / ref.abs().max().clamp_min(1e-30))

    z = x @ w.T + b
    if pass_ == "forward":
        return rel(y, torch.tanh(z))
    if pass_ == "dual":
        sd = 1.0 - torch.tanh(z) ** 2
        return max(rel(y, torch.tanh(z)), rel(t_out, (t @ w.T) * sd))
    return rel(g_out, (g @ w) * s_in)


def _time(fn, device, launches: int, repeats: int) -> float:
    """Median seconds per call of ``fn`` (graph of ``launches`` calls on CUDA)."""
    fn()  # compile / load
    if device.is_cuda:
        with wp.ScopedCapture(device=device) as cap:
            for _ in range(launches):
                fn()
        wp.capture_launch(cap.graph)
        times = []
        for _ in range(repeats):
            start, end = wp.Event(device, enable_timing=True), wp.Event(device, enable_timing=True)
            wp.record_event(start)
            wp.capture_launch(cap.graph)
            wp.record_event(end)
            wp.synchronize_device(device)
            times.append(wp.get_event_elapsed_time(start, end) * 1e-3 / launches)
        return statistics.median(times)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(launches):
            fn()
        wp.synchronize_device(device)
        times.append((time.perf_counter() - t0) / launches)
    return statistics.median(times)


def _torch_time(rows: int, n_in: int, n_out: int, precision: str, launches: int, repeats: int):
    import torch

    if not torch.cuda.is_available():
        return None
    dtype = torch.float16 if precision == "float16" else torch.float32
    torch.backends.cuda.matmul.allow_tf32 = precision == "tf32"
    x = torch.randn(rows, n_in, device="cuda", dtype=dtype)
    w = torch.randn(n_in, n_out, device="cuda", dtype=dtype)
    b = torch.randn(n_out, device="cuda", dtype=dtype)
    y = torch.empty(rows, n_out, device="cuda", dtype=dtype)

    def run():
        torch.addmm(b, x, w, out=y)
        torch.tanh_(y)

    stream = torch.cuda.Stream()
    with torch.cuda.stream(stream):
        for _ in range(3):
            run()
    torch.cuda.synchronize()
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        for _ in range(launches):
            run()
    graph.replay()
    times = []
    for _ in range(repeats):
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        graph.replay()
        end.record()
        torch.cuda.synchronize()
        times.append(start.elapsed_time(end) * 1e-3 / launches)
    torch.backends.cuda.matmul.allow_tf32 = False
    return statistics.median(times)


def _warp_nn_forward(layer, n_in: int, n_out: int, device):
    """``y = tanh(x W^T + b)`` through warp-nn's modules (NVIDIA's Warp-native NN library: a tile
    GEMM per Linear, the activation a kernel of its own), with this layer's weights."""
    try:
        from warp_nn import nn as wnn
    except ImportError as exc:
        raise SystemExit("--warp-nn needs the warp-nn package: pip install warp-nn") from exc
    with wp.ScopedDevice(device):
        lin = wnn.Linear(n_in, n_out, initialize_parameters=False, requires_grad=False)
        act = wnn.Tanh(requires_grad=False)
    wp.copy(lin.weight.data, layer.weight)
    wp.copy(lin.bias.data, layer.bias.reshape((n_out, 1)))
    return lambda x: act(lin(x))


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    device = wp.get_device(args.device or ("cuda:0" if wp.is_cuda_available() else "cpu"))
    n_in, n_out = args.width
    layer = _layer(n_in, n_out, device)
    rng = np.random.default_rng(0)
    max_rows = max(args.rows)

    def buf(cols):
        return wp.array(rng.standard_normal((max_rows, cols)).astype(np.float32), dtype=float, device=device)

    x, t, g = buf(n_in), buf(n_in), buf(n_out)
    y, s, t_out, g_out, s_in = buf(n_out), buf(n_out), buf(n_out), buf(n_in), buf(n_in)
    rows_out = []
    print(f"device: {device.name} ({device}); layer {n_in} -> {n_out}; warp {wp.config.version}", flush=True)
    configs = [(tiles, "tile") for tiles in args.tiles]
    if not args.no_cublas:
        configs.append((args.tiles[0], "cublas"))
    for tiles, backend in configs:
        set_tile_config(tiles)
        for precision in args.precisions:
            for rows in args.rows:
                if backend == "cublas" and rows <= SMALL_BATCH_ROWS:
                    continue  # the SIMT kernels either way
                for pass_ in args.passes:
                    if pass_ == "forward":

                        def fn(r=rows, p=precision, b=backend):
                            dense_forward(layer, (n_in, n_out), "tanh", x[:r], y[:r], s[:r], precision=p, backend=b)

                    elif pass_ == "dual":

                        def fn(r=rows, p=precision, b=backend):
                            dense_dual(layer, (n_in, n_out), "tanh", x[:r], t[:r], y[:r], s[:r], t_out[:r], p, b)

                    else:

                        def fn(r=rows, p=precision, b=backend):
                            dense_reverse(layer, (n_in, n_out), g[:r], g_out[:r], s_in[:r], precision=p, backend=b)

                    sec = _time(fn, device, args.launches, args.repeats)
                    err = _error(pass_, rows, layer, (x, t, g, s_in), (y, s, t_out, g_out))
                    flop = 2.0 * rows * n_in * n_out * (2 if pass_ == "dual" else 1)
                    impl = "simt" if rows <= SMALL_BATCH_ROWS else ("warp" if backend == "tile" else "cublas")
                    row = {
                        "impl": impl,
                        "tiles": f"{tiles.m},{tiles.n},{tiles.k},{tiles.block_dim}" if impl == "warp" else impl,
                        "precision": precision,
                        "pass": pass_,
                        "rows": rows,
                        "us": sec * 1e6,
                        "tflops": flop / sec / 1e12,
                        "rel_err": err,
                    }
                    rows_out.append(row)
                    print(f"{row['tiles']:>14} {precision:8} {pass_:8} rows={rows:7d} {row['us']:9.2f} us "
                          f"{row['tflops']:7.2f} TFLOP/s  rel err {err:.1e}", flush=True)  # fmt: skip
    if args.warp_nn and "forward" in args.passes:
        forward_nn = _warp_nn_forward(layer, n_in, n_out, device)
        for rows in args.rows:
            xr = x[:rows]
            out = {}

            def fn(xr=xr, out=out):
                out["y"] = forward_nn(xr)

            sec = _time(fn, device, args.launches, args.repeats)
            err = _error("forward", rows, layer, (x, t, g, s_in), (out["y"], s, t_out, g_out))
            row = {"impl": "warp_nn", "tiles": "Linear+Tanh", "precision": "float32", "pass": "forward", "rows": rows,
                   "us": sec * 1e6, "tflops": 2.0 * rows * n_in * n_out / sec / 1e12, "rel_err": err}  # fmt: skip
            rows_out.append(row)
            print(f"{row['tiles']:>14} float32  forward  rows={rows:7d} {row['us']:9.2f} us {row['tflops']:7.2f} "
                  f"TFLOP/s  rel err {err:.1e}", flush=True)  # fmt: skip
    if not args.no_torch and device.is_cuda:
        for precision in args.precisions:
            for rows in args.rows:
                sec = _torch_time(rows, n_in, n_out, precision, args.launches, args.repeats)
                flop = 2.0 * rows * n_in * n_out
                row = {"impl": "torch", "tiles": "torch.mm", "precision": precision, "pass": "forward", "rows": rows}
                rows_out.append({**row, "us": sec * 1e6, "tflops": flop / sec / 1e12, "rel_err": ""})
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "dense.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows_out[0]))
        writer.writeheader()
        writer.writerows(rows_out)
    _print_table(rows_out, args)
    return rows_out


def _print_table(rows_out: list[dict], args) -> None:
    print(f"=== dense layer {args.width[0]}->{args.width[1]}, us per launch (TFLOP/s), median of {args.repeats} ===")
    for pass_ in args.passes:
        for rows in args.rows:
            cells = [r for r in rows_out if r["pass"] == pass_ and r["rows"] == rows]
            best = min(cells, key=lambda r: r["us"])
            print(f"{pass_} rows={rows}: best {best['impl']} {best['tiles']} {best['precision']} {best['us']:.1f} us")
            for r in sorted(cells, key=lambda r: r["us"])[:6]:
                print(f"    {r['impl']:5} {r['tiles']:>14} {r['precision']:8} {r['us']:9.1f} us {r['tflops']:7.2f}")


if __name__ == "__main__":
    main()
