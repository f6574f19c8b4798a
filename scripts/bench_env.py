"""Benchmark: Go1Env control steps per second vs Newton's bare physics on the same model.

    python scripts/bench_env.py --num-envs 1024 4096 8192 --out bench_out
    python scripts/bench_env.py --terrain curriculum --num-envs 4096

For each N: our env (full step: actuator kernels + physics graph + state, rewards, resets,
observations) and Newton's bare physics on the same Go1 model and contact settings (Newton's own
PD drive, ``decimation`` substeps of ``SolverMuJoCo.step`` captured in one CUDA graph). With
``--actions random`` (default) the env gets N(0, 1) actions and the bare PD targets the same
``default + action_scale * clip(N(0, 1))`` joint angles, so both simulate the same kind of motion;
``--actions zero`` holds the default pose in both. ``--bare-targets hold`` keeps the bare robots
standing whatever the env does (the comparison the foundation issue quotes). Median of ``--repeats`` timed runs, each
``--steps`` control steps after a warm-up; CUDA events time the GPU. Writes a CSV and prints a
short table last.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from pathlib import Path

import numpy as np


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[1024, 4096, 8192])
    p.add_argument("--device", default="cuda")
    p.add_argument("--steps", type=int, default=200, help="control steps per timed run")
    p.add_argument("--warmup", type=int, default=30)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default="bench_out", help="folder for bench_env.csv")
    p.add_argument("--terrain", default="flat", help="flat, curriculum or an evaluation terrain (e.g. stairs_14)")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE", help="Go1EnvConfig override")
    p.add_argument("--actions", choices=["random", "zero"], default="random", help="env actions / bare PD targets")
    p.add_argument(
        "--bare-targets", choices=["same", "hold"], default="same", help="bare PD targets: as --actions, or hold"
    )
    return p.parse_args(argv)


def _timer(device: str):
    import torch

    if device.startswith("cuda"):
        start, stop = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)

        def run(fn, n):
            start.record()
            for _ in range(n):
                fn()
            stop.record()
            stop.synchronize()
            return start.elapsed_time(stop) / 1e3

        return run

    def run_cpu(fn, n):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        return time.perf_counter() - t

    return run_cpu


def bench_env(cfg, args) -> tuple[float, int, int]:
    """Our env: control steps/s, NaN resets and worlds whose contact/constraint pools overflowed."""
    import torch

    from pepc_warp.envs import Go1Env

    env = Go1Env(cfg)
    gen = torch.Generator(device=env.device).manual_seed(0)
    actions = torch.zeros(env.num_envs, 12, device=env.device)
    random = args.actions == "random"

    def step():
        if random:
            actions.normal_(generator=gen)
        env.step(actions)

    timer = _timer(env.device)
    timer(step, args.warmup)
    times = [timer(step, args.steps) for _ in range(args.repeats)]
    n_nan = env.nan_reset_count
    overflow = int((env.physics.mjw_data.overflow.numpy() != 0).sum())
    del step
    return cfg.num_envs * args.steps / statistics.median(times), n_nan, overflow


def bench_bare(cfg, args) -> tuple[float, dict]:
    """Newton alone: same robot, contacts and solver settings; Newton's PD drive; CUDA graph.

    Returns control steps/s and the state after the timed runs: robots whose base is below the
    terrain surface under it (fell through), non-finite states, the contacts per world, the
    worlds whose contact or constraint pools overflowed and the most constraint rows of a world.
    """
    import newton
    import warp as wp

    from pepc_warp.envs import build_robot
    from pepc_warp.envs.go1_env import add_ground, resolve_device
    from pepc_warp.envs.physics import Physics
    from pepc_warp.terrains import TerrainCurriculum

    device = resolve_device(cfg.device)
    robot = build_robot(cfg.robot_path)
    for i in range(6, robot.joint_dof_count):
        robot.joint_target_ke[i] = cfg.actuator.kp
        robot.joint_target_kd[i] = cfg.actuator.kd
        robot.joint_target_mode[i] = int(newton.JointTargetMode.POSITION)
        robot.joint_effort_limit[i] = cfg.actuator.torque_limits[(i - 6) % 12]
    scene = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(scene)
    scene.rigid_gap = cfg.sim.rigid_gap
    spacing = cfg.init.spacing if cfg.terrain is None else 0.0
    scene.replicate(robot, cfg.num_envs, spacing=(spacing, spacing, 0.0))
    grid = add_ground(scene, cfg)
    model = scene.finalize(device=device)
    if grid is not None:  # the env's spawn points: tile centres at the curriculum's start levels
        spawn = TerrainCurriculum(grid.tile_origins, cfg.num_envs, tile_size=grid.tile_size).spawn_origins()
        q = wp.to_torch(model.joint_q).view(cfg.num_envs, -1)
        q[:, 0:3] = spawn.to(q.device)
        q[:, 2] += cfg.init.base_height
    physics = Physics(model, cfg.sim, cfg.num_envs)
    s0, s1, control = model.state(), model.state(), model.control()
    control.joint_target_q.assign(model.joint_q)
    random = args.actions == "random" and args.bare_targets == "same"
    if random:  # the env's joint targets for N(0, 1) actions, drawn on Warp's stream each control step
        import torch

        targets = wp.to_torch(control.joint_target_q).view(cfg.num_envs, -1)[:, 7:]
        default = targets[0].clone()
        noise = torch.empty_like(targets)
        gen = torch.Generator(device=targets.device).manual_seed(0)

    def substeps():
        for _ in range(cfg.sim.decimation):
            physics.step(s0, s1, control, cfg.sim.dt)
            s0.assign(s1)

    graph = None
    substeps()
    if wp.get_device(device).is_cuda:
        with wp.ScopedCapture(device=device) as cap:
            substeps()
        graph = cap.graph

    def step():
        if random:
            noise.normal_(generator=gen).clamp_(-cfg.action_clip, cfg.action_clip)
            torch.add(default, noise, alpha=cfg.action_scale, out=targets)
        if graph is not None:
            wp.capture_launch(graph)
        else:
            substeps()

    if wp.get_device(device).is_cuda:  # time on the stream Warp launches on
        import torch

        torch.cuda.set_stream(wp.stream_to_torch(wp.get_stream(device)))
    timer = _timer(device)
    timer(step, args.warmup)
    times = [timer(step, args.steps) for _ in range(args.repeats)]
    rate = cfg.num_envs * args.steps / statistics.median(times)
    q = s0.joint_q.numpy().reshape(cfg.num_envs, -1)
    finite = np.isfinite(q).all(axis=1)
    ground = np.zeros(cfg.num_envs)
    if grid is not None:
        ground[finite] = grid.height_at(q[finite, 0:2])
    data = physics.mjw_data
    info = {
        "below_surface": int((finite & (q[:, 2] < ground)).sum()),
        "non_finite": int((~finite).sum()),
        "contacts_per_world": float(data.nacon.numpy()[0]) / cfg.num_envs,
        "contact_pool": int(data.contact.dist.shape[0]),
        # MuJoCo-Warp ORs a per-world flag whenever a pool overflowed (constraint rows beyond
        # njmax, contacts beyond nconmax, ...): those worlds lost contacts at some substep
        "overflow_worlds": int((data.overflow.numpy() != 0).sum()),
        "max_constraints": int(data.nefc.numpy().max()),
    }
    return rate, info


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from pepc_warp.config import apply_overrides
    from pepc_warp.envs import Go1EnvConfig
    from pepc_warp.warp_logging import quiet_warp

    quiet_warp()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    device_name = (
        torch.cuda.get_device_name() if args.device.startswith("cuda") and torch.cuda.is_available() else "cpu"
    )
    rows = []
    for n in args.num_envs:
        from pepc_warp.envs.go1_env import terrain_from_name

        cfg = Go1EnvConfig(num_envs=n, device=args.device, terrain=terrain_from_name(args.terrain))
        cfg = apply_overrides(cfg, args.env)
        bare, info = bench_bare(cfg, args)
        env_rate, n_nan, overflow = bench_env(cfg, args)
        rows.append(
            {
                "num_envs": n,
                "env_steps_per_s": env_rate,
                "bare_steps_per_s": bare,
                "ratio": env_rate / bare,
                "nan_resets": n_nan,
                "env_overflow_worlds": overflow,
                "bare_overflow_worlds": info["overflow_worlds"],
                "device": device_name,
                "terrain": args.terrain,
                "actions": args.actions,
                "bare_targets": args.bare_targets,
            }
        )
        print(
            f"N={n}: env {env_rate:,.0f} control steps/s, bare {bare:,.0f} ({env_rate / bare:.0%}); NaN resets "
            f"{n_nan}, worlds with pool overflows: env {overflow}, bare {info['overflow_worlds']}",
            flush=True,
        )
    with open(out / "bench_env.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(
        f"\nGo1Env vs bare Newton physics ({args.terrain}; actions {args.actions}, bare targets "
        f"{args.bare_targets}) on {device_name} (control steps/s, median of {args.repeats} x {args.steps})"
    )
    print(f"{'N':>6} {'env':>12} {'bare':>12} {'env/bare':>9}")
    for r in rows:
        print(f"{r['num_envs']:>6} {r['env_steps_per_s']:>12,.0f} {r['bare_steps_per_s']:>12,.0f} {r['ratio']:>9.0%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
