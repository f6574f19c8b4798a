"""Batched Unitree Go1 locomotion env on Newton (SolverMuJoCo / MuJoCo-Warp), an rsl-rl VecEnv."""

from __future__ import annotations

import math
from pathlib import Path

import newton
import numpy as np
import torch
import warp as wp
from tensordict import TensorDict

from pepc_warp.envs import observations as obs
from pepc_warp.envs import sim_snapshot
from pepc_warp.envs.actuators import JointLayout, _Buffers, make_actuator
from pepc_warp.envs.config import Go1EnvConfig
from pepc_warp.envs.observations import CRITIC_BASE_DIM, POLICY_OBS_DIM
from pepc_warp.envs.physics import Physics
from pepc_warp.envs.state_kernels import (
    launch_base_state,
    launch_contact_flags,
    launch_head_clearance,
    launch_swing_clearance,
)
from pepc_warp.envs.step_kernels import (
    NUM_TERMS,
    REWARD_TERMS,
    ObsParams,
    ResetParams,
    StepParams,
    observations_kernel,
    resample_commands_kernel,
    reset_kernel,
    rewards_kernel,
)
from pepc_warp.robots import go1
from pepc_warp.terrains import HeightScanner, TerrainCurriculum, TerrainGrid
from pepc_warp.terrains.height_scan import flat_grid_data


def resolve_device(device: str) -> str:
    """Check that ``device`` exists here; raise a clear error if not."""
    if device == "cpu":
        return device
    if device.startswith("cuda"):
        if not torch.cuda.is_available() or wp.get_cuda_device_count() == 0:
            raise RuntimeError(f"device {device!r} requested but no CUDA GPU is available here; use device='cpu'")
        index = int(device.split(":")[1]) if ":" in device else 0
        if index >= torch.cuda.device_count():
            raise RuntimeError(f"device {device!r} requested but only {torch.cuda.device_count()} CUDA GPU(s) exist")
        return f"cuda:{index}"
    raise ValueError(f"unknown device {device!r}; expected 'cpu', 'cuda' or 'cuda:N'")


def build_robot(robot_path: str) -> newton.ModelBuilder:
    """A builder holding one Go1 (floating base) from an MJCF or URDF file, in the default pose."""
    path = Path(robot_path)
    if not path.is_file():
        raise FileNotFoundError(f"robot model {path} does not exist")
    builder = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(builder)
    common = dict(floating=True, enable_self_collisions=False, collapse_fixed_joints=True)
    if path.suffix.lower() == ".xml":
        builder.add_mjcf(str(path), parse_visuals=False, parse_sites=False, **common)
    elif path.suffix.lower() == ".urdf":
        builder.add_urdf(str(path), **common)
    else:
        raise ValueError(f"robot model {path} must be an MJCF (.xml) or URDF (.urdf) file")
    names = [label.rsplit("/", 1)[-1] for label in builder.joint_label[1:]]
    if tuple(names) != go1.JOINT_NAMES:
        raise ValueError(f"robot model {path} must have the Go1 joints {go1.JOINT_NAMES} in that order, got {names}")
    builder.joint_q[2] = go1.BASE_SPAWN_HEIGHT
    builder.joint_q[7:] = [float(x) for x in go1.DEFAULT_JOINT_POS]
    return builder


def add_ground(scene: newton.ModelBuilder, cfg: Go1EnvConfig) -> TerrainGrid | None:
    """Add a flat plane, or the configured terrain grid as heightfields shared by all worlds
    (one, or ``sim.terrain_chunks`` squared)."""
    import dataclasses

    if cfg.terrain is None:
        scene.add_ground_plane(cfg=newton.ModelBuilder.ShapeConfig(mu=cfg.sim.ground_friction))
        return None
    grid = TerrainGrid.from_config(cfg.terrain)
    shape_cfg = dataclasses.replace(scene.default_shape_cfg, gap=0.0, mu=cfg.sim.ground_friction)
    grid.add_to_builder(scene, shape_cfg, chunks=cfg.sim.terrain_chunks, base=cfg.sim.terrain_base)
    return grid


def terrain_from_name(name: str):
    """``"flat"`` (None), ``"curriculum"`` (the full legged_gym grid) or an evaluation terrain name."""
    from pepc_warp.terrains import EVAL_TERRAINS, TerrainGridConfig, eval_grid_config

    if name == "flat":
        return None
    if name == "curriculum":
        return TerrainGridConfig()
    if name in EVAL_TERRAINS:
        return eval_grid_config(name, num_rows=4, num_cols=4)
    raise ValueError(f"unknown terrain {name!r}; expected 'flat', 'curriculum' or one of {sorted(EVAL_TERRAINS)}")


SEED_STREAMS = ("commands", "reset", "observations")
"""The env's in-kernel random streams: command resampling, resets, observation noise."""
STEPS_PER_RESET_EPOCH = 1 << 24
"""Steps of seeds that each call of ``Go1Env.reset`` moves the streams on by (more than a run takes)."""


class Go1Env:
    """N Go1s in separate Newton worlds on one device, stepping at 50 Hz.

    Observation groups (a ``TensorDict`` of 2-D tensors): ``policy`` (45, noisy proprioception),
    ``critic`` (privileged: noise-free policy terms, base linear velocity, friction, added mass,
    push velocity, foot contacts, motor strengths), ``state`` (ground-truth z = [q, qdot], 36) and
    ``history`` (the last ``history_length`` policy observations, oldest first, flattened).

    ``step`` returns ``(obs, rewards (N,), dones (N,), extras)``; done envs are reset inside it.
    ``extras`` holds ``time_outs``, ``episode`` (per-term mean episode rewards, on resets),
    ``torques`` (u (N, 12), mean applied torque over the control step), ``terminal_state`` (z at
    the end of the step, before resets), ``valid_next_state`` (False where that state was not
    finite or moved faster than ``sim.max_state_speed``), ``termination_cause`` (int32 (N,): the bits
    of :data:`~pepc_warp.envs.step_kernels.TERMINATION_CAUSES` whose rules ended the episode, 0 for a
    time-out or a running episode) and ``nan_resets`` (envs reset because their state was not valid).
    """

    def __init__(self, cfg: Go1EnvConfig):
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        self.num_envs = cfg.num_envs
        self.num_actions = go1.NU
        self.dt = cfg.sim.dt * cfg.sim.decimation
        self.max_episode_length = int(math.ceil(cfg.sim.episode_length_s / self.dt))
        self._gen = torch.Generator(device=self.device).manual_seed(cfg.seed)
        self.common_step_counter = 0
        self._full_resets = 0  # calls of reset(): each starts fresh in-kernel streams

        if self.device.startswith("cuda"):
            # torch and Warp share one stream, so torch writes (actions, resets) are ordered with the
            # captured physics graph without extra synchronization
            torch.cuda.set_device(self.device)
            torch.cuda.set_stream(wp.stream_to_torch(wp.get_stream(self.device)))
        self._build_sim()
        self._allocate_buffers()
        self._randomize_model()
        self._capture()
        self.reset()

    # ------------------------------------------------------------------ construction
    def _build_sim(self) -> None:
        cfg, n = self.cfg, self.num_envs
        robot = build_robot(cfg.robot_path)
        scene = newton.ModelBuilder()
        newton.solvers.SolverMuJoCo.register_custom_attributes(scene)
        scene.rigid_gap = cfg.sim.rigid_gap
        side = int(math.ceil(math.sqrt(n)))
        # on a terrain the robots are placed at absolute spawn points, so the worlds share one frame
        spacing = 0.0 if cfg.terrain is not None else cfg.init.spacing
        scene.replicate(robot, n, spacing=(spacing, spacing, 0.0))
        self.terrain = self._add_terrain(scene)
        with wp.ScopedDevice(self.device):
            self.model = scene.finalize(device=self.device)
        self.physics = Physics(self.model, cfg.sim, n)
        self.solver = self.physics.solver
        self.state_0 = self.model.state()
        self.state_1 = self.model.state()
        self.control = self.model.control()
        self.layout = JointLayout()
        self.layout.coords_per_world = self.model.joint_coord_count // n
        self.layout.dofs_per_world = self.model.joint_dof_count // n
        self.layout.q_offset = 7
        self.layout.qd_offset = 6
        self.bodies_per_world = self.model.body_count // n
        trunk_com = self.model.body_com.numpy()[0]
        self.trunk_com = wp.vec3(*[float(x) for x in trunk_com])
        self.curriculum = None
        self.scanner = None
        if self.terrain is None:
            # env origins on a grid (flat ground; each world has its own frame offset by replicate)
            ij = torch.arange(n, device=self.device)
            self.env_origins = torch.zeros(n, 3, device=self.device)
            self.env_origins[:, 0] = (ij // side).float() * cfg.init.spacing
            self.env_origins[:, 1] = (ij % side).float() * cfg.init.spacing
        else:
            init_level = None if cfg.terrain_max_init_level < 0 else cfg.terrain_max_init_level
            self.curriculum = TerrainCurriculum(
                self.terrain.tile_origins,
                n,
                tile_size=self.terrain.tile_size,
                max_init_level=init_level,
                device=self.device,
                seed=cfg.seed,
            )
            self.scanner = HeightScanner(self.terrain, device=self.device)
            self.env_origins = self.curriculum.spawn_origins().clone()
        self._map_contact_geoms()

    def _add_terrain(self, scene: newton.ModelBuilder) -> TerrainGrid | None:
        return add_ground(scene, self.cfg)

    def _map_contact_geoms(self) -> None:
        """Per MuJoCo geom: the robot link it belongs to (-1: ground) and its foot index (-1: none)."""
        m = self.solver.mjw_model
        geom_body = m.geom_bodyid.numpy()
        body_to_newton = self.solver.mjc_body_to_newton.numpy()[0]
        geom_to_shape = self.solver.mjc_geom_to_newton_shape.numpy()[0]
        labels = self.model.shape_label
        body_labels = [b.rsplit("/", 1)[-1] for b in self.model.body_label[: self.bodies_per_world]]
        geom_link = np.full(len(geom_body), -1, dtype=np.int32)
        geom_foot = np.full(len(geom_body), -1, dtype=np.int32)
        geom_head = np.zeros(len(geom_body), dtype=np.int32)
        for g, b in enumerate(geom_body):
            if b > 0 and body_to_newton[b] >= 0:
                geom_link[g] = int(body_to_newton[b]) % self.bodies_per_world
            s = int(geom_to_shape[g])
            if s >= 0:
                name = labels[s].rsplit("/", 1)[-1]
                if name in go1.FOOT_SHAPES:  # feet sit on the calf bodies but are not calf collisions
                    geom_foot[g] = go1.FOOT_SHAPES.index(name)
                    geom_link[g] = -1
                elif name in go1.HEAD_SHAPES:  # flagged apart from the trunk body (termination.head_contact)
                    geom_head[g] = 1
                    geom_link[g] = -1
        if sorted(geom_foot[geom_foot >= 0].tolist()) != [0, 1, 2, 3]:
            raise ValueError(f"robot model must have foot collision shapes named {go1.FOOT_SHAPES}")
        if not self.cfg.termination.head_contact and not geom_head.any():
            raise ValueError(f"termination.head_contact=False needs head collision shapes named {go1.HEAD_SHAPES}")
        self.geom_link = wp.array(geom_link, dtype=int, device=self.device)
        self.geom_foot = wp.array(geom_foot, dtype=int, device=self.device)
        self.geom_head = wp.array(geom_head, dtype=int, device=self.device)
        self.link_names = tuple(body_labels)
        self.penalized_links = torch.tensor(
            [body_labels.index(b) for b in go1.PENALIZED_CONTACT_BODIES], device=self.device
        )
        self.trunk_link = body_labels.index(go1.TRUNK_BODY)

    def _allocate_buffers(self) -> None:
        n, dev = self.num_envs, self.device
        nl = self.bodies_per_world
        self.joint_q = wp.to_torch(self.state_0.joint_q).view(n, -1)
        self.joint_qd = wp.to_torch(self.state_0.joint_qd).view(n, -1)

        def warp_zeros(shape, dtype=float):
            a = wp.zeros(shape, dtype=dtype, device=dev)
            return a, wp.to_torch(a)

        self._targets_wp, self.joint_targets = warp_zeros((n, 12))
        self._strength_wp, self.motor_strength = warp_zeros((n, 12))
        self._torque_wp, self.torques = warp_zeros((n, 12))
        self._yaw_wp, self._yaw = warp_zeros(n)
        self._z_wp, self.z = warp_zeros((n, 36))
        self._lin_wp, self.base_lin_vel_b = warp_zeros((n, 3))
        self._ang_wp, self.base_ang_vel_b = warp_zeros((n, 3))
        self._grav_wp, self.projected_gravity = warp_zeros((n, 3))
        self._finite_wp, self._finite = warp_zeros(n, wp.int32)
        self._link_contact_wp, self.link_contact = warp_zeros((n, nl), wp.int32)
        self._foot_contact_wp, self.foot_contact = warp_zeros((n, 4), wp.int32)
        self._head_contact_wp, self.head_contact = warp_zeros(n, wp.int32)
        self._reset_mask_wp, self._reset_mask = warp_zeros(n + 1, wp.bool)
        self.motor_strength.fill_(1.0)
        self.actuator = make_actuator(self.cfg.actuator, self.layout, n, self.cfg.sim.decimation, dev)
        self._act_buf = _Buffers(
            self.state_0.joint_q,
            self.state_0.joint_qd,
            self._targets_wp,
            self._strength_wp,
            self.control.joint_f,
            self._torque_wp,
        )

        self.default_joint_pos = torch.tensor(go1.DEFAULT_JOINT_POS, device=dev)
        lower = torch.tensor(go1.JOINT_LOWER, device=dev)
        upper = torch.tensor(go1.JOINT_UPPER, device=dev)
        mid, half = (lower + upper) / 2, (upper - lower) / 2
        soft = self.cfg.rewards.soft_dof_pos_limit
        self.joint_lower, self.joint_upper = lower, upper
        self.soft_lower, self.soft_upper = mid - soft * half, mid + soft * half

        self._actions_wp, self.actions = warp_zeros((n, 12))
        self._last_actions_wp, self.last_actions = warp_zeros((n, 12))
        self._last_joint_vel_wp, self.last_joint_vel = warp_zeros((n, 12))
        self._commands_wp, self.commands = warp_zeros((n, 3))
        self._air_time_wp, self.feet_air_time_buf = warp_zeros((n, 4))
        self._last_contact_wp, self.last_foot_contact = warp_zeros((n, 4), wp.int32)
        self._episode_length_wp, self._episode_length = warp_zeros(n, wp.int64)
        self._friction_wp, self.friction = warp_zeros(n)
        self._added_mass_wp, self.added_mass = warp_zeros(n)
        self._push_vel_wp, self.push_vel = warp_zeros((n, 2))
        self._ground_wp, self._ground = warp_zeros(n)
        self._head_clearance_wp, self.head_clearance = warp_zeros(n)  # updated while rewards.head_clearance is on
        self._head_points = wp.array(go1.HEAD_CLEARANCE_POINTS, dtype=wp.vec3, device=dev)
        self._swing_clearance_wp, self.swing_clearance = warp_zeros(n)  # updated while rewards.swing_clearance is on
        self._grid_data = self.scanner.grid_data if self.scanner is not None else flat_grid_data(dev)
        self._episode_sums_wp, self.episode_sums = warp_zeros((n, NUM_TERMS))
        self._terms_wp, self.reward_term_values = warp_zeros((n, NUM_TERMS))
        self._reward_wp, self._reward = warp_zeros(n)
        self._terminated_wp, self._terminated = warp_zeros(n, wp.bool)
        self._time_out_wp, self._time_outs = warp_zeros(n, wp.bool)
        self._cause_wp, self.termination_cause = warp_zeros(n, wp.int32)
        self.friction.fill_(1.0)
        hist = self.cfg.history_length
        self._history_wp, self.obs_history = warp_zeros((n, hist, POLICY_OBS_DIM))
        self._policy_wp, self._policy_obs = warp_zeros((n, POLICY_OBS_DIM))
        scan_dim = 0 if self.terrain is None else self.scanner.num_points
        self._critic_wp, self._critic_obs = warp_zeros((n, CRITIC_BASE_DIM + scan_dim))
        self.reward_terms = tuple(k for k in REWARD_TERMS if getattr(self.cfg.rewards, k) != 0.0)
        self._term_index = {k: REWARD_TERMS.index(k) for k in self.reward_terms}

        r, tc, c = self.cfg.rewards, self.cfg.termination, self.cfg.commands
        self._resample_steps = max(1, int(round(c.resampling_time_s / self.dt)))
        sp = StepParams()
        sp.dt = self.dt
        sp.tracking_sigma = r.tracking_sigma
        sp.air_time_target = r.feet_air_time_target
        sp.only_positive = int(r.only_positive)
        sp.max_episode_length = self.max_episode_length
        sp.resample_steps = self._resample_steps
        sp.cmd_low = wp.vec3(c.lin_vel_x[0], c.lin_vel_y[0], c.ang_vel_yaw[0])
        sp.cmd_high = wp.vec3(c.lin_vel_x[1], c.lin_vel_y[1], c.ang_vel_yaw[1])
        sp.cmd_min_norm = c.min_norm
        sp.trunk_contact = int(tc.trunk_contact)
        sp.head_contact = int(tc.head_contact)
        sp.trunk_link = self.trunk_link
        sp.max_tilt_cos = tc.max_tilt_cos
        sp.min_base_height = tc.min_base_height
        sp.base_height_target = r.base_height_target
        sp.clearance_target = r.clearance_height_target
        sp.head_clearance_target = r.head_clearance_target
        sp.scales = wp.array([getattr(r, k) * self.dt for k in REWARD_TERMS], dtype=float, device=dev)
        sp.soft_lower = wp.from_torch(self.soft_lower.contiguous())
        sp.soft_upper = wp.from_torch(self.soft_upper.contiguous())
        penalized = torch.zeros(nl, dtype=torch.int32, device=dev)
        penalized[self.penalized_links] = 1
        sp.penalized_links = wp.from_torch(penalized)
        self._step_params = sp
        self._penalized_mask = penalized  # kept alive: sp.penalized_links aliases its memory

        ns, sc = self.cfg.noise, self.cfg.obs_scales
        noise = torch.zeros(POLICY_OBS_DIM, device=dev)
        if ns.enabled:
            noise[obs.OBS_ANG_VEL] = ns.ang_vel * sc.ang_vel
            noise[obs.OBS_GRAVITY] = ns.gravity
            noise[obs.OBS_JOINT_POS] = ns.joint_pos * sc.joint_pos
            noise[obs.OBS_JOINT_VEL] = ns.joint_vel * sc.joint_vel
            noise *= ns.level
        self.noise_vec = noise
        op = ObsParams()
        op.ang_vel, op.joint_pos, op.joint_vel, op.lin_vel, op.clip = (
            sc.ang_vel,
            sc.joint_pos,
            sc.joint_vel,
            sc.lin_vel,
            sc.clip,
        )
        op.noise = wp.from_torch(noise)
        op.command_scale = wp.vec3(*obs.command_scale(sc))
        op.default_joint_pos = wp.from_torch(self.default_joint_pos)
        self._obs_params = op
        init = self.cfg.init
        rp = ResetParams()
        rp.coords_per_world = self.layout.coords_per_world
        rp.dofs_per_world = self.layout.dofs_per_world
        rp.base_height = init.base_height
        rp.jitter = self.cfg.spawn_jitter if self.terrain is not None else 0.0
        rp.joint_scale_low, rp.joint_scale_high = init.joint_pos_scale
        rp.base_vel = init.base_vel
        rp.default_joint_pos = op.default_joint_pos
        rp.joint_lower = wp.from_torch(self.joint_lower)
        rp.joint_upper = wp.from_torch(self.joint_upper)
        self._reset_params = rp
        self._done_wp, self._done = warp_zeros(n, wp.bool)
        dr = self.cfg.domain_rand
        self._push_steps = int(round(dr.push_interval_s / self.dt)) if dr.enabled and dr.push_interval_s > 0 else 0
        self._nan_resets = torch.zeros((), dtype=torch.long, device=dev)

    def _uniform(self, shape, low, high) -> torch.Tensor:
        return low + (high - low) * torch.rand(shape, generator=self._gen, device=self.device)

    def _randomize_model(self) -> None:
        """Per-env friction, added trunk mass and motor strength (once, at start-up, as legged_gym)."""
        dr, n = self.cfg.domain_rand, self.num_envs
        if not dr.enabled:
            return
        self.friction[:] = self._uniform(n, *dr.friction)
        self.added_mass[:] = self._uniform(n, *dr.added_mass)
        self.motor_strength[:] = self._uniform((n, 12), *dr.motor_strength)
        shape_world = wp.to_torch(self.model.shape_world).long()
        mu = wp.to_torch(self.model.shape_material_mu)
        robot = shape_world >= 0
        mu[robot] = self.friction[shape_world[robot]]
        mass = wp.to_torch(self.model.body_mass).view(n, -1)
        inv_mass = wp.to_torch(self.model.body_inv_mass).view(n, -1)
        mass[:, 0] += self.added_mass
        inv_mass[:, 0] = 1.0 / mass[:, 0]
        self.solver.notify_model_changed(
            newton.ModelFlags.SHAPE_PROPERTIES | newton.ModelFlags.BODY_INERTIAL_PROPERTIES
        )

    def _capture(self) -> None:
        self._graph = None
        if self.cfg.sim.use_cuda_graph and wp.get_device(self.device).is_cuda:
            self._simulate()  # warm-up: compiles kernels and allocates solver scratch outside the capture
            with wp.ScopedCapture(device=self.device) as capture:
                self._simulate()
            self._graph = capture.graph

    # ------------------------------------------------------------------ physics
    def _simulate(self) -> None:
        """``decimation`` substeps of actuator + MuJoCo-Warp; contact flags OR-ed over the substeps."""
        self._torque_wp.zero_()
        self._link_contact_wp.zero_()
        self._foot_contact_wp.zero_()
        self._head_contact_wp.zero_()
        for _ in range(self.cfg.sim.decimation):
            self.actuator.compute(self._act_buf)
            self.physics.step(self.state_0, self.state_1, self.control, self.cfg.sim.dt)
            self.state_0.assign(self.state_1)
            launch_contact_flags(
                self.solver.mjw_data,
                self.geom_link,
                self.geom_foot,
                self.cfg.contact_distance,
                self._link_contact_wp,
                self._foot_contact_wp,
                self.device,
                geom_head=self.geom_head,
                head_contact=self._head_contact_wp,
            )

    def _update_base_state(self) -> None:
        launch_base_state(
            self.layout,
            self.state_0.joint_q,
            self.state_0.joint_qd,
            self.trunk_com,
            self.cfg.sim.max_state_speed,
            self._yaw_wp,
            self._z_wp,
            self._lin_wp,
            self._ang_wp,
            self._grav_wp,
            self._finite_wp,
            self.device,
        )

    # ------------------------------------------------------------------ rsl-rl VecEnv API
    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self._episode_length

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self._episode_length.copy_(value)

    @property
    def nan_reset_count(self) -> int:
        """Envs reset so far because their simulated state was not finite or had exploded
        (``sim.max_state_speed``)."""
        return int(self._nan_resets)

    def state_dict(self, sim: bool = False) -> dict:
        """Persistent env state stored in training checkpoints; ``sim`` adds the whole simulation
        state (:mod:`pepc_warp.envs.sim_snapshot`), so that a resumed run continues its episodes."""
        state = {"common_step_counter": self.common_step_counter, "full_resets": self._full_resets}
        if self.curriculum is not None:
            state["terrain_curriculum"] = self.curriculum.state_dict()
        if sim:
            state["sim"] = sim_snapshot.capture(self)
        return state

    def load_state_dict(self, state: dict) -> None:
        self.common_step_counter = int(state.get("common_step_counter", 0))
        self._full_resets = int(state.get("full_resets", self._full_resets))
        if self.curriculum is not None and "terrain_curriculum" in state:
            self.curriculum.load_state_dict(state["terrain_curriculum"])
            self.env_origins[:] = self.curriculum.spawn_origins()
        if "sim" in state:
            sim_snapshot.restore(self, state["sim"])

    def get_observations(self) -> TensorDict:
        return self._obs

    def reset(self) -> TensorDict:
        """Reset every env; returns the observations."""
        all_ids = torch.arange(self.num_envs, device=self.device)
        self._full_resets += 1
        self._reset_envs(all_ids)
        self._update_base_state()
        self._obs = self._compute_observations()  # fresh episodes fill their history
        return self._obs

    def _validate_actions(self, actions) -> torch.Tensor:
        if not isinstance(actions, torch.Tensor):
            raise TypeError(f"actions must be a torch.Tensor, got {type(actions).__name__}")
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, {self.num_actions}), got {tuple(actions.shape)}"
            )
        if not actions.is_floating_point():
            raise TypeError(f"actions must be a floating-point tensor, got {actions.dtype}")
        if actions.device != torch.device(self.device):
            raise ValueError(f"actions are on {actions.device}, the env runs on {self.device}")
        bad = ~torch.isfinite(actions).all(dim=1)
        if bool(bad.any()):
            ids = torch.nonzero(bad).flatten()[:8].tolist()
            raise ValueError(f"actions contain NaN or Inf in {int(bad.sum())} env(s), e.g. envs {ids}")
        return actions

    def step(self, actions: torch.Tensor):
        actions = self._validate_actions(actions)
        clip = self.cfg.action_clip
        self.actions[:] = actions.clamp(-clip, clip)
        self.joint_targets[:] = self.default_joint_pos + self.cfg.action_scale * self.actions
        if self._graph is not None:
            wp.capture_launch(self._graph)
        else:
            self._simulate()
        return self._post_physics()

    def _stream_seed(self, stream: str) -> int:
        """The seed of in-kernel random stream ``stream`` (:data:`SEED_STREAMS`) at this control step: a
        function of the run's seed, the calls of :meth:`reset`, the step and the stream alone. A robot's
        reset inside a step leaves the commands and noise of every later step as they were, so two
        policies run at one seed meet the same commands (paired evaluations)."""
        step = self._full_resets * STEPS_PER_RESET_EPOCH + self.common_step_counter
        k = step * len(SEED_STREAMS) + SEED_STREAMS.index(stream) + 1
        return (self.cfg.seed * 1_000_003 + k) % (2**31 - 1)

    def _launch(self, kernel, inputs, outputs):
        wp.launch(kernel, dim=self.num_envs, inputs=inputs, outputs=outputs, device=self.device)

    def _post_physics(self):
        self.common_step_counter += 1
        self._update_base_state()
        self._update_ground_height()
        if "head_clearance" in self.reward_terms:  # only its reward term reads it
            launch_head_clearance(
                self.layout,
                self.state_0.joint_q,
                self._grid_data,
                self._head_points,
                self._head_clearance_wp,
                self.device,
            )
        if "swing_clearance" in self.reward_terms:
            launch_swing_clearance(
                self._z_wp,
                self._ang_wp,
                self._grid_data,
                self.cfg.rewards.swing_clearance_target,
                self._swing_clearance_wp,
                self.device,
            )
        self._launch(
            resample_commands_kernel,
            [self._step_params, self._stream_seed("commands"), self._episode_length_wp, 0],
            [self._commands_wp],
        )
        self._maybe_push()
        self._launch(
            rewards_kernel,
            [
                self._step_params,
                self._z_wp,
                self._lin_wp,
                self._ang_wp,
                self._grav_wp,
                self._finite_wp,
                self._ground_wp,
                self._head_clearance_wp,
                self._swing_clearance_wp,
                self._commands_wp,
                self._actions_wp,
                self._torque_wp,
                self._link_contact_wp,
                self._foot_contact_wp,
                self._head_contact_wp,
            ],
            [
                self._episode_length_wp,
                self._last_actions_wp,
                self._last_joint_vel_wp,
                self._air_time_wp,
                self._last_contact_wp,
                self._episode_sums_wp,
                self._terms_wp,
                self._reward_wp,
                self._terminated_wp,
                self._time_out_wp,
                self._cause_wp,
            ],
        )
        rew = self._reward.clone()
        time_outs = self._time_outs.clone()
        dones = self._terminated | time_outs
        extras = {
            "time_outs": time_outs,
            "torques": self.torques.clone(),
            "terminal_state": torch.nan_to_num(self.z, nan=0.0, posinf=0.0, neginf=0.0),
            "valid_next_state": self._finite != 0,
            "termination_cause": self.termination_cause.clone(),
        }
        n_nan = (self._finite == 0).sum()
        self._nan_resets += n_nan
        extras["nan_resets"] = n_nan
        self._done.copy_(dones)
        n_done = int(dones.sum())  # host sync: episode statistics are reported only on reset steps
        if n_done > 0:
            extras["episode"] = self._episode_stats(dones, n_done)
            if self.curriculum is not None:
                self._update_curriculum(torch.nonzero(dones).flatten(), time_outs)
                extras["episode"]["terrain_level"] = self.curriculum.levels.float().mean()
            self._reset_masked()
            self._update_base_state()
        self._obs = self._compute_observations()
        return self._obs, rew, dones, extras

    def _update_ground_height(self) -> None:
        if self.scanner is not None:
            self.scanner.terrain_height(self.z[:, obs.Z_BASE_XY], out=self._ground)

    def _ground_height(self) -> torch.Tensor:
        """Terrain height under each base [m]."""
        self._update_ground_height()
        return self._ground

    # ------------------------------------------------------------------ rewards, commands, resets
    def _episode_stats(self, done: torch.Tensor, n_done: int) -> dict[str, torch.Tensor]:
        """Per-term episode rewards of the envs being reset, per second of episode (legged_gym)."""
        w = done.float()
        means = (w @ self.episode_sums) / (n_done * self.cfg.sim.episode_length_s)
        stats = {f"rew_{name}": means[i] for name, i in self._term_index.items()}
        stats["episode_length_s"] = (w @ self._episode_length.float()) * (self.dt / n_done)
        return stats

    def _maybe_push(self) -> None:
        if self._push_steps and self.common_step_counter % self._push_steps == 0:
            v = self.cfg.domain_rand.max_push_vel
            self.push_vel[:] = self._uniform((self.num_envs, 2), -v, v)
            self.joint_qd[:, 0:2] = self.push_vel

    def _update_curriculum(self, ids: torch.Tensor, time_outs: torch.Tensor) -> None:
        """Promote / demote the robots being reset and move their origins to their new tiles."""
        walked = torch.norm(self.z[ids, obs.Z_BASE_XY] - self.env_origins[ids, 0:2], dim=1)
        commanded = torch.norm(self.commands[ids, :2], dim=1) * self.cfg.sim.episode_length_s
        self.curriculum.update(ids, walked, commanded, time_outs[ids])
        self.env_origins[ids] = self.curriculum.spawn_origins(ids)

    def _reset_envs(self, ids: torch.Tensor) -> None:
        """Reset the envs ``ids`` (see :meth:`_reset_masked`)."""
        self._done.zero_()
        self._done[ids] = True
        self._reset_masked()

    def _reset_masked(self) -> None:
        """Reset every env flagged in ``self._done`` with one Warp launch (no host sync), then clear
        MuJoCo's warm start and applied forces in those worlds (they may hold NaN)."""
        self._launch(
            reset_kernel,
            [
                self._reset_params,
                self._step_params,
                self._stream_seed("reset"),
                self._done_wp,
                wp.from_torch(self.env_origins),
            ],
            [
                self.state_0.joint_q,
                self.state_0.joint_qd,
                self._yaw_wp,
                self._reset_mask_wp,
                self._commands_wp,
                self._actions_wp,
                self._last_actions_wp,
                self._last_joint_vel_wp,
                self._air_time_wp,
                self._last_contact_wp,
                self._push_vel_wp,
                self._episode_length_wp,
                self._episode_sums_wp,
            ],
        )
        self.solver.reset(self.state_0, world_mask=self._reset_mask_wp, flags=newton.StateFlags.NONE)
        self.actuator.reset_masked(self._done)

    # ------------------------------------------------------------------ observations
    def _policy_obs_clean(self) -> torch.Tensor:
        """The noise-free policy observation (the critic's first POLICY_OBS_DIM columns)."""
        return self._critic_obs[:, :POLICY_OBS_DIM]

    def _height_scan(self) -> torch.Tensor:
        """legged_gym's privileged height scan, written into the critic's last columns."""
        scan = self._critic_obs[:, CRITIC_BASE_DIM:]
        self.scanner(self.z[:, obs.Z_BASE_POS], base_yaw=self.z[:, obs.Z_BASE_YAW], out=scan)
        scan.sub_(self.cfg.height_scan_offset).clamp_(-1.0, 1.0).mul_(self.cfg.height_scan_scale)
        return scan

    def _compute_observations(self) -> TensorDict:
        self._launch(
            observations_kernel,
            [
                self._obs_params,
                self._stream_seed("observations"),
                self._z_wp,
                self._lin_wp,
                self._ang_wp,
                self._grav_wp,
                self._commands_wp,
                self._actions_wp,
                self._friction_wp,
                self._added_mass_wp,
                self._push_vel_wp,
                self._foot_contact_wp,
                self._strength_wp,
                self._episode_length_wp,
            ],
            [self._history_wp, self._policy_wp, self._critic_wp],
        )
        if self.scanner is not None:
            self._height_scan()
        return TensorDict(
            {
                "policy": self._policy_obs.clone(),
                "critic": self._critic_obs.clone(),
                "state": self.z.clone(),
                "history": self.obs_history.flatten(1).clone(),
            },
            batch_size=[self.num_envs],
            device=self.device,
        )
