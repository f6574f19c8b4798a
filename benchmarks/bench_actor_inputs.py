"""Milliseconds per call of the actor's Dreamer inputs (encoder + Algorithm 1's dream), eager against
the CUDA graph of :mod:`pepc_warp.models.graphed`, by batch size, with the shipped models.

This is what every env step of training adds to collection and what a policy-mode tick spends
before the actor. Each row is the median of ``--repeats`` timed calls after ``--warmup`` calls, and
the largest absolute difference between the graph's outputs and the eager ones.

  python benchmarks/bench_actor_inputs.py --out bench_actor_inputs            # CUDA, table last
  python benchmarks/bench_actor_inputs.py --out /tmp/a --device cpu --robots 1 4 --repeats 3
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from pathlib import Path

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)
import torch


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="folder for actor_inputs.csv")
    p.add_argument("--checkpoint", default=None, help="shipped folder or model_<it>.pt (default: the shipped models)")
    p.add_argument("--robots", type=int, nargs="+", default=[1, 64, 512, 4096])
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--device", default=None, help="cuda or cpu (default: cuda if present)")
    args = p.parse_args(argv)
    if min(args.robots) < 1 or args.repeats < 1 or args.warmup < 0:
        p.error("--robots and --repeats must be >= 1 and --warmup >= 0")
    return args


def time_calls(fn, history, warmup: int, repeats: int, cuda: bool) -> float:
    """Median milliseconds of ``fn(history)`` (synchronised around each call on CUDA)."""
    for _ in range(warmup):
        fn(history)
    times = []
    for _ in range(repeats):
        if cuda:
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn(history)
        if cuda:
            torch.cuda.synchronize()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main(argv=None) -> int:
    from pepc_warp.models import set_finite_checks
    from pepc_warp.models._checks import finite_checks_enabled

    checks = finite_checks_enabled()
    try:
        return run(parse_args(argv))
    finally:
        set_finite_checks(checks)  # a caller's (a test's) setting is left as it was


def run(args) -> int:
    from pepc_warp.models import set_finite_checks
    from pepc_warp.models.graphed import GraphedActorInputs
    from pepc_warp.training.shipped import load_trained

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise SystemExit(f"--device {device}: torch sees no CUDA device here")
    cuda = device.startswith("cuda")
    set_finite_checks(False)  # as the controller and the training loop's collection run them
    trained = load_trained(args.checkpoint, device=device)
    if trained.dreamer is None:
        raise SystemExit("bench_actor_inputs: the checkpoint has no encoder and Dreamer")
    horizon = int(trained.train_cfg.dreamer.horizon)
    inputs = GraphedActorInputs(trained.encoder, trained.dreamer, horizon)
    width = trained.encoder.net.in_dim
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in args.robots:
        history = torch.randn(n, width, generator=torch.Generator().manual_seed(n)).to(device)
        eager_ms = time_calls(inputs.eager, history, args.warmup, args.repeats, cuda)
        row = {"robots": n, "horizon": horizon, "eager_ms": eager_ms}
        if cuda:
            graph_ms = time_calls(inputs, history, args.warmup, args.repeats, cuda)
            got, want = inputs(history), inputs.eager(history)
            diff = max(float((a - b).abs().max()) for a, b in zip(got, want, strict=True))
            if not inputs.graphed:
                graph_ms = float("nan")  # the capture failed (warned): both columns timed the eager path
            row.update(graph_ms=graph_ms, speedup=eager_ms / graph_ms, max_abs_diff=diff)
        rows.append(row)
        print(f"[bench_actor_inputs] {row}", flush=True)
        keys = ["robots", "horizon", "eager_ms", "graph_ms", "speedup", "max_abs_diff"]
        with open(args.out / "actor_inputs.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys, restval=float("nan"))
            w.writeheader()
            w.writerows(rows)
    name = torch.cuda.get_device_name() if cuda else "cpu"
    print(f"\n=== actor inputs (encoder + {horizon}-step dream), {name}: ms per call (median of {args.repeats})")
    print("| robots | eager | CUDA graph | speed-up | max abs diff |\n|---|---|---|---|---|")
    for r in rows:
        g = r.get("graph_ms", float("nan"))
        print(f"| {r['robots']} | {r['eager_ms']:.3f} | {g:.3f} | {r.get('speedup', float('nan')):.1f}x | "
              f"{r.get('max_abs_diff', float('nan')):.2e} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
