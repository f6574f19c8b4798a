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
import sys
import time
from pathlib import Path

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
from pepc_warp.planning.benchmark import (  # noqa: E402
    FP16_PEAK,
    FP32_PEAK,
    HBM,
    TF32_PEAK,
    DeviceTimer,
    capped_config,
    forward_sampling,
    median_time,
    peak_for,
    standing_states,
)
from pepc_warp.planning.config import DREAMER_STEPS  # noqa: E402
from pepc_warp.planning.studies import (  # noqa: E402
    PADDING,
    command_tracking,
    kernel_profile,
    precision_fidelity,
    stage_profile,
    stream_agreement,
    with_overrides,
)
from pepc_warp.warp_logging import quiet_warp  # noqa: E402

METHODS = ("inverse_warp", "inverse_torch", "forward_delan", "forward_lnn_forward")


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
    args = p.parse_args(argv)
    for flag, values in (("--horizons", args.horizons), ("--robots", args.robots), ("--hidden", args.hidden)):
        if min(values) < 1:
            p.error(f"{flag} must be positive, got {values}")
    if args.repeats < 1 or args.warmup < 0 or args.budget_s <= 0 or args.max_points < 1:
        p.error("need --repeats >= 1, --warmup >= 0, --budget-s > 0 and --max-points >= 1")
    return args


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


def time_control_step(method: str, cfg: PlannerConfig, nets, warp_nets, robots: int, device, torch_device, args):
    """(median ms, control steps timed, whether the step ran as a CUDA graph) of ``method``'s
    planner at ``cfg`` for ``robots`` standing robots."""
    z = standing_states(robots)
    if method == "inverse_torch":
        planner = TorchInversePlanner(nets.to(torch_device), cfg, robots)
        state = torch.as_tensor(z, device=torch_device)
        timer = DeviceTimer("torch_cuda" if device.is_cuda else "cpu", device)
    else:
        cls = InverseDynamicsPlanner if method.startswith("inverse") else ForwardDynamicsPlanner
        planner = cls(warp_nets, cfg, robots, device)
        state = wp.array(z, dtype=float, device=device)
        timer = DeviceTimer("warp_cuda" if device.is_cuda else "warp_cpu", device)
    ms, n = median_time(lambda: planner.plan(state), timer, args.warmup, args.repeats, args.budget_s)
    return ms, n, getattr(planner, "_graph", None) is not None


def latency_row(method, device_name, cfg, robots, ms, repeats, flops_per_point, peaks, point_bytes, hbm) -> dict:
    """A ``latency.csv`` row: the configuration, the median and its floors, by FLOPs at each of
    ``peaks`` (name -> FLOP/s or None) and by the dense passes' bytes (``point_bytes`` per
    trajectory point, None for none) at ``hbm`` B/s."""
    points = cfg.horizon * robots * cfg.total_samples
    flops = cfg.iterations * points * flops_per_point
    row = {
        "method": method,
        "device": device_name,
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
    device_name = args.device or ("cuda:0" if wp.is_cuda_available() else "cpu")
    try:
        device = wp.get_device(device_name)
    except (RuntimeError, ValueError) as exc:
        raise SystemExit(f"bench_planner: no device {device_name!r} ({exc})") from exc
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
    peaks = {"fp32": fp32_peak, "tf32": tf32_peak, "fp16": fp16_peak}
    t_start = time.time()
    with open(args.out / "latency.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=LATENCY_FIELDS)
        writer.writeheader()
        for method in methods:
            mass = method_mass(method, args.inverse_mass)
            for robots in args.robots:
                if method == "inverse_torch" and robots > args.torch_max_robots:
                    print(f"skip {method} B={robots} (> --torch-max-robots {args.torch_max_robots})")
                    continue
                for horizon in args.horizons:
                    cfg = capped_config(base, horizon, robots, args.max_points)
                    cfg = with_overrides(cfg, variants.get(method, {}))
                    if method.startswith("forward"):
                        cfg = forward_sampling(cfg)
                    try:
                        ms, n, graph = time_control_step(method, cfg, nets[mass], warp_nets[mass], robots, device,
                                                         torch_device, args)  # fmt: skip
                    except Exception as exc:  # e.g. out of memory at large B: report and go on
                        print(f"{method} H={horizon} B={robots}: failed: {str(exc).splitlines()[0][:200]}")
                        if device.is_cuda:
                            torch.cuda.empty_cache()
                        continue
                    point_bytes = bytes_pt_half if cfg.precision == "float16" else bytes_pt
                    row = latency_row(method, name, cfg, robots, ms, n, flops_pt[mass], peaks,
                                      point_bytes if hbm and method.startswith("inverse") else None, hbm)  # fmt: skip
                    writer.writerow(row)
                    f.flush()
                    results.append(row)
                    print(
                        f"{method:28s} H={horizon:2d} B={robots:5d} S={cfg.total_samples:4d} "
                        f"median {ms:9.3f} ms over {n:3d} ({time.time() - t_start:6.1f} s)"
                        + ("" if graph or not device.is_cuda or method == "inverse_torch" else " NO GRAPH"),
                        flush=True,
                    )
    dense_cublas.set_padding(True)
    prof = {}
    if "inverse_warp" in methods:
        h_prof = 16 if 16 in args.horizons else args.horizons[-1]
        prof = stage_profile(
            warp_nets[args.inverse_mass], capped_config(base, h_prof, 1, args.max_points), device, h_prof, 1
        )
        with open(args.out / "profile.csv", "w", newline="") as f:
            f.write("stage,median_ms\n" + "".join(f"{k},{v:.4f}\n" for k, v in prof.items()))
    if args.kernel_profile and device.is_cuda:
        rows = []
        for h_k, b_k in ((16, 1), (8, max(args.robots))):
            cfg_k = capped_config(base, h_k, b_k, args.max_points)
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
        if rows:
            write_rows(args.out / "kernel_profile.csv", rows)
    # tracking of the two command modes
    track = command_tracking(nets[args.inverse_mass], base, args.max_points, device, torch_device,
                                robots=4 if args.quick else 64)  # fmt: skip
    write_rows(args.out / "tracking.csv", track)
    fidelity = []
    if len(variants) > 0 or device.is_cuda:
        compared = {m: v for m, v in variants.items() if m.startswith("inverse_warp_") and "concurrent" not in v}
        fidelity = precision_fidelity(warp_nets[args.inverse_mass], base, compared, device, args.max_points,
                                      horizon=8 if args.quick else 16)  # fmt: skip
        if fidelity:
            write_rows(args.out / "precision.csv", fidelity)
    streams = []
    if args.also_sequential and device.is_cuda and base.concurrent:
        streams = stream_agreement(warp_nets, base, device, args.max_points)
        write_rows(args.out / "streams.csv", streams)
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
