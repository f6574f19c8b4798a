#!/usr/bin/env python
"""Time the forward (``step``) and inverse (``inverse``) passes of the dynamics variants.

Reports the median over ``--repeats`` timed passes (after ``--warmup``) of one batch of
``--samples`` states, scaled to milliseconds per 10k samples, without autograd and without the
input NaN checks. ``onn_inverse`` is the opaque inverse-dynamics MLP for reference.

Example::

    python benchmarks/bench_models.py --device cuda --samples 10000
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

from pepc_warp.models import set_finite_checks
from pepc_warp.models.onn import OnnConfig, OpaqueInverseDynamics
from pepc_warp.models.variants import VARIANT_NAMES, make_dynamics

EXTRA = ("onn_inverse",)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--samples", type=int, default=10_000, help="batch size of one pass")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--variants", default=",".join(VARIANT_NAMES + EXTRA))
    p.add_argument("--hidden", default="256,256")
    p.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    if args.device == "cuda" and not torch.cuda.is_available():
        p.error("--device cuda requested but CUDA is not available")
    try:
        args.hidden = tuple(int(x) for x in args.hidden.split(","))
    except ValueError:
        p.error(f"--hidden must be comma-separated integers, got {args.hidden!r}")
    args.variants = [n.strip() for n in args.variants.split(",") if n.strip()]
    bad = [n for n in args.variants if n not in VARIANT_NAMES + EXTRA]
    if bad:
        p.error(f"unknown variant(s) {bad}; valid: {', '.join(VARIANT_NAMES + EXTRA)}")
    if args.samples < 1 or args.repeats < 1 or args.warmup < 0:
        p.error("--samples and --repeats must be >= 1, --warmup >= 0")
    return args


def timed(fn, device: str, repeats: int, warmup: int) -> float:
    """Median seconds of ``fn()``."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        if device == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        if device == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    dev = args.device
    set_finite_checks(False)
    g = torch.Generator().manual_seed(0)
    n = args.samples
    z = torch.randn(n, 36, generator=g).to(dev, dtype)
    u = (10 * torch.randn(n, 12, generator=g)).to(dev, dtype)
    qdd = (10 * torch.randn(n, 18, generator=g)).to(dev, dtype)
    scale = 1e3 * 1e4 / n  # seconds per pass -> ms per 10k samples
    name_dev = torch.cuda.get_device_name() if dev == "cuda" else f"CPU, {torch.get_num_threads()} threads"
    print(
        f"device: {name_dev}; batch {n}, {args.repeats} repeats, hidden {args.hidden}, {args.dtype}",
        flush=True,
    )
    rows = []
    with torch.no_grad():
        for name in args.variants:
            if name == "onn_inverse":
                model = OpaqueInverseDynamics(OnnConfig(hidden=args.hidden))
            else:
                model = make_dynamics(name, hidden=args.hidden)
            model = model.to(dev, dtype).eval()
            row = {"variant": name, "planner": model.planner, "forward_ms": None, "inverse_ms": None}
            if hasattr(model, "step"):
                row["forward_ms"] = scale * timed(lambda m=model: m.step(z, u), dev, args.repeats, args.warmup)
            if hasattr(model, "inverse"):
                row["inverse_ms"] = scale * timed(
                    lambda m=model: m.inverse(z[:, :18], z[:, 18:], qdd), dev, args.repeats, args.warmup
                )
            rows.append(row)
            print(f"  {name}: {row}", flush=True)
    set_finite_checks(True)

    def f(x):
        return "-" if x is None else f"{x:.3f}"

    print(f"\nms per 10k samples ({name_dev}, median of {args.repeats})")
    print(f"{'variant':<12} {'planner':<8} {'forward':>9} {'inverse':>9}")
    for r in rows:
        print(f"{r['variant']:<12} {r['planner']:<8} {f(r['forward_ms']):>9} {f(r['inverse_ms']):>9}")
    if args.json:
        args.json.write_text(json.dumps({"device": name_dev, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
