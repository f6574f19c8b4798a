"""Newton's physics alone on the env's Go1 model and contact settings: the throughput that
``scripts/bench_env.py`` and ``scripts/bench_terrain.py`` measure the env and the terrain settings by."""

from __future__ import annotations

import statistics
import time

import newton
import numpy as np
import torch
import warp as wp

from pepc_warp.envs.config import Go1EnvConfig
from pepc_warp.envs.go1_env import add_ground, build_robot, resolve_device
from pepc_warp.envs.physics import Physics
from pepc_warp.terrains import TerrainCurriculum


def step_timer(device: str):
    """``run(fn, n)``: seconds for ``n`` calls of ``fn``, by CUDA events on PyTorch's current stream on
    CUDA, else the wall clock."""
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


def bare_physics_rate(
    cfg: Go1EnvConfig, *, random_targets: bool, steps: int, warmup: int, repeats: int
) -> tuple[float, dict]:
    """Control steps/s of Newton alone on ``cfg``'s robot, contacts and solver settings (Newton's PD
    drive, the substeps in one CUDA graph; median of ``repeats`` runs of ``steps`` after ``warmup``),
    holding the default pose or, with ``random_targets``, tracking the env's targets for N(0, 1)
    actions.

    Also returns the state after the timed runs: robots whose base is below the terrain surface
    under it (fell through), non-finite states, the contacts per world, the worlds whose contact or
    constraint pools overflowed and the most constraint rows of a world.
    """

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
    if random_targets:  # the env's joint targets for N(0, 1) actions, drawn on Warp's stream each control step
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
        if random_targets:
            noise.normal_(generator=gen).clamp_(-cfg.action_clip, cfg.action_clip)
            torch.add(default, noise, alpha=cfg.action_scale, out=targets)
        if graph is not None:
            wp.capture_launch(graph)
        else:
            substeps()

    if wp.get_device(device).is_cuda:  # time on the stream Warp launches on
        torch.cuda.set_stream(wp.stream_to_torch(wp.get_stream(device)))
    timer = step_timer(device)
    timer(step, warmup)
    times = [timer(step, steps) for _ in range(repeats)]
    rate = cfg.num_envs * steps / statistics.median(times)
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
