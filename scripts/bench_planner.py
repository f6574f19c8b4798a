"""Latency per control step of the planners vs horizon and robot count, and the issue's targets.

Methods:
  inverse_warp         InverseDynamicsPlanner (Warp kernels, one CUDA graph per control step)
  inverse_warp_fused   the same with the Lagrangian networks on the fused kernels (PlannerConfig.fused = --fused)
  inverse_torch        the same algorithm in plain eager PyTorch (autograd for C qdot and G)
  inverse_torch_graph  that PyTorch step replayed from one CUDA graph (GraphedTorchInversePlanner; CUDA)
  inverse_torch_compile  that PyTorch step through torch.compile (not in the default methods: slow to build)
  forward_delan        ForwardDynamicsPlanner, diagonal mass matrix (DeLaN)
  forward_lnn_forward  ForwardDynamicsPlanner, full mass matrix, Cholesky solves (LNN-Forward)

Each configuration: the median of --repeats control steps after --warmup (fewer, at least 5, where
--budget-s would run out; CUDA events on CUDA, the wall clock on the CPU). Large configurations keep
H * B * S <= --max-points trajectory points per iteration by shrinking the sample counts in
proportion (CSV column ``samples``). Networks are random, [256, 256] tanh unless --hidden. Writes
<out>/latency.csv and <out>/latency.png, then prints the grid and the targets table. Side studies
(stages, kernels, precisions, streams, command tracking) are ``benchmarks/planner_studies.py``.

  python scripts/bench_planner.py --out bench_out            # full run (H100: a few minutes)
  python scripts/bench_planner.py --out /tmp/b --quick       # CPU smoke test
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import warp as wp

from pepc_warp.config import apply_overrides
from pepc_warp.kernels.fused_mlp import FusedShape
from pepc_warp.kernels.mlp import PRECISIONS
from pepc_warp.planning import (
    ForwardDynamicsPlanner,
    GraphedTorchInversePlanner,
    InverseDynamicsPlanner,
    PlannerConfig,
    TorchInversePlanner,
    random_networks,
    warp_networks,
)
from pepc_warp.planning import reference as ref
from pepc_warp.robots import go1
from pepc_warp.warp_logging import quiet_warp

METHODS = ("inverse_warp", "inverse_warp_fused", "inverse_torch", "inverse_torch_graph", "forward_delan",
           "forward_lnn_forward", "inverse_torch_compile")  # fmt: skip
DEFAULT_METHODS = METHODS[:-1]
"""What a run times unless ``--methods`` says otherwise (torch.compile rebuilds for every shape)."""
TORCH_METHODS = ("inverse_torch", "inverse_torch_graph", "inverse_torch_compile")
"""The PyTorch baselines (skipped above ``--torch-max-robots``)."""

FP32_PEAK = {"H100": 67e12, "H200": 67e12, "A100": 19.5e12, "L40": 90e12, "4090": 82e12}
"""Dense FP32 peaks (SXM parts) [FLOP/s], by a substring of the device name."""
TF32_PEAK = {"H100": 495e12, "H200": 495e12, "A100": 156e12, "L40": 181e12, "4090": 82e12}
"""Dense TF32 tensor-core peaks [FLOP/s]."""
FP16_PEAK = {"H100": 989e12, "H200": 989e12, "A100": 312e12, "L40": 362e12, "4090": 165e12}
"""Dense FP16 tensor-core peaks [FLOP/s]."""
HBM = {"H100": 3.35e12, "H200": 4.8e12, "A100": 2.0e12}
"""Memory bandwidths [B/s]."""

TIMER_KINDS = ("warp_cuda", "torch_cuda", "warp_cpu", "cpu")


def peak_for(device_name: str, table: dict[str, float]) -> float | None:
    """The entry of ``table`` whose key is part of ``device_name`` (None for an unknown device)."""
    for key, val in table.items():
        if key in device_name:
            return val
    return None


class DeviceTimer:
    """Milliseconds of one call: CUDA events on Warp's (``warp_cuda``) or PyTorch's (``torch_cuda``)
    current stream, else the wall clock, after Warp's queue drains (``warp_cpu``) or not (``cpu``)."""

    def __init__(self, kind: str, device=None):
        if kind not in TIMER_KINDS:
            raise ValueError(f"timer kind must be one of {TIMER_KINDS}, got {kind!r}")
        self.kind, self.device = kind, device

    def __call__(self, fn: Callable[[], object]) -> float:
        if self.kind == "warp_cuda":
            e0, e1 = wp.Event(self.device, enable_timing=True), wp.Event(self.device, enable_timing=True)
            wp.record_event(e0)
            fn()
            wp.record_event(e1)
            wp.synchronize_event(e1)
            return wp.get_event_elapsed_time(e0, e1)
        if self.kind == "torch_cuda":
            e0, e1 = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            e0.record()
            fn()
            e1.record()
            e1.synchronize()
            return e0.elapsed_time(e1)
        t0 = time.perf_counter()
        fn()
        if self.kind == "warp_cpu":
            wp.synchronize()
        return 1e3 * (time.perf_counter() - t0)


def median_time(fn, timer: DeviceTimer, warmup: int, repeats: int, budget_s: float) -> tuple[float, int]:
    """(median ms, calls timed) of ``fn`` after ``warmup`` calls: ``repeats`` calls, fewer (at least
    5) where the first one says that ``repeats`` would take longer than ``budget_s``."""
    for _ in range(warmup):
        timer(fn)
    times = [timer(fn)]
    n = max(5, min(repeats, int(budget_s * 1e3 / max(times[0], 1e-3))))
    while len(times) < n:
        times.append(timer(fn))
    return statistics.median(times), len(times)


def capped_config(base: PlannerConfig, horizon: int, robots: int, max_points: int) -> PlannerConfig:
    """``base`` at horizon H, its samples, policy samples and elites shrunk in proportion so that
    H * B * S <= ``max_points`` trajectory points per iteration (at least 4 samples, 1 policy
    sample where ``base`` has any, and 2 elites)."""
    cfg = dataclasses.replace(base, horizon=horizon)
    s = cfg.total_samples
    if horizon * robots * s <= max_points:
        return cfg
    f = max_points / (horizon * robots * s)
    m = max(4, int(cfg.samples * f))
    m_pi = max(1, int(cfg.policy_samples * f)) if cfg.policy_samples else 0
    e = max(2, min(m + m_pi, int(round(cfg.elites * f))))
    return dataclasses.replace(cfg, samples=m, policy_samples=m_pi, elites=e)


FORWARD_SAMPLING = {"sigma_rl": 0.3, "sigma_min": 0.01}
"""The forward baseline's sampling widths in the benchmarks. It samples actions (joint-target
offsets of ``ACTION_SCALE`` rad per unit) around the policy's, which need a wider spread in action
units than the inverse planner's joint angles in rad."""


def forward_sampling(cfg: PlannerConfig) -> PlannerConfig:
    """``cfg`` with :data:`FORWARD_SAMPLING`, for a :class:`~pepc_warp.planning.ForwardDynamicsPlanner`."""
    return dataclasses.replace(cfg, **FORWARD_SAMPLING)


def standing_states(robots: int, seed: int = 0, joint_noise: float = 0.05, velocity_noise: float = 0.1) -> np.ndarray:
    """(B, 36) float32 states z = [q, qdot] of standing Go1s: the base at its nominal height, the
    joints at the default pose plus Gaussian noise of ``joint_noise`` rad, and every velocity
    Gaussian with ``velocity_noise``."""
    rng = np.random.default_rng(seed)
    z = np.zeros((robots, 36), dtype=np.float32)
    z[:, 2] = go1.NOMINAL_BASE_HEIGHT
    z[:, 6:18] = go1.DEFAULT_JOINT_POS + joint_noise * rng.standard_normal((robots, 12))
    z[:, 18:] = velocity_noise * rng.standard_normal((robots, 18))
    return z


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="folder for latency.csv and latency.png")
    p.add_argument("--horizons", type=int, nargs="+", default=[4, 8, 12, 16, 20])
    p.add_argument("--robots", type=int, nargs="+", default=[1, 64, 1024, 4096])
    p.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), choices=METHODS)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--repeats", type=int, default=50, help="timed steps where cheap (fewer where slow)")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--budget-s", type=float, default=2.0, help="timed seconds per configuration at most")
    p.add_argument("--max-points", type=int, default=1 << 19, help="H*B*S cap per iteration")
    p.add_argument("--torch-max-robots", type=int, default=64, help="skip the PyTorch baselines above this B")
    p.add_argument("--precision", default=PlannerConfig.precision, choices=PRECISIONS)
    p.add_argument("--fused", default="32x32/128", help="tile shape RxC/T of inverse_warp_fused (PlannerConfig.fused)")
    p.add_argument("--inverse-mass", default="full", choices=["full", "diagonal"])
    p.add_argument("--planner", action="append", default=[], metavar="KEY=VALUE", help="PlannerConfig override")
    p.add_argument("--device", default=None, help="Warp device (default: cuda:0 if present)")
    p.add_argument("--no-graph", action="store_true", help="disable CUDA graph capture")
    p.add_argument("--sequential", action="store_true", help="CUDA: run the three dynamics networks on one stream")
    p.add_argument("--quick", action="store_true", help="tiny nets and sizes (CPU smoke test)")
    p.add_argument("--replot", action="store_true", help="only redraw <out>/latency.png from <out>/latency.csv")
    args = p.parse_args(argv)
    for flag, values in (("--horizons", args.horizons), ("--robots", args.robots), ("--hidden", args.hidden)):
        if min(values) < 1:
            p.error(f"{flag} must be positive, got {values}")
    if args.repeats < 1 or args.warmup < 0 or args.budget_s <= 0 or args.max_points < 1:
        p.error("need --repeats >= 1, --warmup >= 0, --budget-s > 0 and --max-points >= 1")
    try:
        FusedShape.parse(args.fused)
        base_config(args)
    except ValueError as exc:
        p.error(str(exc))
    if args.quick:
        args.hidden = [32, 32]
        args.fused = "16x16/64"
        args.horizons = [h for h in args.horizons if h <= 8] or [4]
        args.robots = [b for b in args.robots if b <= 4] or [1]
        args.repeats, args.warmup, args.budget_s = 3, 1, 0.5
    return args


def base_config(args) -> PlannerConfig:
    """The planners' configuration before the sizes: the flags, or the tiny one of --quick, with the
    ``--planner`` overrides."""
    base = PlannerConfig(precision=args.precision, use_graph=not args.no_graph, concurrent=not args.sequential)
    if args.quick:
        base = dataclasses.replace(base, samples=40, policy_samples=8, elites=8, iterations=3)
    return apply_overrides(base, args.planner)


def open_device(name: str | None):
    """(Warp device, its torch device, its short name) for ``--device``; the CPU runs torch on one
    thread, as Warp's CPU kernels do."""
    quiet_warp()
    wp.init()
    name = name or ("cuda:0" if wp.is_cuda_available() else "cpu")
    try:
        device = wp.get_device(name)
    except (RuntimeError, ValueError) as exc:
        raise SystemExit(f"no device {name!r} ({exc})") from exc
    if not device.is_cuda:
        torch.set_num_threads(1)
        return device, torch.device("cpu"), "cpu"
    return device, torch.device("cuda", device.ordinal), device.name


def read_results(path: Path) -> list[dict]:
    """Rows of a ``latency.csv`` written by this script, numbers parsed."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r["horizon"], r["robots"], r["median_ms"] = int(r["horizon"]), int(r["robots"]), float(r["median_ms"])
    return rows


LATENCY_FIELDS = [
    "method",
    "device",
    "precision",
    "fused",
    "noise_integrations",
    "horizon",
    "robots",
    "samples",
    "policy_samples",
    "elites",
    "iterations",
    "points_per_iter",
    "median_ms",
    "repeats",
    "gflop",
    "floor_fp32_ms",
    "floor_tf32_ms",
    "floor_fp16_ms",
    "floor_hbm_ms",
]
"""Columns of ``latency.csv``."""


def method_mass(method: str, inverse_mass: str) -> str:
    """The mass-matrix kind a method's networks use: ``--inverse-mass`` for the inverse planners,
    diagonal for DeLaN, full for LNN-Forward."""
    if method.startswith("inverse"):
        return inverse_mass
    return "diagonal" if method.startswith("forward_delan") else "full"


def torch_matmul_precision(precision: str) -> str:
    """``torch.set_float32_matmul_precision`` of the PyTorch planners for the Warp planner's
    ``precision``: float32 GEMMs for "float32", TF32 ("high") otherwise (PyTorch's float32 planner
    has no float16 storage; TF32 is its nearest)."""
    return "highest" if precision == "float32" else "high"


def time_control_step(method: str, cfg: PlannerConfig, nets, warp_nets, robots: int, device, torch_device, args):
    """(median ms, control steps timed, whether the step ran as a CUDA graph) of ``method``'s
    planner at ``cfg`` for ``robots`` standing robots."""
    z = standing_states(robots)
    if method in TORCH_METHODS:
        planner = TorchInversePlanner(nets.to(torch_device), cfg, robots)
        if method == "inverse_torch_graph":
            if not device.is_cuda:
                raise ValueError("inverse_torch_graph replays a CUDA graph: it needs a CUDA device")
            planner = GraphedTorchInversePlanner(planner)
        elif method == "inverse_torch_compile":
            planner.plan = torch.compile(planner.plan, dynamic=False)  # symbolic shapes fail in the jvp
        state = torch.as_tensor(z, device=torch_device)
        timer = DeviceTimer("torch_cuda" if device.is_cuda else "cpu", device)
    else:
        cls = InverseDynamicsPlanner if method.startswith("inverse") else ForwardDynamicsPlanner
        planner = cls(warp_nets, cfg, robots, device)
        state = wp.array(z, dtype=float, device=device)
        timer = DeviceTimer("warp_cuda" if device.is_cuda else "warp_cpu", device)
    before = torch.get_float32_matmul_precision()
    if method in TORCH_METHODS:  # PyTorch's GEMMs at the Warp planner's precision, as a PyTorch user would set them
        torch.set_float32_matmul_precision(torch_matmul_precision(cfg.precision))
    try:
        ms, n = median_time(lambda: planner.plan(state), timer, args.warmup, args.repeats, args.budget_s)
    finally:
        torch.set_float32_matmul_precision(before)
    return ms, n, getattr(planner, "_graph", None) is not None or getattr(planner, "graph", None) is not None


def latency_row(method, device_name, cfg, robots, ms, repeats, flops_per_point, peaks, point_bytes, hbm) -> dict:
    """A ``latency.csv`` row: the configuration, the median and its floors, by FLOPs at each of
    ``peaks`` (name -> FLOP/s or None) and by the dense passes' bytes (``point_bytes`` per
    trajectory point, None for none) at ``hbm`` B/s."""
    points = cfg.horizon * robots * cfg.total_samples
    flops = cfg.iterations * points * flops_per_point
    row = {
        "method": method,
        "device": device_name,
        "precision": cfg.precision,
        "fused": cfg.fused,
        "noise_integrations": cfg.noise_integrations,
        "horizon": cfg.horizon,
        "robots": robots,
        "samples": cfg.samples,
        "policy_samples": cfg.policy_samples,
        "elites": cfg.elites,
        "iterations": cfg.iterations,
        "points_per_iter": points,
        "median_ms": round(ms, 4),
        "repeats": repeats,
        "gflop": round(flops / 1e9, 3),
    }
    for kind, peak in peaks.items():
        row[f"floor_{kind}_ms"] = round(1e3 * flops / peak, 4) if peak else ""
    row["floor_hbm_ms"] = round(1e3 * cfg.iterations * points * point_bytes / hbm, 4) if point_bytes and hbm else ""
    return row


def write_rows(path: Path, rows: list[dict]) -> None:
    """``rows`` as a CSV file with their keys as the header."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.replot:
        results = read_results(args.out / "latency.csv")
        plot(results, args.out / "latency.png", results[0]["device"] if results else "")
        return 0
    device, torch_device, name = open_device(args.device)
    base = base_config(args)
    args.out.mkdir(parents=True, exist_ok=True)
    hidden = tuple(args.hidden)
    nets = {kind: random_networks(hidden=hidden, mass_kind=kind, seed=0) for kind in ("full", "diagonal")}
    warp_nets = {k: warp_networks(v, device) for k, v in nets.items()}
    flops_pt = {k: ref.inverse_point_flops(v) for k, v in nets.items()}
    bytes_pt = ref.inverse_point_bytes(nets[args.inverse_mass])
    bytes_pt_half = ref.inverse_point_bytes(nets[args.inverse_mass], hidden_bytes=2)  # float16 storage
    print(f"device: {name} ({device}); torch {torch.__version__} on {torch_device}; warp {wp.__version__}")
    print(
        f"networks: hidden {hidden} tanh; inverse mass {args.inverse_mass}; precision {args.precision}; "
        f"PyTorch planners' float32 matmul precision {torch_matmul_precision(args.precision)}"
    )
    peaks = {kind: peak_for(name, table) for kind, table in (("fp32", FP32_PEAK), ("tf32", TF32_PEAK),
                                                             ("fp16", FP16_PEAK))}  # fmt: skip
    hbm = peak_for(name, HBM)
    results = []
    t_start = time.time()
    with open(args.out / "latency.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=LATENCY_FIELDS)
        writer.writeheader()
        for method in args.methods:
            mass = method_mass(method, args.inverse_mass)
            for robots in args.robots:
                if method in TORCH_METHODS and robots > args.torch_max_robots:
                    print(f"skip {method} B={robots} (> --torch-max-robots {args.torch_max_robots})")
                    continue
                for horizon in args.horizons:
                    cfg = capped_config(base, horizon, robots, args.max_points)
                    if method.startswith("forward"):
                        cfg = forward_sampling(cfg)
                    if method == "inverse_warp_fused":
                        cfg = dataclasses.replace(cfg, fused=args.fused)
                    try:
                        ms, n, graph = time_control_step(method, cfg, nets[mass], warp_nets[mass], robots, device,
                                                         torch_device, args)  # fmt: skip
                    except Exception as exc:  # e.g. out of memory at large B: report and go on
                        print(f"{method} H={horizon} B={robots}: failed: {str(exc).splitlines()[0][:200]}")
                        if device.is_cuda:
                            torch.cuda.empty_cache()
                        continue
                    point_bytes = bytes_pt_half if cfg.precision == "float16" else bytes_pt
                    layered = method.startswith("inverse") and not cfg.fused  # the byte floor of layer-by-layer passes
                    row = latency_row(method, name, cfg, robots, ms, n, flops_pt[mass], peaks,
                                      point_bytes if hbm and layered else None, hbm)  # fmt: skip
                    writer.writerow(row)
                    f.flush()
                    results.append(row)
                    print(
                        f"{method:20s} H={horizon:2d} B={robots:5d} S={cfg.total_samples:4d} "
                        f"median {ms:9.3f} ms over {n:3d} ({time.time() - t_start:6.1f} s)"
                        + (
                            ""
                            if graph or not device.is_cuda or method in ("inverse_torch", "inverse_torch_compile")
                            else " NO GRAPH"
                        ),
                        flush=True,
                    )
    if not results:
        print("bench_planner: no configuration ran (each failed or was skipped; see above)", file=sys.stderr)
        return 1
    plot(results, args.out / "latency.png", name)
    summary(results, name)
    return 0


def plot(results, path: Path, device_name: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib missing: no plot")
        return
    robots = sorted({r["robots"] for r in results})
    methods = list(dict.fromkeys(r["method"] for r in results))
    colors = {m: f"C{i}" for i, m in enumerate(methods)}  # one colour per method in every panel
    fig, axes = plt.subplots(1, len(robots), figsize=(max(6.0, 4.2 * len(robots)), 3.8), squeeze=False)
    for ax, b in zip(axes[0], robots, strict=True):
        for method in methods:
            rows = sorted(
                (r for r in results if r["robots"] == b and r["method"] == method), key=lambda r: r["horizon"]
            )
            if rows:
                ax.plot(
                    [r["horizon"] for r in rows],
                    [r["median_ms"] for r in rows],
                    "o-",
                    color=colors[method],
                    label=method,
                )
        ax.axhline(20.0, color="grey", ls=":", lw=1)
        ax.set_yscale("log")
        ax.set_xlabel("horizon H")
        ax.set_title(f"B = {b}")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("latency per control step [ms]")
    handles = [plt.Line2D([], [], color=colors[m], marker="o", label=m) for m in methods]
    axes[0][-1].legend(handles=handles, fontsize=8)
    fig.suptitle(f"MPC latency per control step vs horizon ({device_name}); dotted: 20 ms", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def summary(results: list[dict], device_name: str) -> None:
    """The latency grid per robot count, then the targets: B=1 H=16 within 1.5 ms, 4x over LNN-Forward,
    the ratios over eager and CUDA-graph PyTorch (and torch.compile where timed), and B=4096 H=8
    within 20 ms, each with its FLOP and byte floors."""

    def get(method, h, b):
        return next((r for r in results if r["method"] == method and r["horizon"] == h and r["robots"] == b), None)

    print()
    print(f"=== planner latency per control step, median ms ({device_name}) ===")
    methods = list(dict.fromkeys(r["method"] for r in results))
    hs = sorted({r["horizon"] for r in results})
    for b in sorted({r["robots"] for r in results}):
        s = next((r["samples"] + r["policy_samples"] for r in results if r["robots"] == b), 0)
        print(f"B={b} (S={s} at H={hs[0]}; see CSV for shrunk M)")
        print("  " + "method".ljust(24) + "".join(f"H={h:<8d}" for h in hs))
        for m in methods:
            cells = [get(m, h, b) for h in hs]
            print("  " + m.ljust(24) + "".join(f"{c['median_ms']:<10.3f}" if c else "-".ljust(10) for c in cells))
    lnn = get("forward_lnn_forward", 16, 1)
    baselines = {"inverse_torch": " (eager; issue 5's target >= 20x)", "inverse_torch_graph": " (CUDA graph)",
                 "inverse_torch_compile": " (torch.compile)"}  # fmt: skip
    print("targets:")
    for name in ("inverse_warp", "inverse_warp_fused"):
        inv, big = get(name, 16, 1), get(name, 8, 4096)
        if inv:
            print(f"  {name} H=16 B=1: {inv['median_ms']:.3f} ms (target <= 1.5 ms); FLOP floor fp32 "
                  f"{inv['floor_fp32_ms']} ms, tf32 {inv['floor_tf32_ms']} ms, fp16 {inv['floor_fp16_ms']} ms; "
                  f"byte floor of the dense passes {inv['floor_hbm_ms']} ms")  # fmt: skip
        if inv and lnn:
            print(f"    vs forward_lnn_forward: {lnn['median_ms'] / inv['median_ms']:.1f}x (target >= 4x)")
        for method, note in baselines.items():
            tor = get(method, 16, 1)
            if inv and tor:
                print(f"    vs {method}: {tor['median_ms'] / inv['median_ms']:.1f}x{note}")
        if big:
            print(f"  {name} H=8 B=4096 (S={big['samples'] + big['policy_samples']}): {big['median_ms']:.3f} ms "
                  f"(target <= 20 ms); floor fp32 {big['floor_fp32_ms']} ms, tf32 {big['floor_tf32_ms']} ms, "
                  f"bytes {big['floor_hbm_ms']} ms")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
