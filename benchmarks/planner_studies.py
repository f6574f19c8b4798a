"""Side studies of the planner benchmark (``scripts/bench_planner.py``), each on one configuration:
the stages of a control step (profile.csv), its kernels' GPU time (CUDA, kernel_profile.csv), one
step of command tracking on the learned model (tracking.csv), the returns and elites of other
precisions on the same samples (precision.csv), and the concurrent branches against one stream
(CUDA, streams.csv).

  python benchmarks/planner_studies.py --out studies                 # CUDA: every study
  python benchmarks/planner_studies.py --out /tmp/s --quick --precisions float32   # CPU smoke test
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import _bootstrap
import numpy as np
import torch
import warp as wp

from pepc_warp.kernels.mlp import PRECISIONS
from pepc_warp.planning import (
    ForwardDynamicsPlanner,
    InverseDynamicsPlanner,
    PlannerConfig,
    random_networks,
    warp_networks,
)
from pepc_warp.planning import reference as ref
from pepc_warp.robots import go1

bp = _bootstrap.bench_planner()
DeviceTimer, capped_config, median_time = bp.DeviceTimer, bp.capped_config, bp.median_time
forward_sampling, standing_states, write_rows = bp.forward_sampling, bp.standing_states, bp.write_rows
STUDIES = ("stages", "kernels", "tracking", "precision", "streams")


def stage_profile(warp_nets, base: PlannerConfig, device, horizon: int, robots: int, repeats: int = 20):
    """Median ms of the stages of one inverse control step, launched eagerly and (CUDA) each
    captured in its own graph (``[graph]``)."""
    cfg = dataclasses.replace(base, horizon=horizon, use_graph=False)
    planner = InverseDynamicsPlanner(warp_nets, cfg, robots, device)
    planner.plan(standing_states(robots))
    timer = DeviceTimer("warp_cuda" if device.is_cuda else "warp_cpu", device)
    stages = {
        "dreamer_rollout": planner._dreamer_rollout,
        "evaluate (1 iter)": planner._evaluate,
        "elites+refit (1 iter)": lambda: planner._refit(0),
        "command": planner._command,
        "whole step (eager)": planner._control_step,
    }
    out = {name: median_time(fn, timer, 2, repeats, 1.0)[0] for name, fn in stages.items()}
    if device.is_cuda:  # the same stages each captured in a CUDA graph: their share of the real step
        for name, fn in stages.items():
            with wp.ScopedCapture(device=device) as capture:
                fn()
            graph = capture.graph
            key = name.replace(" (eager)", "") + " [graph]"
            out[key] = median_time(lambda g=graph: wp.capture_launch(g), timer, 2, repeats, 1.0)[0]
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
    z = standing_states(robots)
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


def command_tracking(nets, base: PlannerConfig, max_points: int, device, torch_device, horizon=8, robots=64):
    """Rows (one per command mode) of one step of command tracking on the learned model: plan from
    the same states and seed, apply the joint target through the PD actuator (torque-limited) on
    the learned forward model, and give the RMS of the reached joint angles [rad] and base
    coordinates against the planned q_1, and of the applied torque against the planned u_0 [N m].
    The closed-loop measurement in the simulator is ``benchmarks/eval_tracking.py``."""
    rows = []
    z = standing_states(robots, seed=3)
    nets64 = nets.to(torch.float64).to(torch_device)
    for mode in ("pd_inversion", "joint_position"):
        cfg = dataclasses.replace(capped_config(base, horizon, robots, max_points), command=mode, use_graph=False)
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


def precision_fidelity(warp_nets, base: PlannerConfig, variants: dict, device, max_points: int, horizon=16, robots=1):
    """Score the same sampled trajectories with ``base`` and each of ``variants`` (name ->
    PlannerConfig overrides; on CUDA also one-stream evaluation): the return error relative to
    the returns' spread, and how many of the reference's elites (top M_elite) each variant also
    ranks as elites."""
    cfg = dataclasses.replace(capped_config(base, horizon, robots, max_points), use_graph=False)
    z = standing_states(robots, seed=5)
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
        other = InverseDynamicsPlanner(warp_nets, dataclasses.replace(cfg, **over), robots, device)
        other.plan(z)  # same state: same q0, qdot0
        wp.copy(other.samples, reference.samples)
        other._evaluate()
        r = other.returns.numpy().astype(np.float64)
        top = np.argsort(-r, axis=1)[:, :k]
        overlap = np.mean([len(set(a) & set(b)) / k for a, b in zip(top_ref, top, strict=True)])
        spread = max(float(r_ref.std()), 1e-12)
        rows.append({
            "precision": precision,
            "reference": f"inverse_warp ({cfg.precision})",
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
            cfg = capped_config(base, 8, robots, max_points)
            if cls is ForwardDynamicsPlanner:
                cfg = forward_sampling(cfg)
            z = wp.array(standing_states(robots, seed=9), dtype=float, device=device)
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


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="folder for the studies' CSVs")
    p.add_argument("--studies", nargs="+", default=list(STUDIES), choices=STUDIES)
    p.add_argument("--precisions", nargs="*", default=["float16", "float32"], choices=PRECISIONS,
                   help="precisions scored against --precision's on the same samples")  # fmt: skip
    p.add_argument("--robots", type=int, default=4096, help="the kernel profile's large B (at H = 8)")
    p.add_argument("--max-points", type=int, default=1 << 19, help="H*B*S cap per iteration")
    p.add_argument("--precision", default=PlannerConfig.precision, choices=PRECISIONS)
    p.add_argument("--inverse-mass", default="full", choices=["full", "diagonal"])
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--device", default=None, help="Warp device (default: cuda:0 if present)")
    p.add_argument("--planner", action="append", default=[], metavar="KEY=VALUE", help="PlannerConfig override")
    p.add_argument("--quick", action="store_true", help="tiny nets and sizes (CPU smoke test)")
    args = p.parse_args(argv)
    args.no_graph, args.sequential = False, False
    try:
        bp.base_config(args)
    except ValueError as exc:
        p.error(str(exc))
    if args.quick:
        args.hidden = [32, 32]
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    device, torch_device, name = bp.open_device(args.device)
    base = bp.base_config(args)
    args.out.mkdir(parents=True, exist_ok=True)
    nets = {kind: random_networks(hidden=tuple(args.hidden), mass_kind=kind, seed=0) for kind in ("full", "diagonal")}
    warp_nets = {k: warp_networks(v, device) for k, v in nets.items()}
    inv_nets = warp_nets[args.inverse_mass]
    print(f"device: {name}; hidden {tuple(args.hidden)}; inverse mass {args.inverse_mass}; {args.precision}")
    if "stages" in args.studies:
        h = 8 if args.quick else 16
        prof = stage_profile(inv_nets, capped_config(base, h, 1, args.max_points), device, h, 1)
        write_rows(args.out / "profile.csv", [{"stage": k, "median_ms": round(v, 4)} for k, v in prof.items()])
        print("inverse_warp stages at B=1 (median ms; [graph] = one CUDA graph each): "
              + ", ".join(f"{k} {v:.3f}" for k, v in prof.items()))  # fmt: skip
    if "kernels" in args.studies and device.is_cuda:
        rows = []
        for h_k, b_k in ((16, 1), (8, args.robots)):
            cfg_k = capped_config(base, h_k, b_k, args.max_points)
            source, prof_k = kernel_profile(inv_nets, cfg_k, device, b_k)
            total = sum(ms for _, ms, _ in prof_k)
            print(f"kernels of one eager inverse step on one stream ({source}), H={h_k} B={b_k} "
                  f"S={cfg_k.total_samples}: {total:.3f} ms GPU")  # fmt: skip
            for name_k, ms, n in prof_k[:16]:
                print(f"  {ms:9.3f} ms {100 * ms / total:5.1f}% x{n:<4d} {name_k[:90]}")
            rows += [{"horizon": h_k, "robots": b_k, "source": source, "kernel": k, "ms": ms, "launches": n}
                     for k, ms, n in prof_k]  # fmt: skip
        write_rows(args.out / "kernel_profile.csv", rows)
    if "tracking" in args.studies:
        track = command_tracking(nets[args.inverse_mass], base, args.max_points, device, torch_device,
                                 robots=4 if args.quick else 64)  # fmt: skip
        write_rows(args.out / "tracking.csv", track)
        print("command tracking (one step on the learned model, RMS vs planned q_1):")
        for r in track:
            print(f"  {r['command']:15s} joints {r['joint_rms_rad']:.3e} rad, base {r['base_rms']:.3e}, "
                  f"torque vs plan {r['torque_rms_Nm']:.3e} N m")  # fmt: skip
    variants = {f"inverse_warp_{p}": {"precision": p} for p in args.precisions if p != args.precision}
    if "precision" in args.studies and (variants or device.is_cuda):
        fidelity = precision_fidelity(inv_nets, base, variants, device, args.max_points,
                                      horizon=8 if args.quick else 16)  # fmt: skip
        write_rows(args.out / "precision.csv", fidelity)
        for r in fidelity:
            print(f"precision {r['precision']} vs {r['reference']} (H={r['horizon']}, same samples): return error "
                  f"median {r['return_err_median_over_std']:.2e} / max {r['return_err_max_over_std']:.2e} of the "
                  f"returns' std; elites shared {100 * r['elite_overlap']:.0f}%; same best "
                  f"{100 * r['same_best']:.0f}%")  # fmt: skip
    if "streams" in args.studies and device.is_cuda:
        streams = stream_agreement(warp_nets, base, device, args.max_points)
        write_rows(args.out / "streams.csv", streams)
        for r in streams:
            print(f"streams: {r['planner']} B={r['robots']}, {r['steps']} graph steps, concurrent vs one stream: "
                  f"max diff rollout {r['rollout_max_diff']:.2e}, returns {r['returns_max_diff']:.2e}, "
                  f"targets {r['target_max_diff']:.2e}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
