"""Bandwidth of the cuBLAS-path epilogues (:mod:`pepc_warp.kernels.dense_epilogue`), against a plain
copy and PyTorch's own elementwise kernels on the same operands.

Each epilogue (``forward``: y, s from z; ``dual``: y, s, t from z, zt; ``scale``: g from z, s), and
a plain ``copy`` of z (the bandwidth the same launch shape reaches without arithmetic), runs in the
layout its operands allow (``vec``: 16-byte vectors, ``flat``, ``2d``) over (rows, width) operands of
each ``--dtypes`` (float16 is the storage of the planner's float16 layers), tanh: one CUDA graph of
``--launches`` launches, CUDA events, the median of ``--repeats`` graphs. The table gives
microseconds per launch, the achieved GB/s (every operand read or written once) and the speed-up
over PyTorch eager ops (CUDA); values are checked against NumPy (the largest difference is printed).

  python benchmarks/bench_epilogue.py --out bench_epilogue            # CUDA, prints a table last
  python benchmarks/bench_epilogue.py --out /tmp/e --device cpu --rows 64 --launches 1 --repeats 1
"""

from __future__ import annotations

import argparse
import csv
import statistics
import time
from pathlib import Path
from typing import Any

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)
import numpy as np
import warp as wp

from pepc_warp.kernels import dense_epilogue as ep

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


def _expected(pass_: str, z: np.ndarray, zt: np.ndarray, bias: np.ndarray) -> tuple[np.ndarray, ...]:
    """The pass's outputs in float64 NumPy (tanh)."""
    y = np.tanh(z + bias)
    s = 1.0 - y * y
    return {"forward": (y, s), "dual": (y, s, zt * s), "scale": (z * zt,), "copy": (z,)}[pass_]


def _bench_shape(rows: int, cols: int, dtype_name: str, args, device, rng) -> list[dict]:
    """Every pass in the layout its operands allow (and torch) for one (rows, width, dtype)."""
    wdtype, ndtype = DTYPES[dtype_name]

    def arr(scale=1.0):
        return wp.array((rng.standard_normal((rows, cols)) * scale).astype(ndtype), dtype=wdtype, device=device)

    z, zt = arr(2.0), arr()
    bias = wp.array(rng.standard_normal(cols).astype(np.float32), dtype=float, device=device)
    y, s, t_out = (wp.zeros((rows, cols), dtype=wdtype, device=device) for _ in range(3))
    layout = ep.layout(z, zt, y, s, t_out)
    calls = {
        "forward": lambda: ep.forward_epilogue(z, bias, "tanh", y, s),
        "dual": lambda: ep.dual_epilogue(z, zt, bias, "tanh", y, s, t_out),
        "scale": lambda: ep.scale_epilogue(z, zt, t_out),
        "copy": lambda: _copy(layout, z, t_out),
    }
    outputs = {"forward": (y, s), "dual": (y, s, t_out), "scale": (t_out,), "copy": (t_out,)}
    inputs = [a.numpy().astype(np.float64) for a in (z, zt, bias)]
    results = []
    for pass_ in PASSES:
        nbytes = wp.types.type_size_in_bytes(wdtype) * rows * cols * OPERANDS[pass_]
        row = dict(pass_=pass_, rows=rows, width=cols, dtype=dtype_name)
        sec = _time(calls[pass_], device, args.launches, args.repeats)
        got = [o.numpy().astype(np.float64) for o in outputs[pass_]]
        diff = max(float(np.abs(a - b).max()) for a, b in zip(got, _expected(pass_, *inputs), strict=True))
        torch_sec = float("nan")
        if device.is_cuda:
            import torch

            t = [wp.to_torch(a) for a in (z, zt, bias, y, s, t_out)]
            t[2] = t[2].to(t[0].dtype)
            with torch.cuda.stream(wp.stream_to_torch(wp.get_stream(device))):  # the stream Warp captures
                torch_sec = _time(_torch_fn(pass_, t), device, args.launches, args.repeats)
        results.append(dict(row, layout=layout, us=sec * 1e6, gbps=nbytes / sec * 1e-9, torch_us=torch_sec * 1e6,
                            speedup=torch_sec / sec, max_diff=diff))  # fmt: skip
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
        fields = ["pass", "dtype", "rows", "width", "layout", "us", "gbps", "torch_us", "speedup", "max_diff"]
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in results:
            w.writerow({"pass": r["pass_"], **{k: v for k, v in r.items() if k != "pass_"}})
    print(f"=== epilogues, tanh ({device.name if device.is_cuda else 'cpu'}) ===")
    head = ("pass", "dtype", "rows", "width", "layout", "us", "GB/s", "vs torch", "max diff")
    print("{:8s} {:7s} {:>7s} {:>5s} {:6s} {:>9s} {:>7s} {:>8s} {:>9s}".format(*head))
    for r in results:
        print(f"{r['pass_']:8s} {r['dtype']:7s} {r['rows']:7d} {r['width']:5d} {r['layout']:6s} {r['us']:9.2f} "
              f"{r['gbps']:7.0f} "
              f"{r['speedup']:7.2f}x {r['max_diff']:9.2e}")  # fmt: skip
    return results


if __name__ == "__main__":
    main()
