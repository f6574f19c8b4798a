"""Timeline of inverse-planner control steps on a GPU: which kernels run when, on which stream, and
which of them run alone (the critical path's share that no concurrent branch hides).

The step runs as the planner runs it (one CUDA graph by default, ``--no-graph`` for eager
launches), under ``torch.profiler``, whose CUPTI trace sees every kernel of the process, Warp's,
cuBLAS's and PyTorch's alike, graph nodes included. Per profiled step it reports the span, the time
some kernel was running (busy), the idle rest (launch latency and dependency waits), the summed
kernel time and, by kernel, the time that kernel ran with nothing beside it ("alone"). The median
step's kernels go to ``<out>/timeline.csv`` and a per-stream chart to ``<out>/timeline.png``; the
raw trace to ``<out>/trace.json`` (chrome://tracing, Perfetto).

  python benchmarks/trace_planner.py --out tp                           # paper sizes, B = 1, H = 16
  python benchmarks/trace_planner.py --out tp4 --robots 64 --horizon 8 --no-graph     # eager launches
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
from pathlib import Path

import _bootstrap  # noqa: F401  (pepc_warp from a source tree where it is not installed)
import numpy as np

KERNEL_CATEGORIES = ("kernel", "gpu_memcpy", "gpu_memset")
"""Trace event categories that occupy the GPU."""


@dataclasses.dataclass(frozen=True)
class Span:
    """One kernel (or copy) on the GPU."""

    name: str
    stream: int
    start_us: float
    dur_us: float
    category: str = "kernel"
    """One of :data:`KERNEL_CATEGORIES`."""

    @property
    def end_us(self) -> float:
        return self.start_us + self.dur_us


def short_name(name: str) -> str:
    """A kernel's name without Warp's hash and suffix or a C++ signature: ``warp dense_kernel``."""
    if name.endswith("_cuda_kernel_forward"):
        base = name.removesuffix("_cuda_kernel_forward")
        head, _, tail = base.rpartition("_")
        return "warp " + (head if len(tail) == 8 and all(c in "0123456789abcdef" for c in tail) else base)
    return name.split("(")[0].removeprefix("void ")[:80]


def trace_spans(trace: dict) -> list[Span]:
    """The GPU spans of a chrome trace (``torch.profiler``'s ``export_chrome_trace``), by start."""
    events = trace.get("traceEvents", trace) if isinstance(trace, dict) else trace
    spans = []
    for e in events:
        if e.get("ph") != "X" or e.get("cat") not in KERNEL_CATEGORIES:
            continue
        stream = e.get("args", {}).get("stream", e.get("tid", 0))
        spans.append(Span(short_name(str(e["name"])), int(stream), float(e["ts"]), float(e.get("dur", 0.0)), e["cat"]))
    return sorted(spans, key=lambda s: s.start_us)


def split_steps(spans: list[Span], steps: int) -> list[list[Span]]:
    """``spans`` cut into ``steps`` groups at the ``steps - 1`` longest idle gaps (the host syncs
    between profiled steps)."""
    if steps < 1 or len(spans) < steps:
        raise ValueError(f"cannot split {len(spans)} GPU spans into {steps} steps")
    ends = np.maximum.accumulate(np.array([s.end_us for s in spans]))
    gaps = np.array([spans[i + 1].start_us - ends[i] for i in range(len(spans) - 1)])
    cuts = sorted(np.argsort(-gaps, kind="stable")[: steps - 1] + 1) if steps > 1 else []
    bounds = [0, *cuts, len(spans)]
    return [spans[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


@dataclasses.dataclass(frozen=True)
class StepSummary:
    """One step's timeline, in microseconds."""

    span_us: float
    """First start to last end."""
    busy_us: float
    """Time with at least one kernel running."""
    kernel_us: float
    """Sum of the kernels' durations (> busy where branches overlap)."""
    kernels: int
    alone_us: dict[str, float]
    """Per kernel name, the time it ran with no other kernel beside it."""
    total_us: dict[str, float]
    count: dict[str, int]

    @property
    def idle_us(self) -> float:
        return self.span_us - self.busy_us


def summarize(spans: list[Span]) -> StepSummary:
    """Span, busy time (union of the intervals), summed kernel time and each name's time alone (a
    sweep over the interval ends)."""
    if not spans:
        raise ValueError("no GPU spans to summarize")
    # ends before starts at equal times: kernels back to back do not overlap
    points = [(s.start_us, 1, i) for i, s in enumerate(spans)] + [(s.end_us, -1, i) for i, s in enumerate(spans)]
    points.sort(key=lambda p: (p[0], p[1]))
    active: set[int] = set()
    busy = 0.0
    alone: dict[str, float] = {}
    last = points[0][0]
    for t, kind, i in points:
        if active:
            busy += t - last
            if len(active) == 1:
                (only,) = active
                alone[spans[only].name] = alone.get(spans[only].name, 0.0) + t - last
        last = t
        if kind == 1:
            active.add(i)
        else:
            active.discard(i)
    total: dict[str, float] = {}
    count: dict[str, int] = {}
    for s in spans:
        total[s.name] = total.get(s.name, 0.0) + s.dur_us
        count[s.name] = count.get(s.name, 0) + 1
    return StepSummary(
        span_us=max(s.end_us for s in spans) - spans[0].start_us,
        busy_us=busy,
        kernel_us=sum(total.values()),
        kernels=len(spans),
        alone_us=alone,
        total_us=total,
        count=count,
    )


def parse_args(argv=None):
    from pepc_warp.kernels.mlp import PRECISIONS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--robots", type=int, default=1)
    p.add_argument("--horizon", type=int, default=16)
    p.add_argument("--samples", type=int, default=None, help="Gaussian samples per robot (default: the paper's)")
    p.add_argument("--policy-samples", type=int, default=None, help="samples around the RL rollout (paper's)")
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--precision", default="float16", choices=PRECISIONS)
    p.add_argument("--steps", type=int, default=5, help="control steps profiled (the median one is written out)")
    p.add_argument("--no-graph", action="store_true", help="eager launches instead of one CUDA graph per step")
    p.add_argument("--device", default="cuda:0", help="a CUDA device")
    p.add_argument("--top", type=int, default=20, help="kernels listed")
    return p.parse_args(argv)


def profile_steps(planner, z, steps: int, trace_path: Path) -> list[Span]:
    """GPU spans of ``steps`` control steps (the step is warmed up and captured first)."""
    import torch
    import warp as wp
    from torch.profiler import ProfilerActivity, profile

    for _ in range(3):  # compile, capture, replay
        planner.plan(z)
    wp.synchronize_device(planner.device)
    with profile(activities=[ProfilerActivity.CUDA]) as prof:
        for _ in range(steps):
            planner.plan(z)
            wp.synchronize_device(planner.device)
    torch.cuda.synchronize()
    prof.export_chrome_trace(str(trace_path))
    with open(trace_path) as f:
        return trace_spans(json.load(f))


def write_outputs(out: Path, spans: list[Span], title: str) -> None:
    """``timeline.csv`` (kernels of one step, times from its start) and ``timeline.png``."""
    t0 = spans[0].start_us
    with open(out / "timeline.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["kernel", "stream", "start_us", "dur_us"])
        for s in spans:
            w.writerow([s.name, s.stream, f"{s.start_us - t0:.3f}", f"{s.dur_us:.3f}"])
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib missing: no plot")
        return
    streams = sorted({s.stream for s in spans})
    families = sorted({s.name for s in spans})
    colors = plt.get_cmap("tab20")
    fig, ax = plt.subplots(figsize=(14, 1.0 + 0.5 * len(streams)))
    for s in spans:
        row = streams.index(s.stream)
        ax.barh(row, s.dur_us, left=s.start_us - t0, height=0.8, color=colors(families.index(s.name) % 20))
    ax.set_yticks(range(len(streams)), [f"stream {s}" for s in streams])
    ax.set_xlabel("time from the step's first kernel [us]")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out / "timeline.png", dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    args = parse_args(argv)
    import warp as wp

    from pepc_warp.planning import InverseDynamicsPlanner, PlannerConfig, random_networks, warp_networks

    try:
        device = wp.get_device(args.device)
    except (RuntimeError, ValueError) as exc:
        raise SystemExit(f"trace_planner: no device {args.device!r} ({exc})") from exc
    if not device.is_cuda:
        raise SystemExit(f"trace_planner: needs a CUDA device (CUPTI kernel trace), got {args.device!r}")
    if args.steps < 1:
        raise SystemExit(f"trace_planner: --steps must be >= 1, got {args.steps}")
    args.out.mkdir(parents=True, exist_ok=True)
    cfg = PlannerConfig(horizon=args.horizon, precision=args.precision, use_graph=not args.no_graph)
    sizes = {"samples": args.samples, "policy_samples": args.policy_samples}
    cfg = dataclasses.replace(cfg, **{k: v for k, v in sizes.items() if v is not None})
    nets = warp_networks(random_networks(hidden=tuple(args.hidden), mass_kind="full", seed=0), device)
    planner = InverseDynamicsPlanner(nets, cfg, args.robots, device)
    z = np.zeros((args.robots, 36), dtype=np.float32)
    z[:, 2] = 0.3
    spans = profile_steps(planner, z, args.steps, args.out / "trace.json")
    if not any(s.category == "kernel" for s in spans):
        hint = "" if args.no_graph else "; try --no-graph (eager launches)"
        raise SystemExit(f"trace_planner: the profiler recorded no GPU kernels (CUPTI unavailable?){hint}")
    steps = split_steps(spans, args.steps)
    summaries = [summarize(s) for s in steps]
    mid = int(np.argsort([s.span_us for s in summaries])[len(summaries) // 2])
    best = summaries[mid]
    what = (f"H={args.horizon} B={args.robots} S={cfg.total_samples} {args.precision} "
            f"{'eager' if args.no_graph else 'graph'} on {device.name}")  # fmt: skip
    write_outputs(args.out, steps[mid], f"one inverse-planner step, {what}")
    print(f"timeline of one inverse-planner step ({what}), median of {args.steps} by span:")
    print(f"  span {best.span_us:.1f} us, busy {best.busy_us:.1f} us, idle {best.idle_us:.1f} us "
          f"({100 * best.idle_us / best.span_us:.0f}%), kernels {best.kernels} summing to {best.kernel_us:.1f} us "
          f"(overlap {best.kernel_us / max(best.busy_us, 1e-9):.2f}x)")  # fmt: skip
    print(f"  spans of all {args.steps} steps [us]: " + " ".join(f"{s.span_us:.1f}" for s in summaries))
    print(f"  {'alone us':>9} {'total us':>9} {'launches':>8}  kernel (by time alone)")
    for name in sorted(best.total_us, key=lambda n: -best.alone_us.get(n, 0.0))[: args.top]:
        print(f"  {best.alone_us.get(name, 0.0):9.1f} {best.total_us[name]:9.1f} {best.count[name]:8d}  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
