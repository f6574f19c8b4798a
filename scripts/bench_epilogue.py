"""Bandwidth of the cuBLAS-path epilogues (:mod:`pepc_warp.kernels.dense_epilogue`) by operand
layout, against PyTorch's own elementwise kernels on the same operands.

Each epilogue (``forward``: y, s from z; ``dual``: y, s, t from z, zt; ``scale``: g from z, s), and
a plain ``copy`` of z (the bandwidth each layout's launch reaches without arithmetic), is timed in
every layout (``vec``: 16-byte vectors, ``flat``, ``2d``) over (rows, width) operands of each
``--dtypes`` (float32; float16 is the storage of the planner's float16 layers): one CUDA
graph of ``--launches`` launches, CUDA events, the median of ``--repeats`` graphs. The table gives
microseconds per launch, the achieved GB/s (every operand read or written once) and the speed-up
over the ``2d`` layout; ``torch`` is the same arithmetic in PyTorch eager ops (tanh only), as a
bandwidth reference. Values of every layout are checked against ``2d`` (the largest difference is
printed).

  python scripts/bench_epilogue.py --out bench_epilogue            # CUDA, prints a table last
  python scripts/bench_epilogue.py --out /tmp/e --device cpu --rows 64 --launches 1 --repeats 1
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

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

from pepc_warp.kernels import dense_epilogue as ep  # noqa: E402

DTYPES = {"float32": (wp.float32, np.float32), "float16": (wp.float16, np.float16)}

PASSES = ("forward", "dual", "scale", "copy")
OPERANDS = {"forward": 3, "dual": 5, "scale": 3, "copy": 2}
"""Operand streams of each pass (forward: reads z, writes y and s; the bias is left out)."""


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="folder for epilogue.csv")
    p.add_argument("--rows", type=int, nargs="+", default=[8480, 524288], help="points per launch")
    p.add_argument("--widths", type=int, nargs="+", default=[256, 171])
    p.add_argument("--dtypes", nargs="+", default=list(DTYPES), choices=list(DTYPES), help="operand storage")
    p.add_argument("--activation", default="tanh", choices=["tanh", "softplus", "elu", "relu", "silu"])
    p.add_argument("--launches", type=int, default=20, help="launches per timed graph")
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--device", default=None, help="Warp device (default: cuda:0 if present)")
    args = p.parse_args(argv)
    if min(args.rows) < 1 or min(args.widths) < 1 or args.launches < 1 or args.repeats < 1:
        p.error("--rows, --widths, --launches and --repeats must be positive")
    return args


@wp.kernel(enable_backward=False)
def copy_flat_kernel(x_in: wp.array(dtype=Any), y_out: wp.array(dtype=Any)):
    """One element (a float or a 16-byte vector of the ``vec`` layout) per thread."""
    i = wp.tid()
    y_out[i] = x_in[i]


@wp.kernel(enable_backward=False)
def copy_2d_kernel(x_in: wp.array2d(dtype=Any), y_out: wp.array2d(dtype=Any)):
    p, j = wp.tid()
    y_out[p, j] = x_in[p, j]


def _copy(layout: str, x: wp.array, y: wp.array) -> None:
    """``copy`` pass: the bandwidth this layout's launch shape reaches with no arithmetic."""
    if layout == "2d":
        wp.launch(copy_2d_kernel, dim=x.shape, inputs=[x], outputs=[y], device=x.device)
        return
    xv, yv = ep._views(layout, x, y)
    wp.launch(copy_flat_kernel, dim=xv.shape, inputs=[xv], outputs=[yv], device=x.device)


def _time(fn, device, launches: int, repeats: int) -> float:
    """Median seconds per call of ``fn`` (a graph of ``launches`` calls on CUDA)."""
    fn()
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


def _torch_fn(pass_: str, t):
    """The pass in PyTorch eager ops on the same tensors (tanh)."""
    import torch

    z, zt, bias, y, s, t_out = t

    def forward():
        torch.add(z, bias, out=y)
        torch.tanh_(y)
        torch.mul(y, y, out=s)
        torch.neg_(s).add_(1.0)

    def dual():
        forward()
        torch.mul(zt, s, out=t_out)

    def scale():
        torch.mul(z, zt, out=t_out)

    def copy():
        t_out.copy_(z)

    return {"forward": forward, "dual": dual, "scale": scale, "copy": copy}[pass_]


def _bench_shape(rows: int, cols: int, dtype_name: str, args, device, rng) -> list[dict]:
    """Every pass in every layout the width allows (and torch) for one (rows, width, dtype)."""
    wdtype, ndtype = DTYPES[dtype_name]

    def arr(scale=1.0):
        return wp.array((rng.standard_normal((rows, cols)) * scale).astype(ndtype), dtype=wdtype, device=device)

    z, zt = arr(2.0), arr()
    bias = wp.array(rng.standard_normal(cols).astype(np.float32), dtype=float, device=device)
    y, s, t_out = (wp.zeros((rows, cols), dtype=wdtype, device=device) for _ in range(3))
    per_vec = 16 // wp.types.type_size_in_bytes(wdtype)
    calls = {
        "forward": lambda layout: ep.forward_epilogue(z, bias, args.activation, y, s),
        "dual": lambda layout: ep.dual_epilogue(z, zt, bias, args.activation, y, s, t_out),
        "scale": lambda layout: ep.scale_epilogue(z, zt, t_out),
        "copy": lambda layout: _copy(layout, z, t_out),
    }
    outputs = {"forward": (y, s), "dual": (y, s, t_out), "scale": (t_out,), "copy": (t_out,)}
    results = []
    for pass_ in PASSES:
        nbytes = wp.types.type_size_in_bytes(wdtype) * rows * cols * OPERANDS[pass_]
        row = dict(pass_=pass_, rows=rows, width=cols, dtype=dtype_name)
        reference, base = None, None
        for layout in reversed(ep.LAYOUTS):  # 2d first: the reference values and time
            if layout == "vec" and cols % per_vec:
                continue
            ep.force_layout(layout)
            try:
                sec = _time(lambda c=calls[pass_], lay=layout: c(lay), device, args.launches, args.repeats)
                got = [o.numpy().copy() for o in outputs[pass_]]
            finally:
                ep.force_layout(None)
            if reference is None:
                reference, base = got, sec
            diff = max(float(np.abs(a - b).max()) for a, b in zip(got, reference, strict=True))
            results.append(dict(row, layout=layout, us=sec * 1e6, gbps=nbytes / sec * 1e-9, speedup=base / sec,
                                max_diff=diff))  # fmt: skip
        if device.is_cuda and args.activation == "tanh":
            import torch

            t = [wp.to_torch(a) for a in (z, zt, bias, y, s, t_out)]
            t[2] = t[2].to(t[0].dtype)
            with torch.cuda.stream(wp.stream_to_torch(wp.get_stream(device))):  # the stream Warp captures
                sec = _time(_torch_fn(pass_, t), device, args.launches, args.repeats)
            results.append(dict(row, layout="torch", us=sec * 1e6, gbps=nbytes / sec * 1e-9, speedup=base / sec,
                                max_diff=float("nan")))  # fmt: skip
    return results


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    wp.init()
    device = wp.get_device(args.device) if args.device else wp.get_device("cuda:0" if wp.is_cuda_available() else "cpu")
    rng = np.random.default_rng(0)
    results = [
        r
        for dtype in args.dtypes
        for rows in args.rows
        for cols in args.widths
        for r in _bench_shape(rows, cols, dtype, args, device, rng)
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "epilogue.csv", "w", newline="") as f:
        fields = ["pass", "dtype", "rows", "width", "layout", "us", "gbps", "speedup", "max_diff"]
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in results:
            w.writerow({"pass": r["pass_"], **{k: v for k, v in r.items() if k != "pass_"}})
    print(f"=== epilogues, {args.activation} ({device.name if device.is_cuda else 'cpu'}) ===")
    head = ("pass", "dtype", "rows", "width", "layout", "us", "GB/s", "vs 2d", "max diff")
    print("{:8s} {:7s} {:>7s} {:>5s} {:6s} {:>9s} {:>7s} {:>6s} {:>9s}".format(*head))
    for r in results:
        print(f"{r['pass_']:8s} {r['dtype']:7s} {r['rows']:7d} {r['width']:5d} {r['layout']:6s} {r['us']:9.2f} "
              f"{r['gbps']:7.0f} "
              f"{r['speedup']:5.2f}x {r['max_diff']:9.2e}")  # fmt: skip
    return results


if __name__ == "__main__":
    main()
