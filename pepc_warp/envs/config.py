"""Configuration of :class:`~pepc_warp.envs.Go1Env` (frozen dataclasses, documented fields).

Build variants with :func:`dataclasses.replace` or :func:`pepc_warp.config.apply_overrides`;
nothing here is mutated after construction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pepc_warp.robots import go1
from pepc_warp.terrains import TerrainGridConfig

COLLISION_PIPELINES = ("mujoco", "newton")
"""Values of :attr:`SimConfig.collision_pipeline`."""
NEWTON_BROAD_PHASES = ("explicit", "nxn", "sap")
"""Values of :attr:`SimConfig.newton_broad_phase`."""


@dataclass(frozen=True)
class SimConfig:
    """Physics settings (Newton ``SolverMuJoCo`` / MuJoCo-Warp)."""

    dt: float = 0.005
    """Physics step [s]."""
    decimation: int = 4
    """Physics steps per control step (0.02 s, 50 Hz policy)."""
    episode_length_s: float = 20.0
    """Episode length [s]; episodes end earlier on termination."""
    rigid_gap: float = 0.01
    """Newton's contact gap [m]. The default 0.1 makes ~80 candidate contacts per Go1 and overflows
    the contact buffers (robots fall through the floor); 0.01 gives ~16 per robot on flat ground."""
    contacts_per_world: int = 48
    """``nconmax``: contacts per world (Newton sizes MuJoCo-Warp's pool ``num_envs`` times this)."""
    constraints_per_world: int = 208
    """``njmax`` per world: constraint rows, 4 per pyramidal contact (``4 * contacts_per_world``)
    plus 16 for joint limits. Fewer rows than that drops contacts on rough terrain (MuJoCo-Warp's
    "nefc overflow")."""
    solver_iterations: int = 10
    """MuJoCo Newton-solver iterations per step (MuJoCo's default 100 is far more than a legged
    robot on ground needs; mjlab uses 10)."""
    ls_iterations: int = 20
    """Line-search iterations per solver iteration."""
    solver_tolerance: float = 1.0e-8
    """Newton-solver tolerance (MuJoCo's default): a world stops iterating once its cost improves
    by less than this; the step ends when every world has stopped or hit ``solver_iterations``."""
    ls_tolerance: float = 0.01
    """Line-search tolerance (MuJoCo's default)."""
    max_state_speed: float = 100.0
    """A state with any velocity coordinate beyond this [m/s, rad/s] has exploded (the Go1's
    joints reach about 30 rad/s, its base a few m/s): its env is reset like a non-finite one and
    the transition stays out of the dynamics losses."""
    use_cuda_graph: bool = True
    """Capture the ``decimation`` physics substeps (actuator + solver) in one CUDA graph on GPU."""
    ground_friction: float = 0.05
    """Friction of the ground plane. MuJoCo combines friction by the maximum of the two geoms, so
    the ground carries a value below the randomization range and the robot's coefficient decides
    (MuJoCo warns that exactly 0 may give NaN)."""
    collision_pipeline: str = "mujoco"
    """Who finds contacts: ``"mujoco"`` (MuJoCo-Warp's collision detection inside the solver step)
    or ``"newton"`` (Newton's :class:`newton.CollisionPipeline` each substep, its contacts handed to
    the solver)."""
    newton_broad_phase: str = "explicit"
    """Broad phase of Newton's pipeline: ``"explicit"`` (precomputed shape pairs), ``"nxn"`` or
    ``"sap"``; unused with MuJoCo's collision detection."""
    terrain_chunks: int = 1
    """Split the terrain heightfield into ``terrain_chunks`` x ``terrain_chunks`` heightfield
    shapes (sharing their edge rows) instead of one; a collision-cost knob, same surface."""
    terrain_base: float = 1.0
    """Depth [m] of the solid under the terrain's lowest point (MuJoCo's heightfield ``size[3]``).
    MuJoCo collides each cell as a prism down to this base; Newton's default of 1e-4 leaves the
    prisms at the lowest cells 0.1 mm thick, and there (the floors of the evaluation pits) the
    Go1's feet lose their footing."""

    def __post_init__(self):
        if self.collision_pipeline not in COLLISION_PIPELINES:
            raise ValueError(
                f"sim.collision_pipeline must be one of {COLLISION_PIPELINES}, got {self.collision_pipeline!r}"
            )
        if self.newton_broad_phase not in NEWTON_BROAD_PHASES:
            raise ValueError(
                f"sim.newton_broad_phase must be one of {NEWTON_BROAD_PHASES}, got {self.newton_broad_phase!r}"
            )
        if not self.terrain_base > 0.0:
            raise ValueError(f"sim.terrain_base must be > 0, got {self.terrain_base}")
        if not 1 <= self.terrain_chunks <= 64:
            raise ValueError(f"sim.terrain_chunks must be in [1, 64], got {self.terrain_chunks}")
        if not self.max_state_speed > 0:
            raise ValueError(f"sim.max_state_speed must be > 0, got {self.max_state_speed}")
        if self.solver_iterations < 1 or self.ls_iterations < 1:
            raise ValueError(
                f"sim.solver_iterations and sim.ls_iterations must be >= 1, got {self.solver_iterations}, "
                f"{self.ls_iterations}"
            )
        if not (self.solver_tolerance >= 0.0 and self.ls_tolerance >= 0.0):
            raise ValueError(
                f"sim.solver_tolerance and sim.ls_tolerance must be >= 0, got {self.solver_tolerance}, "
                f"{self.ls_tolerance}"
            )
        if self.contacts_per_world <= 0 or self.constraints_per_world <= 0:
            raise ValueError(
                "sim.contacts_per_world and sim.constraints_per_world must be positive, got "
                f"{self.contacts_per_world}, {self.constraints_per_world}"
            )


@dataclass(frozen=True)
class ActuatorConfig:
    """Joint actuator model: PD with torque limits, or a learned actuator network."""

    kind: str = "pd"
    """``"pd"`` (:class:`~pepc_warp.envs.actuators.PDActuator`) or ``"net"``
    (:class:`~pepc_warp.envs.actuators.ActuatorNet`, needs ``net_checkpoint``)."""
    kp: float = go1.DEFAULT_KP
    """Proportional gain [N m/rad]. With this model, Kp 20 / Kd 0.5 (legged_gym's Go1) leaves the
    robot crouched on its calves at 0.20 m: Menagerie's joints carry damping 0.6-1.0 N m s/rad and
    friction loss 0.2 N m, which the PD must overcome, and the torque at the knee under ~31 N per
    leg needs a larger stiffness to hold the default pose. Kp 40 / Kd 1.0 stands the robot at
    0.30 m with a 0.05 rad knee sag, leaving authority for the 0.25 rad action scale."""
    kd: float = go1.DEFAULT_KD
    """Derivative gain [N m s/rad]."""
    torque_limits: tuple[float, ...] = tuple(float(x) for x in go1.TORQUE_LIMIT)
    """Per-joint torque limits [N m] (23.7 hip/thigh, 35.55 knee)."""
    velocity_limit: float = go1.VELOCITY_LIMIT
    """Motor no-load speed [rad/s] of the DC-motor torque-speed limit."""
    torque_speed_limit: bool = True
    """Clip torque by the DC-motor line ``|tau| <= tau_max (1 - |qd| / velocity_limit)`` when the
    torque would speed the joint up (regenerative braking is not limited)."""
    net_checkpoint: str = ""
    """Path of a trained actuator network (``ActuatorNet.save``), used when ``kind == "net"``."""


@dataclass(frozen=True)
class CommandConfig:
    """Velocity commands (base frame), sampled uniformly per env."""

    lin_vel_x: tuple[float, float] = (-1.0, 1.0)
    """Forward velocity range [m/s]."""
    lin_vel_y: tuple[float, float] = (-1.0, 1.0)
    """Lateral velocity range [m/s]."""
    ang_vel_yaw: tuple[float, float] = (-1.0, 1.0)
    """Yaw rate range [rad/s]."""
    resampling_time_s: float = 10.0
    """Commands are resampled this often [s]."""
    min_norm: float = 0.2
    """Planar commands with a smaller norm [m/s] are set to zero (standing still is a task too)."""


@dataclass(frozen=True)
class RewardScales:
    """legged_gym reward terms and scales; each is multiplied by the control dt at run time."""

    tracking_lin_vel: float = 1.0
    tracking_ang_vel: float = 0.5
    lin_vel_z: float = -2.0
    ang_vel_xy: float = -0.05
    torques: float = -2.0e-4
    dof_acc: float = -2.5e-7
    action_rate: float = -0.01
    feet_air_time: float = 1.0
    collision: float = -1.0
    dof_pos_limits: float = -10.0
    orientation: float = 0.0
    """Squared x, y of the gravity in the base frame (legged_gym's ``orientation``; 0: off)."""
    base_height: float = 0.0
    """Squared error of the base height above the ground against ``base_height_target`` (legged_gym's
    ``base_height``; 0: off)."""
    foot_clearance: float = 0.0
    """HIMLoco's swing-height term: (foot z - ``clearance_height_target``)^2 x the foot's planar speed,
    summed over feet, both in the trunk frame (0: off)."""
    head_clearance: float = 0.0
    """How far [m] the head's lowest point (:data:`~pepc_warp.robots.go1.HEAD_CLEARANCE_POINTS`) is
    below ``head_clearance_target`` over the terrain under it; 0 above it (0: off). Aimed at the chin
    catching stair edges."""
    swing_clearance: float = 0.0
    """Sum over feet of how far [m] the foot sphere's bottom is below ``swing_clearance_target`` over the
    terrain under it, times the foot's planar speed in the world (0: off). A foot standing still costs
    nothing and heights above the target are free (mjlab's terrain-relative ``feet_clearance``), unlike
    ``foot_clearance``, which a lower trunk also meets."""
    termination: float = 0.0
    """Per termination that is not a time-out; added after ``only_positive``'s clip, as legged_gym does."""
    tracking_sigma: float = go1.TRACKING_SIGMA
    """Width of the exp(-err^2 / sigma) tracking kernels."""
    base_height_target: float = 0.30
    """Target of the ``base_height`` term [m] (HIMLoco's Go1 setting)."""
    clearance_height_target: float = -0.20
    """Foot height in the trunk frame that ``foot_clearance`` aims at [m] (HIMLoco's Go1 setting:
    feet 0.1 m above the ground under a 0.3 m base)."""
    head_clearance_target: float = 0.10
    """Head height over the terrain [m] below which ``head_clearance`` acts (standing level on flat
    ground the chin is 0.24 m up; below a 16 cm riser, 0.08 m)."""
    swing_clearance_target: float = 0.12
    """Foot clearance over the terrain under it [m] below which a moving foot pays ``swing_clearance``."""
    feet_air_time_target: float = 0.5
    """Air time [s] above which a step is rewarded."""
    soft_dof_pos_limit: float = 0.9
    """Fraction of the joint range inside which no limit penalty applies."""
    only_positive: bool = True
    """Clip negative totals of the other terms to zero (legged_gym's ``only_positive_rewards``)."""


@dataclass(frozen=True)
class NoiseConfig:
    """Uniform observation noise (legged_gym scales, multiplied by ``level``)."""

    enabled: bool = True
    level: float = 1.0
    joint_pos: float = 0.01
    joint_vel: float = 1.5
    ang_vel: float = 0.2
    gravity: float = 0.05


@dataclass(frozen=True)
class ObsScales:
    """Observation scales (legged_gym)."""

    lin_vel: float = 2.0
    ang_vel: float = 0.25
    joint_pos: float = 1.0
    joint_vel: float = 0.05
    clip: float = 100.0


@dataclass(frozen=True)
class DomainRandConfig:
    """Domain randomization (legged_gym ranges)."""

    enabled: bool = True
    friction: tuple[float, float] = (0.5, 1.25)
    """Robot friction coefficient range, one value per env."""
    added_mass: tuple[float, float] = (-1.0, 3.0)
    """Mass added to the trunk [kg], one value per env."""
    push_interval_s: float = 15.0
    """A random planar velocity kick hits every env this often [s] (0 disables)."""
    max_push_vel: float = 1.0
    """Largest kick per planar axis [m/s]."""
    motor_strength: tuple[float, float] = (0.9, 1.1)
    """Torque multiplier range, one value per env and joint."""


@dataclass(frozen=True)
class InitConfig:
    """Reset distribution."""

    base_height: float = go1.BASE_SPAWN_HEIGHT
    """Base height at reset [m] above the terrain under the spawn point."""
    joint_pos_scale: tuple[float, float] = (0.5, 1.5)
    """Reset joint angles are the default pose times a factor in this range (legged_gym)."""
    base_vel: float = 0.5
    """Reset base linear and angular velocities uniform in [-v, v] per axis."""
    spacing: float = 1.0
    """Grid spacing [m] between env origins on flat ground (separate worlds never collide; the
    spacing only matters for viewing)."""


@dataclass(frozen=True)
class TerminationConfig:
    """When an episode ends before its time limit."""

    trunk_contact: bool = True
    """End on any trunk contact with the ground."""
    head_contact: bool = True
    """Count the head's geoms (:data:`~pepc_warp.robots.go1.HEAD_SHAPES`) as trunk contact. False
    ends episodes only on the trunk's box and cylinders (legged_gym's Go1 base link has no head
    geoms): a chin that brushes a stair edge is then not a fall."""
    max_tilt_cos: float = 0.5
    """End when the base z axis tilts so far that ``-projected_gravity_z`` < this (60 degrees)."""
    min_base_height: float = 0.12
    """End when the base is lower than this above the terrain [m]."""


@dataclass(frozen=True)
class Go1EnvConfig:
    """Everything :class:`~pepc_warp.envs.Go1Env` needs."""

    num_envs: int = 4096
    device: str = "cuda"
    """``"cuda"``, ``"cuda:N"`` or ``"cpu"``."""
    seed: int = 0
    robot_path: str = str(go1.MJCF_PATH)
    """MJCF (``.xml``) or URDF (``.urdf``) of the robot; must have the Go1's 12 joints."""
    history_length: int = 5
    """M: policy observations stacked in the ``history`` group for the encoder."""
    action_clip: float = 100.0
    """Actions are clipped to +-this before scaling."""
    action_scale: float = go1.ACTION_SCALE
    """Joint target = default pose + scale * action."""
    contact_distance: float = 0.005
    """A geom counts as touching the ground when its contact distance is below this [m]."""
    terrain: TerrainGridConfig | None = None
    """A terrain grid (``pepc_warp.terrains.TerrainGridConfig``) with a curriculum and a height scan
    in the critic group, or ``None`` for a flat plane."""
    terrain_max_init_level: int = 5
    """Curriculum: initial levels uniform in [0, this] (legged_gym 5); -1 starts every robot on the
    top row (evaluation on a fixed terrain)."""
    spawn_jitter: float = 1.0
    """Random xy offset [m] around a tile's spawn point (legged_gym: +-1 m)."""
    height_scan_offset: float = 0.5
    """Critic height scan: clip(base_z - terrain_z - offset, -1, 1) * height_scan_scale."""
    height_scan_scale: float = 5.0
    sim: SimConfig = field(default_factory=SimConfig)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    commands: CommandConfig = field(default_factory=CommandConfig)
    rewards: RewardScales = field(default_factory=RewardScales)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    obs_scales: ObsScales = field(default_factory=ObsScales)
    domain_rand: DomainRandConfig = field(default_factory=DomainRandConfig)
    init: InitConfig = field(default_factory=InitConfig)
    termination: TerminationConfig = field(default_factory=TerminationConfig)

    def __post_init__(self):
        if self.num_envs <= 0:
            raise ValueError(f"num_envs must be positive, got {self.num_envs}")
        if self.history_length <= 0:
            raise ValueError(f"history_length must be positive, got {self.history_length}")
        if self.sim.decimation <= 0 or self.sim.dt <= 0:
            raise ValueError(f"sim.dt and sim.decimation must be positive, got {self.sim.dt}, {self.sim.decimation}")
        if self.actuator.kind not in ("pd", "net"):
            raise ValueError(f"actuator.kind must be 'pd' or 'net', got {self.actuator.kind!r}")
        if len(self.actuator.torque_limits) != go1.NU:
            raise ValueError(f"actuator.torque_limits needs {go1.NU} values")
