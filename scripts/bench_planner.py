"""Latency per control step of the planners vs horizon and robot count (paper Fig. latency-vs-H).

Methods:
  inverse_warp         InverseDynamicsPlanner (Warp kernels, one CUDA graph per control step)
  inverse_torch        the same algorithm in plain batched PyTorch (autograd for C qdot and G)
  forward_delan        ForwardDynamicsPlanner, diagonal mass matrix (DeLaN)
  forward_lnn_forward  ForwardDynamicsPlanner, full mass matrix, Cholesky solves (LNN-Forward)

Timing: median over --repeats (default 50) control steps after --warmup steps, fewer (at least 5)
where one step is slow enough that 50 would exceed --budget-s; CUDA events on CUDA, perf_counter on
the CPU. The CSV column ``repeats`` says how many. The inverse planner uses a full mass matrix unless
--inverse-mass diagonal. Large configurations keep H * B * S <= --max-points trajectory points per
iteration by shrinking M, M_pi and M_elite proportionally (printed and in the CSV column
``samples``). Networks are random with the paper's sizes ([256, 256] tanh) unless --hidden.

Writes <out>/latency.csv, <out>/latency.png, <out>/tracking.csv and prints a short table last.

  python scripts/bench_planner.py --out bench_out            # full run (H100: a few minutes)
  python scripts/bench_planner.py --out /tmp/b --quick       # CPU smoke test
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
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

import torch  # noqa: E402
import warp as wp  # noqa: E402

from pepc_warp.kernels import dense_cublas, dense_epilogue  # noqa: E402
from pepc_warp.kernels.mlp import (  # noqa: E402
    GEMM_BACKENDS,
    PRECISIONS,
    SMALL_BATCH_ROWS,
    TileConfig,
    set_small_batch_rows,
    set_tile_config,
    tile_config,
)
from pepc_warp.planning import (  # noqa: E402
    ForwardDynamicsPlanner,
    InverseDynamicsPlanner,
    PlannerConfig,
    TorchInversePlanner,
    random_networks,
    warp_networks,
)
from pepc_warp.planning import reference as ref  # noqa: E402
from pepc_warp.planning.config import DREAMER_STEPS  # noqa: E402
from pepc_warp.robots import go1  # noqa: E402
from pepc_warp.warp_logging import quiet_warp  # noqa: E402

METHODS = ("inverse_warp", "inverse_torch", "forward_delan", "forward_lnn_forward")
FP32_PEAK = {"H100": 67e12, "H200": 67e12, "A100": 19.5e12, "L40": 90e12, "4090": 82e12}
TF32_PEAK = {"H100": 495e12, "H200": 495e12, "A100": 156e12, "L40": 181e12, "4090": 82e12}
FP16_PEAK = {"H100": 989e12, "H200": 989e12, "A100": 312e12, "L40": 362e12, "4090": 165e12}
"""Dense tensor-core peaks (SXM parts) [FLOP/s] for the FLOP floors of the latency table."""
HBM = {"H100": 3.35e12, "H200": 4.8e12, "A100": 2.0e12}
PADDING = "cublas_padding"
"""Variant key (not a PlannerConfig field) for :func:`pepc_warp.kernels.dense_cublas.set_padding`."""


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="folder for latency.csv / latency.png / tracking.csv")
    p.add_argument("--horizons", type=int, nargs="+", default=[4, 8, 12, 16, 20])
    p.add_argument("--robots", type=int, nargs="+", default=[1, 64, 1024, 4096])
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--repeats", type=int, default=50, help="timed steps where cheap (fewer where slow)")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--budget-s", type=float, default=2.0, help="timed seconds per configuration at most")
    p.add_argument("--max-points", type=int, default=1 << 19, help="H*B*S cap per iteration")
    p.add_argument("--torch-max-robots", type=int, default=64, help="skip inverse_torch above this B")
    p.add_argument("--precision", default=PlannerConfig.precision, choices=PRECISIONS)
    p.add_argument(
        "--also-precisions",
        nargs="+",
        default=[],
        choices=PRECISIONS,
        help="also time inverse_warp with these GEMM precisions (methods inverse_warp_<precision>) and "
        "compare their returns and elites with --precision's on the same samples",
    )
    p.add_argument("--inverse-mass", default="full", choices=["full", "diagonal"])
    p.add_argument("--device", default=None, help="Warp device (default: cuda:0 if present)")
    p.add_argument("--no-graph", action="store_true", help="disable CUDA graph capture")
    p.add_argument("--sequential", action="store_true", help="CUDA: run the three dynamics networks on one stream")
    p.add_argument(
        "--also-sequential", action="store_true", help="also time inverse_warp on one stream (inverse_warp_one_stream)"
    )
    p.add_argument("--no-mathdx", action="store_true", help="scalar tile GEMMs instead of cuBLASDx")
    p.add_argument(
        "--tiles",
        type=int,
        nargs=4,
        default=None,
        metavar=("M", "N", "K", "BLOCK"),
        help="tile shape of the dense-layer GEMMs (default 32 64 64 128)",
    )
    p.add_argument("--gemm", default=PlannerConfig.gemm, choices=GEMM_BACKENDS, help="GEMM backend of the planners")
    p.add_argument("--dreamer-step", default=PlannerConfig.dreamer_step, choices=DREAMER_STEPS,
                   help="how the planners' Dreamer rollout advances a step")  # fmt: skip
    p.add_argument(
        "--also-dreamer-step",
        nargs="+",
        default=[],
        choices=DREAMER_STEPS,
        help="also time inverse_warp and forward_lnn_forward with these Dreamer steps "
        "(methods <method>_dreamer_<step>)",
    )
    p.add_argument(
        "--simt-rows",
        type=int,
        default=SMALL_BATCH_ROWS,
        help="dense layers over at most this many rows run the SIMT kernels (0: never)",
    )
    p.add_argument(
        "--also-gemm",
        nargs="+",
        default=[],
        choices=GEMM_BACKENDS,
        help="also time inverse_warp (at --precision and each --also-precisions) and forward_lnn_forward "
        "with these GEMM backends (methods <method>_<backend>[_<precision>])",
    )
    p.add_argument(
        "--also-unpadded",
        action="store_true",
        help="also time inverse_warp (at --precision and each --also-precisions) and forward_lnn_forward "
        "without padding misaligned cuBLAS widths to 16-byte rows (methods <method>_unpadded[_<precision>])",
    )
    p.add_argument(
        "--epilogue-layout",
        default="auto",
        choices=["auto", *dense_epilogue.LAYOUTS],
        help="operand layout of the cuBLAS path's epilogues (auto: the fastest each call allows)",
    )
    p.add_argument("--quick", action="store_true", help="tiny nets and sizes (CPU smoke test)")
    p.add_argument("--replot", action="store_true", help="only redraw <out>/latency.png from <out>/latency.csv")
    p.add_argument(
        "--kernel-profile",
        action="store_true",
        help="CUDA: per-kernel GPU time of one eager inverse step at (H=16, B=1) and (H=8, B=max --robots)",
    )
    return p.parse_args(argv)


def sized_config(base: PlannerConfig, horizon: int, robots: int, max_points: int) -> PlannerConfig:
    """Paper defaults at horizon H, shrunk so that H * B * S <= max_points."""
    cfg = dataclasses.replace(base, horizon=horizon)
    s = cfg.total_samples
    if horizon * robots * s <= max_points:
        return cfg
    f = max_points / (horizon * robots * s)
    m = max(4, int(cfg.samples * f))
    m_pi = max(1, int(cfg.policy_samples * f)) if cfg.policy_samples else 0
    e = max(2, min(m + m_pi, int(round(cfg.elites * f))))
    return dataclasses.replace(cfg, samples=m, policy_samples=m_pi, elites=e)


def initial_states(robots: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    z = np.zeros((robots, 36), dtype=np.float32)
    z[:, 2] = go1.NOMINAL_BASE_HEIGHT
    z[:, 6:18] = go1.DEFAULT_JOINT_POS + 0.05 * rng.standard_normal((robots, 12))
    z[:, 18:] = 0.1 * rng.standard_normal((robots, 18))
    return z


class Timer:
    """Device-event timer (CUDA) or wall clock (CPU) around one call."""

    def __init__(self, kind: str, device):
        self.kind, self.device = kind, device

    def __call__(self, fn) -> float:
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


def measure(fn, timer: Timer, warmup: int, repeats: int, budget_s: float) -> tuple[float, int]:
    for _ in range(warmup):
        timer(fn)
    times = [timer(fn)]
    n = max(5, min(repeats, int(budget_s * 1e3 / max(times[0], 1e-3))))
    while len(times) < n:
        times.append(timer(fn))
    return statistics.median(times), len(times)


def peak_for(name: str, table: dict) -> float | None:
    for key, val in table.items():
        if key in name:
            return val
    return None


def stage_profile(warp_nets, base: PlannerConfig, device, horizon: int, robots: int, repeats: int = 20):
    """Median ms of the stages of one inverse control step, launched eagerly and (CUDA) each
    captured in its own graph (``[graph]``)."""
    cfg = dataclasses.replace(base, horizon=horizon, use_graph=False)
    planner = InverseDynamicsPlanner(warp_nets, cfg, robots, device)
    planner.plan(initial_states(robots))
    timer = Timer("warp_cuda" if device.is_cuda else "warp_cpu", device)
    stages = {
        "dreamer_rollout": planner._dreamer_rollout,
        "evaluate (1 iter)": planner._evaluate,
        "elites+refit (1 iter)": lambda: planner._refit(0),
        "command": planner._command,
        "whole step (eager)": planner._control_step,
    }
    out = {name: measure(fn, timer, 2, repeats, 1.0)[0] for name, fn in stages.items()}
    if device.is_cuda:  # the same stages each captured in a CUDA graph: their share of the real step
        for name, fn in stages.items():
            with wp.ScopedCapture(device=device) as capture:
                fn()
            graph = capture.graph
            out[name.replace(" (eager)", "") + " [graph]"] = measure(lambda g=graph: wp.capture_launch(g), timer, 2,
                                                                     repeats, 1.0)[0]  # fmt: skip
    return out


def kernel_profile(warp_nets, cfg: PlannerConfig, device, robots: int, repeats: int = 3) -> tuple[str, list[tuple]]:
    """(source, rows) for one eager inverse control step on one stream: rows of (kernel, GPU ms per
    control step, launches per step), largest first.

    Kernels come from CUPTI through ``torch.profiler``, which sees every kernel of the process,
    Warp's and cuBLAS's alike; where that fails, from Warp's activity timer, which sees only Warp's
    launches (source says which). One stream, so that no kernel's duration is stretched by a
    concurrent branch sharing the GPU."""
    planner = InverseDynamicsPlanner(
        warp_nets, dataclasses.replace(cfg, use_graph=False, concurrent=False), robots, device
    )
    z = initial_states(robots)
    planner.plan(z)  # warm-up: compile and allocate outside the timed steps
    wp.synchronize_device(device)
    totals: dict[str, list[float]] = {}

    def add(name: str, ms: float) -> None:
        entry = totals.setdefault(name, [0.0, 0.0])
        entry[0] += ms / repeats
        entry[1] += 1.0 / repeats

    source = "cupti"
    try:
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CUDA]) as prof:
            for _ in range(repeats):
                planner.plan(z)
            wp.synchronize_device(device)
        for event in prof.events():
            if event.device_type == torch.autograd.DeviceType.CUDA:
                name = event.name
                if name.endswith("_cuda_kernel_forward"):
                    name = "warp " + name.removesuffix("_cuda_kernel_forward")
                add(name, event.time_range.elapsed_us() / 1000.0)
        if not totals:
            raise RuntimeError("the profiler recorded no CUDA kernels")
    except Exception as exc:  # noqa: BLE001 (report and fall back to Warp's timer)
        print(f"kernel profile: CUPTI unavailable ({exc}); Warp's activity timer (Warp kernels only)", flush=True)
        source, totals = "warp_timer", {}
        flags = wp.TIMING_KERNEL | wp.TIMING_MEMCPY | wp.TIMING_MEMSET
        for _ in range(repeats):
            with wp.ScopedTimer("plan", print=False, synchronize=True, cuda_filter=flags) as timer:
                planner.plan(z)
            for r in timer.timing_results:
                add(r.name, r.elapsed)
    return source, sorted(((k, v[0], round(v[1])) for k, v in totals.items()), key=lambda row: -row[1])


def tracking_experiment(nets, base: PlannerConfig, max_points: int, device, torch_device, horizon=8, robots=64):
    """Plan once per command mode from the same states and seed, apply the joint target through
    the PD actuator on the learned forward model, and compare the reached joint angles with the
    planned q_1 (RMS [rad])."""
    rows = []
    z = initial_states(robots, seed=3)
    nets64 = nets.to(torch.float64).to(torch_device)
    for mode in ("pd_inversion", "joint_position"):
        cfg = dataclasses.replace(sized_config(base, horizon, robots, max_points), command=mode, use_graph=False)
        planner = InverseDynamicsPlanner(warp_networks(nets, device), cfg, robots, device)
        target = torch.as_tensor(planner.plan(z).numpy(), dtype=torch.float64, device=torch_device)
        plan_q1 = torch.as_tensor(planner.mu.numpy()[:, 0], dtype=torch.float64, device=torch_device)
        zt = torch.as_tensor(z, dtype=torch.float64, device=torch_device)
        q, qd = zt[:, :18], zt[:, 18:]
        u = cfg.kp * (target - q[:, 6:]) - cfg.kd * qd[:, 6:]
        lim = torch.as_tensor(go1.TORQUE_LIMIT, dtype=torch.float64, device=torch_device)
        u = torch.maximum(torch.minimum(u, lim), -lim)
        with torch.no_grad():
            q1, _ = ref.forward_step(nets64, q, qd, u)
        err_j = (q1[:, 6:] - plan_q1[:, 6:]).pow(2).mean().sqrt().item()
        err_b = (q1[:, :6] - plan_q1[:, :6]).pow(2).mean().sqrt().item()
        u_plan = torch.as_tensor(planner.u_cmd.numpy(), dtype=torch.float64, device=torch_device)
        err_u = (u - u_plan).pow(2).mean().sqrt().item()
        rows.append({"command": mode, "joint_rms_rad": err_j, "base_rms": err_b, "torque_rms_Nm": err_u})
    return rows


def variant_overrides(args, extra_precisions) -> dict[str, dict]:
    """Extra timed methods and their PlannerConfig overrides."""
    variants = {f"inverse_warp_{p}": {"precision": p} for p in extra_precisions}
    if args.also_sequential:
        variants["inverse_warp_one_stream"] = {"concurrent": False}
    for gemm in dict.fromkeys(g for g in args.also_gemm if g != args.gemm):
        for p in [args.precision, *extra_precisions]:
            suffix = "" if p == args.precision else f"_{p}"
            variants[f"inverse_warp_{gemm}{suffix}"] = {"gemm": gemm, "precision": p}
        variants[f"forward_lnn_forward_{gemm}"] = {"gemm": gemm}
    for mode in dict.fromkeys(m for m in args.also_dreamer_step if m != args.dreamer_step):
        variants[f"inverse_warp_dreamer_{mode}"] = {"dreamer_step": mode}
        variants[f"forward_lnn_forward_dreamer_{mode}"] = {"dreamer_step": mode}
    if args.also_unpadded:
        for p in [args.precision, *extra_precisions]:
            suffix = "" if p == args.precision else f"_{p}"
            variants[f"inverse_warp_unpadded{suffix}"] = {"precision": p, PADDING: False}
        variants["forward_lnn_forward_unpadded"] = {PADDING: False}
    return variants


def with_overrides(cfg: PlannerConfig, overrides: dict) -> PlannerConfig:
    """``cfg`` with a variant's PlannerConfig overrides; its cuBLAS width padding (a process-wide
    setting, :data:`PADDING`) is switched for the planners built and captured from now on."""
    over = dict(overrides)
    dense_cublas.set_padding(over.pop(PADDING, True))
    return dataclasses.replace(cfg, **over)


def precision_fidelity(warp_nets, base: PlannerConfig, variants: dict, device, max_points: int, horizon=16, robots=1):
    """Score the same sampled trajectories with ``base`` and each of ``variants`` (name ->
    PlannerConfig overrides; on CUDA also one-stream evaluation): the return error relative to
    the returns' spread, and how many of the reference's elites (top M_elite) each variant also
    ranks as elites."""
    cfg = dataclasses.replace(sized_config(base, horizon, robots, max_points), use_graph=False)
    z = initial_states(robots, seed=5)
    reference = InverseDynamicsPlanner(warp_nets, cfg, robots, device)
    reference.plan(z)
    reference._evaluate()
    r_ref = reference.returns.numpy().astype(np.float64)
    k = cfg.elites
    top_ref = np.argsort(-r_ref, axis=1)[:, :k]
    rows = []
    others = list(variants.items())
    if device.is_cuda and cfg.concurrent:  # the concurrent branches must give the sequential result
        others.append(("inverse_warp_one_stream", {"concurrent": False}))
    for precision, over in others:
        other = InverseDynamicsPlanner(warp_nets, with_overrides(cfg, over), robots, device)
        other.plan(z)  # same state: same q0, qdot0
        wp.copy(other.samples, reference.samples)
        other._evaluate()
        dense_cublas.set_padding(True)
        r = other.returns.numpy().astype(np.float64)
        top = np.argsort(-r, axis=1)[:, :k]
        overlap = np.mean([len(set(a) & set(b)) / k for a, b in zip(top_ref, top, strict=True)])
        spread = max(float(r_ref.std()), 1e-12)
        rows.append({
            "precision": precision,
            "reference": f"inverse_warp ({cfg.precision}, {cfg.gemm})",
            "horizon": horizon,
            "robots": robots,
            "samples": cfg.total_samples,
            "return_err_median_over_std": float(np.median(np.abs(r - r_ref)) / spread),
            "return_err_max_over_std": float(np.abs(r - r_ref).max() / spread),
            "elite_overlap": float(overlap),
            "same_best": float(np.mean(top[:, 0] == top_ref[:, 0])),
        })  # fmt: skip
    return rows


def stream_agreement(warp_nets: dict, base: PlannerConfig, device, max_points: int, steps: int = 3) -> list[dict]:
    """Whole control steps (CUDA graphs) with the concurrent branches against one stream, for both
    planners from the same state: the largest differences of the Dreamer rollout, the final
    returns and the joint targets after ``steps`` steps (zero when the branches are race-free and
    every kernel is deterministic)."""
    rows = []
    for cls, mass in ((InverseDynamicsPlanner, "full"), (ForwardDynamicsPlanner, "full")):
        for robots in (1, 64):
            cfg = sized_config(base, 8, robots, max_points)
            if cls is ForwardDynamicsPlanner:
                cfg = dataclasses.replace(cfg, sigma_rl=0.3, sigma_min=0.01)
            z = wp.array(initial_states(robots, seed=9), dtype=float, device=device)
            out = []
            for concurrent in (True, False):
                planner = cls(warp_nets[mass], dataclasses.replace(cfg, concurrent=concurrent), robots, device)
                for _ in range(steps):
                    planner.plan(z)
                wp.synchronize_device(device)
                out.append([a.numpy().astype(np.float64) for a in (planner.q_rl, planner.returns, planner.target)])
            diffs = [float(np.abs(a - b).max()) for a, b in zip(*out, strict=True)]
            rows.append({"planner": cls.__name__, "robots": robots, "steps": steps, "rollout_max_diff": diffs[0],
                         "returns_max_diff": diffs[1], "target_max_diff": diffs[2]})  # fmt: skip
    return rows


def read_results(path: Path) -> list[dict]:
    """Rows of a ``latency.csv`` written by this script, numbers parsed."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r["horizon"], r["robots"], r["median_ms"] = int(r["horizon"]), int(r["robots"]), float(r["median_ms"])
    return rows


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.replot:
        results = read_results(args.out / "latency.csv")
        plot(results, args.out / "latency.png", results[0]["device"] if results else "")
        return 0
    if args.quick:
        args.hidden = [32, 32]
        args.horizons = [h for h in args.horizons if h <= 8] or [4]
        args.robots = [b for b in args.robots if b <= 4] or [1]
        args.repeats, args.warmup, args.budget_s = 3, 1, 0.5
    quiet_warp()
    if args.no_mathdx:
        wp.config.enable_mathdx_gemm = False
    if args.tiles:
        set_tile_config(TileConfig(*args.tiles))
    set_small_batch_rows(args.simt_rows)
    dense_epilogue.force_layout(None if args.epilogue_layout == "auto" else args.epilogue_layout)
    wp.init()
    device = wp.get_device(args.device or ("cuda:0" if wp.is_cuda_available() else "cpu"))
    torch_device = torch.device("cuda", device.ordinal) if device.is_cuda else torch.device("cpu")
    if not device.is_cuda:
        torch.set_num_threads(1)  # Warp's CPU kernels run on one thread too; avoids oversubscription
    name = device.name if device.is_cuda else "cpu"
    base = PlannerConfig(
        precision=args.precision,
        use_graph=not args.no_graph,
        concurrent=not args.sequential,
        gemm=args.gemm,
        dreamer_step=args.dreamer_step,
    )
    if args.quick:
        base = dataclasses.replace(base, samples=40, policy_samples=8, elites=8, iterations=3)
    args.out.mkdir(parents=True, exist_ok=True)
    hidden = tuple(args.hidden)
    nets = {
        "full": random_networks(hidden=hidden, mass_kind="full", seed=0),
        "diagonal": random_networks(hidden=hidden, mass_kind="diagonal", seed=0),
    }
    warp_nets = {k: warp_networks(v, device) for k, v in nets.items()}
    flops_pt = {k: ref.inverse_point_flops(v) for k, v in nets.items()}
    bytes_pt = ref.inverse_point_bytes(nets[args.inverse_mass])
    bytes_pt_half = ref.inverse_point_bytes(nets[args.inverse_mass], hidden_bytes=2)  # float16 storage
    print(f"device: {name} ({device}); torch {torch.__version__} on {torch_device}; warp {wp.__version__}")
    print(
        f"networks: hidden {hidden} tanh; inverse mass {args.inverse_mass}; precision {args.precision}; "
        f"gemm {args.gemm}; epilogues {args.epilogue_layout}; tiles {tile_config()}; "
        f"batches of <= {args.simt_rows} rows on SIMT kernels"
    )
    print(
        f"FLOPs per trajectory point (inverse eval): full {flops_pt['full'] / 1e6:.2f} M, "
        f"diagonal {flops_pt['diagonal'] / 1e6:.2f} M"
    )
    fp32_peak, tf32_peak = peak_for(name, FP32_PEAK), peak_for(name, TF32_PEAK)
    fp16_peak = peak_for(name, FP16_PEAK)
    hbm = peak_for(name, HBM)

    methods = list(args.methods)
    extra = [p for p in dict.fromkeys(args.also_precisions) if p != args.precision]
    variants = variant_overrides(args, extra)
    for base_method in ("inverse_warp", "forward_lnn_forward"):
        if base_method in methods:
            at = methods.index(base_method) + 1
            methods[at:at] = [m for m in variants if m.startswith(base_method + "_")]
    results = []
    csv_path = args.out / "latency.csv"
    fields = [
        "method",
        "device",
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
    t_start = time.time()
    with open(csv_path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for method in methods:
            for robots in args.robots:
                if method == "inverse_torch" and robots > args.torch_max_robots:
                    print(f"skip {method} B={robots} (> --torch-max-robots {args.torch_max_robots})")
                    continue
                for horizon in args.horizons:
                    cfg = sized_config(base, horizon, robots, args.max_points)
                    cfg = with_overrides(cfg, variants.get(method, {}))
                    mass = (
                        args.inverse_mass
                        if method.startswith("inverse")
                        else ("diagonal" if method.startswith("forward_delan") else "full")
                    )
                    z = initial_states(robots)
                    try:
                        if method == "inverse_torch":
                            net_t = nets[mass].to(torch_device)
                            planner = TorchInversePlanner(net_t, cfg, robots)
                            zt = torch.as_tensor(z, device=torch_device)
                            timer = Timer("torch_cuda" if device.is_cuda else "cpu", device)

                            def step(planner=planner, zt=zt):
                                planner.plan(zt)
                        else:
                            cls = InverseDynamicsPlanner if method.startswith("inverse") else ForwardDynamicsPlanner
                            if cls is ForwardDynamicsPlanner:
                                cfg = dataclasses.replace(cfg, sigma_rl=0.3, sigma_min=0.01)
                            planner = cls(warp_nets[mass], cfg, robots, device)
                            zw = wp.array(z, dtype=float, device=device)
                            timer = Timer("warp_cuda" if device.is_cuda else "warp_cpu", device)

                            def step(planner=planner, zw=zw):
                                planner.plan(zw)

                        ms, n = measure(step, timer, args.warmup, args.repeats, args.budget_s)
                        graph = getattr(planner, "_graph", None) is not None
                    except Exception as exc:  # e.g. out of memory at large B: report and go on
                        print(f"{method} H={horizon} B={robots}: failed: {str(exc).splitlines()[0][:200]}")
                        if device.is_cuda:
                            torch.cuda.empty_cache()
                        continue
                    points = horizon * robots * cfg.total_samples
                    flops = cfg.iterations * points * flops_pt[mass]
                    row = {
                        "method": method,
                        "device": name,
                        "horizon": horizon,
                        "robots": robots,
                        "samples": cfg.samples,
                        "policy_samples": cfg.policy_samples,
                        "elites": cfg.elites,
                        "iterations": cfg.iterations,
                        "points_per_iter": points,
                        "median_ms": round(ms, 4),
                        "repeats": n,
                        "gflop": round(flops / 1e9, 3),
                        "floor_fp32_ms": round(1e3 * flops / fp32_peak, 4) if fp32_peak else "",
                        "floor_tf32_ms": round(1e3 * flops / tf32_peak, 4) if tf32_peak else "",
                        "floor_fp16_ms": round(1e3 * flops / fp16_peak, 4) if fp16_peak else "",
                        "floor_hbm_ms": round(
                            1e3 * cfg.iterations * points * (bytes_pt_half if cfg.precision == "float16" else bytes_pt)
                            / hbm, 4)  # fmt: skip
                        if hbm and method.startswith("inverse")
                        else "",
                    }
                    writer.writerow(row)
                    f.flush()
                    results.append(row)
                    print(
                        f"{method:28s} H={horizon:2d} B={robots:5d} S={cfg.total_samples:4d} "
                        f"median {ms:9.3f} ms over {n:3d} ({time.time() - t_start:6.1f} s)"
                        + ("" if graph or not device.is_cuda or method == "inverse_torch" else " NO GRAPH"),
                        flush=True,
                    )
                    del planner
    dense_cublas.set_padding(True)
    prof = {}
    if "inverse_warp" in methods:
        h_prof = 16 if 16 in args.horizons else args.horizons[-1]
        prof = stage_profile(
            warp_nets[args.inverse_mass], sized_config(base, h_prof, 1, args.max_points), device, h_prof, 1
        )
        with open(args.out / "profile.csv", "w", newline="") as f:
            f.write("stage,median_ms\n" + "".join(f"{k},{v:.4f}\n" for k, v in prof.items()))
    if args.kernel_profile and device.is_cuda:
        rows = []
        for h_k, b_k in ((16, 1), (8, max(args.robots))):
            cfg_k = sized_config(base, h_k, b_k, args.max_points)
            source, prof_k = kernel_profile(warp_nets[args.inverse_mass], cfg_k, device, b_k)
            total = sum(ms for _, ms, _ in prof_k)
            print(f"kernels of one eager inverse step on one stream ({source}), H={h_k} B={b_k} "
                  f"S={cfg_k.total_samples}: {total:.3f} ms GPU")  # fmt: skip
            for name_k, ms, n in prof_k[:16]:
                print(f"  {ms:9.3f} ms {100 * ms / total:5.1f}% x{n:<4d} {name_k[:90]}")
            rows += [
                {"horizon": h_k, "robots": b_k, "source": source, "kernel": k, "ms": ms, "launches": n}
                for k, ms, n in prof_k
            ]
        with open(args.out / "kernel_profile.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=["horizon", "robots", "source", "kernel", "ms", "launches"])
            writer.writeheader()
            writer.writerows(rows)
    # tracking of the two command modes
    track = tracking_experiment(nets[args.inverse_mass], base, args.max_points, device, torch_device,
                                robots=4 if args.quick else 64)  # fmt: skip
    with open(args.out / "tracking.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(track[0]))
        writer.writeheader()
        writer.writerows(track)
    fidelity = []
    if len(variants) > 0 or device.is_cuda:
        compared = {m: v for m, v in variants.items() if m.startswith("inverse_warp_") and "concurrent" not in v}
        fidelity = precision_fidelity(warp_nets[args.inverse_mass], base, compared, device, args.max_points,
                                      horizon=8 if args.quick else 16)  # fmt: skip
        if fidelity:
            with open(args.out / "precision.csv", "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(fidelity[0]))
                writer.writeheader()
                writer.writerows(fidelity)
    streams = []
    if args.also_sequential and device.is_cuda and base.concurrent:
        streams = stream_agreement(warp_nets, base, device, args.max_points)
        with open(args.out / "streams.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(streams[0]))
            writer.writeheader()
            writer.writerows(streams)
    plot(results, args.out / "latency.png", name)
    for r in streams:
        print(f"streams: {r['planner']} B={r['robots']}, {r['steps']} graph steps, concurrent vs one stream: max diff "
              f"rollout {r['rollout_max_diff']:.2e}, returns {r['returns_max_diff']:.2e}, "
              f"targets {r['target_max_diff']:.2e}")  # fmt: skip
    summary(results, track, name, flops_pt[args.inverse_mass], fp32_peak, tf32_peak, device, prof, fidelity,
            bytes_pt=(bytes_pt, bytes_pt_half), hbm=hbm)  # fmt: skip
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


def summary(
    results, track, device_name, flops_pt, fp32_peak, tf32_peak, device, prof, fidelity=(), bytes_pt=(0, 0), hbm=None
) -> None:
    def get(method, h, b):
        for r in results:
            if r["method"] == method and r["horizon"] == h and r["robots"] == b:
                return r
        return None

    print()
    print(f"=== planner latency per control step, median ms ({device_name}) ===")
    methods = list(dict.fromkeys(r["method"] for r in results))
    hs = sorted({r["horizon"] for r in results})
    for b in sorted({r["robots"] for r in results}):
        s = next((r["samples"] + r["policy_samples"] for r in results if r["robots"] == b), 0)
        print(f"B={b} (S={s} at H={hs[0]}; see CSV for shrunk M)")
        print("  " + "method".ljust(36) + "".join(f"H={h:<8d}" for h in hs))
        for m in methods:
            cells = [get(m, h, b) for h in hs]
            print("  " + m.ljust(36) + "".join(f"{c['median_ms']:<10.3f}" if c else "-".ljust(10) for c in cells))
    tor = get("inverse_torch", 16, 1)
    lnns = [c for c in (get(m, 16, 1) for m in methods if m.startswith("forward_lnn_forward")) if c]
    lnn = min(lnns, key=lambda r: r["median_ms"]) if lnns else None  # the fastest forward baseline
    print("targets:")
    for method in (m for m in methods if m.startswith("inverse_warp")):
        inv, big = get(method, 16, 1), get(method, 8, 4096)
        if inv:
            print(
                f"  {method} H=16 B=1: {inv['median_ms']:.3f} ms (target <= 2 ms); FLOP floor fp32 "
                f"{inv['floor_fp32_ms']} ms, tf32 {inv['floor_tf32_ms']} ms, fp16 {inv.get('floor_fp16_ms', '')} ms; "
                f"byte floor of the layer-by-layer dense passes {inv.get('floor_hbm_ms', '')} ms"
            )
        if inv and tor:
            print(f"    vs inverse_torch: {tor['median_ms'] / inv['median_ms']:.1f}x (target >= 20x)")
        if inv and lnn:
            print(f"    vs {lnn['method']}: {lnn['median_ms'] / inv['median_ms']:.1f}x (target >= 4x)")
        if big:
            print(
                f"  {method} H=8 B=4096 (S={big['samples'] + big['policy_samples']}): {big['median_ms']:.3f} ms "
                f"(target <= 20 ms); floor fp32 {big['floor_fp32_ms']} ms, tf32 {big['floor_tf32_ms']} ms, "
                f"bytes {big.get('floor_hbm_ms', '')} ms"
            )
    print(f"  FLOPs/point {flops_pt / 1e6:.2f} M; peaks assumed: fp32 {fp32_peak}, tf32 {tf32_peak} FLOP/s")
    print(f"  dense-layer bytes/point {bytes_pt[0] / 1e3:.1f} kB (float32, as implemented; float16 storage "
          f"{bytes_pt[1] / 1e3:.1f} kB); HBM assumed {hbm} B/s")  # fmt: skip
    if prof:
        print(
            "inverse_warp stages at B=1 (median ms; eager launches, [graph] = one CUDA graph each): "
            + ", ".join(f"{k} {v:.3f}" for k, v in prof.items())
        )
    for r in fidelity:
        print(
            f"precision {r['precision']} vs {r['reference']} (H={r['horizon']}, same samples): return error "
            f"median {r['return_err_median_over_std']:.2e} / max {r['return_err_max_over_std']:.2e} of the returns' "
            f"std; elites shared {100 * r['elite_overlap']:.0f}%; same best {100 * r['same_best']:.0f}%"
        )
    print("command tracking (one step on the learned model, RMS vs planned q_1):")
    for r in track:
        print(
            f"  {r['command']:15s} joints {r['joint_rms_rad']:.3e} rad, base {r['base_rms']:.3e}, "
            f"torque vs plan {r['torque_rms_Nm']:.3e} N m"
        )


if __name__ == "__main__":
    sys.exit(main())
