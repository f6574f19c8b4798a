"""Latency of the planners' Dreamer rollout: the grid rollout (the whole rollout in one launch,
:mod:`pepc_warp.kernels.dreamer_grid`) against the layer-by-layer path.

For each robot count B and horizon H, every path rolls out the same random networks (the paper's
sizes, [256, 256] tanh, full mass matrix, unless --hidden) from the same states, each captured in
one CUDA graph (CUDA) and timed with device events: median of --repeats launches after warm-up.
The grid rollout is timed at every --grid-block-dims and --grids (0: its default grid); the
rollouts' largest difference from the layer path (relative to the states' scale) is printed beside
the times. Writes <out>/dreamer.csv and prints a short table last.

  python benchmarks/bench_dreamer.py --out bench_out                     # GPU
  python benchmarks/bench_dreamer.py --out /tmp/d --quick                # CPU smoke test
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import _bootstrap
import numpy as np
import warp as wp

from pepc_warp.kernels import dreamer_grid, trajectory
from pepc_warp.kernels.mlp import PRECISIONS
from pepc_warp.planning import InverseDynamicsPlanner, PlannerConfig, random_networks, warp_networks
from pepc_warp.robots import go1

standing_states = _bootstrap.bench_planner().standing_states

FACTOR_AHEAD = {"auto": None, "on": True, "off": False}
"""``--grid-factor-ahead`` choices -> ``GridDreamerRollout(factor_ahead=...)``."""


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="folder for dreamer.csv")
    p.add_argument("--robots", type=int, nargs="+", default=[1, 4, 16, 64, 256])
    p.add_argument("--horizons", type=int, nargs="+", default=[8, 16])
    p.add_argument("--grid-block-dims", type=int, nargs="*", default=[dreamer_grid.BLOCK_DIM],
                   help="grid rollout block sizes (none: skip)")  # fmt: skip
    p.add_argument("--grids", type=int, nargs="+", default=[0], help="grid rollout block counts (0: its default)")
    p.add_argument("--grid-factor-ahead", nargs="+", choices=FACTOR_AHEAD, default=["auto"],
                   help="grid rollout: factor blocks ahead of the solve (auto: its default; on / off)")  # fmt: skip
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--precision", default=PlannerConfig.precision, choices=PRECISIONS,
                   help="GEMM precision of the layer-by-layer path (the grid rollout is float32)")  # fmt: skip
    p.add_argument("--phase-profile", action="store_true",
                   help="CUDA: also time each phase of the grid rollout alone (phase_profile.csv)")  # fmt: skip
    p.add_argument("--phase-stamps", action="store_true",
                   help="CUDA: also stamp each phase of the whole grid rollout with each block's cycle counter "
                        "(phase_stamps.csv)")  # fmt: skip
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--device", default=None, help="Warp device (default: cuda:0 if present)")
    p.add_argument("--quick", action="store_true", help="tiny networks and sizes (CPU smoke test)")
    args = p.parse_args(argv)
    if args.quick:
        args.robots, args.horizons, args.hidden, args.repeats = [1, 3], [4], [16, 16], 5
        args.grid_block_dims, args.grids = args.grid_block_dims[:1], [0]
    return args


def rollout_timer(planner: InverseDynamicsPlanner, device, repeats: int, warmup: int):
    """(median ms, rollout q_rl as NumPy) of the planner's Dreamer rollout alone."""

    def run():
        trajectory.split_state(planner.z, planner.q0, planner.qdot0)
        planner._dreamer_rollout()

    run()  # compiles and loads every module before a capture
    wp.synchronize_device(device)
    graph = None
    if device.is_cuda:
        with wp.ScopedCapture(device=device) as capture:
            run()
        graph = capture.graph

    def launch():
        if graph is not None:
            wp.capture_launch(graph)
        else:
            run()

    for _ in range(warmup):
        launch()
    times = []
    for _ in range(repeats):
        if device.is_cuda:
            e0, e1 = wp.Event(device, enable_timing=True), wp.Event(device, enable_timing=True)
            wp.record_event(e0)
            launch()
            wp.record_event(e1)
            wp.synchronize_event(e1)
            times.append(wp.get_event_elapsed_time(e0, e1))
        else:
            t0 = time.perf_counter()
            launch()
            wp.synchronize_device(device)
            times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times), planner.q_rl.numpy().copy()


def _grid_setup(nets, robots: int, device, horizon: int, factor_ahead: bool | None):
    """A grid rollout with the Go1's PD constants, standing start states and its output buffers."""
    from pepc_warp.kernels.lagrangian import NQ, NU

    q_default = wp.array(go1.DEFAULT_JOINT_POS, dtype=float, device=device)
    limit = wp.array(go1.TORQUE_LIMIT, dtype=float, device=device)
    roll = dreamer_grid.GridDreamerRollout(
        nets.dynamics, nets.policy, robots, q_default=q_default, torque_limit=limit, kp=go1.DEFAULT_KP,
        kd=go1.DEFAULT_KD, action_scale=go1.ACTION_SCALE, dt=nets.dt, factor_ahead=factor_ahead,
    )  # fmt: skip
    z = standing_states(robots)
    q0, v0 = wp.array(z[:, :NQ], device=device), wp.array(z[:, NQ:], device=device)
    q, v = wp.zeros_like(q0), wp.zeros_like(v0)
    q_rl = wp.zeros((robots, horizon, NQ), dtype=float, device=device)
    a_rl = wp.zeros((robots, horizon, NU), dtype=float, device=device)
    return roll, q0, v0, q, v, q_rl, a_rl


def phase_profile(
    nets, robots: int, device, horizon: int = 16, launches: int = 100, factor_ahead: bool | None = None
) -> dict[str, float]:
    """Microseconds of each phase of the grid rollout's first step, each launched alone (graphs of
    ``launches`` launches, median of 7, less an empty launch), of one barrier (two phases in one
    launch less the two alone) and of the whole rollout in one launch. (A solve launched alone
    takes ``M^-1`` from the last launch when factor blocks run ahead: the factor is timed in the
    heads phase.)"""

    roll, q0, v0, q, v, q_rl, a_rl = _grid_setup(nets, robots, device, horizon, factor_ahead)
    dreamer_grid.grid_rollout(roll, q0, v0, q, v, q_rl, a_rl)  # compiles; fills every buffer with a real step
    s = roll.state(q0, v0, q, v, q_rl, a_rl)
    kernel = dreamer_grid._rollout_kernel(roll.block_dim)

    def timed(begin: int, end: int) -> float:
        with wp.ScopedCapture(device=device) as capture:
            for _ in range(launches):
                roll.counter.zero_()
                wp.launch(kernel, dim=(roll.grid, roll.block_dim), inputs=[roll.model, begin, end, roll.block_dim,
                          roll.grid, roll.scratch], outputs=[s], block_dim=roll.block_dim, device=device)  # fmt: skip
        times = []
        for _ in range(7):
            e0, e1 = wp.Event(device, enable_timing=True), wp.Event(device, enable_timing=True)
            wp.record_event(e0)
            wp.capture_launch(capture.graph)
            wp.record_event(e1)
            wp.synchronize_event(e1)
            times.append(1e3 * wp.get_event_elapsed_time(e0, e1) / launches)
        return statistics.median(times)

    m = roll.model
    empty = timed(1, 1)
    out = {"empty launch": empty}
    single = []
    for p in range(roll.phases_per_step):
        name = (
            "solve"
            if p == m.solve
            else "heads"
            if p == m.heads
            else f"forward {p}"
            if p < m.heads
            else f"reverse {p - m.heads}"
        )
        single.append(timed(1 + p, 2 + p) - empty)
        out[name] = single[-1]
    out["barrier"] = timed(1, 3) - empty - single[0] - single[1]
    out[f"whole rollout H={horizon}"] = timed(0, roll.phases(horizon))
    return out


def _phase_name(m, p: int) -> str:
    """Name of phase ``p`` within a step of the grid rollout's model ``m``."""
    if p == m.solve:
        return "solve"
    if p == m.heads:
        return "heads"
    return f"forward {p}" if p < m.heads else f"reverse {p - m.heads}"


def phase_stamps(
    nets, robots: int, device, horizon: int = 16, repeats: int = 30, factor_ahead: bool | None = None
) -> list[dict]:
    """Where the whole grid rollout's time goes, phase by phase, from each block's cycle counter
    at each barrier (:func:`~pepc_warp.kernels.dreamer_grid.grid_rollout` with ``stamps``; one
    launch of all phases, as the planner runs it). Per phase within a step (steps 1.. H-1, all
    repeats; medians): its period (barrier release to the next release, as a block sees it), the
    work of the slowest and of the median block, and the shortest barrier wait after it (the last
    block to arrive waits least: about the barrier's own latency). Cycles become microseconds at the
    clock rate given by block 0's cycles over the launch's event time."""

    roll, q0, v0, q, v, q_rl, a_rl = _grid_setup(nets, robots, device, horizon, factor_ahead)
    total = roll.phases(horizon)
    stamps = wp.zeros((roll.grid, total + 1, 2), dtype=wp.int64, device=device)
    runs, rates = [], []
    for r in range(repeats + 2):  # two warm-up launches (compile, load)
        e0, e1 = wp.Event(device, enable_timing=True), wp.Event(device, enable_timing=True)
        wp.record_event(e0)
        dreamer_grid.grid_rollout(roll, q0, v0, q, v, q_rl, a_rl, stamps=stamps)
        wp.record_event(e1)
        wp.synchronize_event(e1)
        if r >= 2:
            st = stamps.numpy().astype(np.float64)
            runs.append(st)
            rates.append((st[0, total, 0] - st[0, 0, 0]) / (1e3 * wp.get_event_elapsed_time(e0, e1)))
    head = {"robots": robots, "grid": roll.grid, "factor_ahead": int(roll.factor_ahead)}
    names = [_phase_name(roll.model, p) for p in range(roll.phases_per_step)]
    return [{**head, **r} for r in stamp_summary(runs, statistics.median(rates), names, horizon)]


def stamp_summary(runs: list[np.ndarray], per_us: float, names: list[str], horizon: int) -> list[dict]:
    """:func:`phase_stamps`' table from the stamps of each run, (grid, phases + 1, 2) cycle counts
    (arrival at and departure from each barrier, block by block; see
    :func:`~pepc_warp.kernels.dreamer_grid.grid_rollout`), at ``per_us`` cycles per microsecond,
    for a rollout of ``horizon`` steps of ``len(names)`` phases (after the init phase)."""
    pps = len(names)
    total = 1 + horizon * pps
    rows = []
    for p, name in enumerate(names):
        period, slow, med, wait = [], [], [], []
        for st in runs:
            if st.shape[1] != total + 1:
                raise ValueError(f"stamps of a {horizon}-step rollout need {total + 1} phases, got {st.shape[1]}")
            for g in (1 + k * pps + p for k in range(1, horizon)):
                work = st[:, g + 1, 0] - st[:, g, 1]
                slow.append(work.max())
                med.append(np.median(work))
                if g + 1 < total:  # the last phase has no barrier after it
                    period.append(np.median(st[:, g + 1, 1] - st[:, g, 1]))
                    wait.append((st[:, g + 1, 1] - st[:, g + 1, 0]).min())
        rows.append({"phase": p, "name": name, "period_us": float(np.median(period)) / per_us if period else np.nan,
                     "work_slowest_us": float(np.median(slow)) / per_us,
                     "work_median_us": float(np.median(med)) / per_us,
                     "barrier_us": float(np.median(wait)) / per_us if wait else np.nan,
                     "clock_mhz": per_us})  # fmt: skip
    return rows


def main(argv=None) -> int:
    args = parse_args(argv)
    device = wp.get_device(args.device) if args.device else wp.get_device("cuda:0" if wp.is_cuda_available() else "cpu")
    nets = warp_networks(random_networks(hidden=tuple(args.hidden), mass_kind="full", seed=0), device)
    grid_block_dims = args.grid_block_dims if device.is_cuda else [dreamer_grid.BLOCK_DIM][: len(args.grid_block_dims)]
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for robots in args.robots:
        for horizon in args.horizons:
            cfg = PlannerConfig(horizon=horizon, samples=8, policy_samples=0, elites=4, precision=args.precision)
            z = standing_states(robots)
            layers = InverseDynamicsPlanner(nets, dataclasses.replace(cfg, dreamer_step="layers"), robots, device)
            layers._set_state(z)
            t_layers, q_layers = rollout_timer(layers, device, args.repeats, args.warmup)
            scale = float(np.abs(q_layers).max())
            row = {"device": device.name if device.is_cuda else "cpu", "robots": robots, "horizon": horizon,
                   "layers_ms": round(t_layers, 4)}  # fmt: skip
            grid_ok = dreamer_grid.supported(nets.dynamics, nets.policy, robots)
            variants = [(bd, g, fa) for bd in grid_block_dims for g in (args.grids if device.is_cuda else [0])
                        for fa in args.grid_factor_ahead]  # fmt: skip
            for bd, g, fa in variants if grid_ok else []:
                gcfg = dataclasses.replace(cfg, dreamer_step="grid")
                grid = InverseDynamicsPlanner(nets, gcfg, robots, device)
                grid._grid = dreamer_grid.GridDreamerRollout(
                    nets.dynamics, nets.policy, robots, q_default=grid.q_default, torque_limit=grid.torque_limit,
                    kp=cfg.kp, kd=cfg.kd, action_scale=go1.ACTION_SCALE, dt=nets.dt, block_dim=bd, grid=g or None,
                    factor_ahead=FACTOR_AHEAD[fa],
                )  # fmt: skip
                grid._set_state(z)
                t_grid, q_grid = rollout_timer(grid, device, args.repeats, args.warmup)
                name = f"grid{bd}" + (f"x{g}" if g else "") + ("" if fa == "auto" else f"_ahead_{fa}")
                row[f"{name}_blocks"] = grid._grid.grid
                row[f"{name}_factor_ahead"] = int(grid._grid.factor_ahead)
                row[f"{name}_ms"] = round(t_grid, 4)
                row[f"{name}_rel_diff"] = float(np.abs(q_grid - q_layers).max() / max(scale, 1e-12))
            rows.append(row)
            print(row, flush=True)
    prof_rows = []
    if args.phase_profile and device.is_cuda:
        for robots in args.robots:
            for fa in args.grid_factor_ahead if dreamer_grid.supported(nets.dynamics, nets.policy, robots) else []:
                prof = phase_profile(nets, robots, device, factor_ahead=FACTOR_AHEAD[fa])
                prof_rows += [{"robots": robots, "factor_ahead": fa, "part": k, "us": round(v, 3)}
                              for k, v in prof.items()]  # fmt: skip
                print(f"grid rollout phases, B={robots}, factor ahead {fa} (us, each alone net of an empty launch): "
                      + ", ".join(f"{k} {v:.2f}" for k, v in prof.items()), flush=True)  # fmt: skip
        with open(args.out / "phase_profile.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=["robots", "factor_ahead", "part", "us"])
            writer.writeheader()
            writer.writerows(prof_rows)
    if args.phase_stamps and device.is_cuda:
        stamp_rows = []
        for robots in args.robots:
            for fa in args.grid_factor_ahead if dreamer_grid.supported(nets.dynamics, nets.policy, robots) else []:
                got = phase_stamps(nets, robots, device, horizon=max(args.horizons), factor_ahead=FACTOR_AHEAD[fa])
                stamp_rows += got
                print(f"grid rollout phase stamps, B={robots}, grid {got[0]['grid']}, factor ahead {fa}, "
                      f"H={max(args.horizons)} (us; clock {got[0]['clock_mhz']:.0f} MHz): period / slowest block's "
                      "work / median block's work / least barrier wait after it", flush=True)  # fmt: skip
                for r in got:
                    print(f"  {r['name']:>10}: {r['period_us']:6.2f} {r['work_slowest_us']:6.2f} "
                          f"{r['work_median_us']:6.2f} {r['barrier_us']:6.2f}")  # fmt: skip
        with open(args.out / "phase_stamps.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(stamp_rows[0]) if stamp_rows else ["robots"])
            writer.writeheader()
            writer.writerows(stamp_rows)
    names = list(dict.fromkeys(k[: -len("_ms")] for r in rows for k in r if k.endswith("_ms") and k != "layers_ms"))
    with open(args.out / "dreamer.csv", "w", newline="") as f:
        fields = list(dict.fromkeys(k for r in rows for k in r))
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    print(f"=== Dreamer rollout, median ms ({rows[0]['device']}; layers at {args.precision}; grid float32) ===")
    head = f"{'B':>5} {'H':>3} {'layers':>9}" + "".join(f" {n:>13}" for n in names)
    print(head + "  speedup (best)  max rel diff")
    for r in rows:
        times = [r.get(f"{n}_ms", float("nan")) for n in names]
        diffs = [r[f"{n}_rel_diff"] for n in names if f"{n}_rel_diff" in r]
        best = min((t for t in times if t == t), default=float("nan"))
        print(f"{r['robots']:>5} {r['horizon']:>3} {r['layers_ms']:>9.3f}" + "".join(f" {t:>13.3f}" for t in times)
              + f"  {r['layers_ms'] / best:>8.2f}x      {max(diffs, default=0.0):.1e}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
