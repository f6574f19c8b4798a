"""Fused per-step Warp kernels of :class:`~pepc_warp.envs.Go1Env`: commands, rewards, terminations
and observations, one thread per env (instead of ~150 small torch ops per step).

The torch functions in :mod:`pepc_warp.envs.rewards` are the reference of :func:`launch_rewards`
(``tests/test_step_kernels.py`` compares them on random inputs).
"""

from __future__ import annotations

import warp as wp

from pepc_warp.envs.leg_kinematics import foot_trunk
from pepc_warp.envs.observations import (
    CRITIC_ADDED_MASS_AT,
    CRITIC_FOOT_CONTACT_AT,
    CRITIC_FRICTION_AT,
    CRITIC_LIN_VEL_AT,
    CRITIC_MOTOR_STRENGTH_AT,
    CRITIC_PUSH_VEL_AT,
    OBS_ACTIONS_AT,
    OBS_ANG_VEL_AT,
    OBS_COMMANDS_AT,
    OBS_GRAVITY_AT,
    OBS_JOINT_POS_AT,
    OBS_JOINT_VEL_AT,
    POLICY_OBS_DIM_C,
    Z_BASE_HEIGHT_AT,
    Z_JOINT_POS_AT,
    Z_JOINT_VEL_AT,
)

REWARD_TERMS = (
    "tracking_lin_vel",
    "tracking_ang_vel",
    "lin_vel_z",
    "ang_vel_xy",
    "torques",
    "dof_acc",
    "action_rate",
    "feet_air_time",
    "collision",
    "dof_pos_limits",
    "orientation",
    "base_height",
    "foot_clearance",
    "head_clearance",
    "swing_clearance",
    "termination",
)
"""Reward terms, in the column order of the per-term arrays."""
NUM_TERMS = len(REWARD_TERMS)
TERM_TERMINATION = wp.constant(REWARD_TERMS.index("termination"))
"""Column of the termination term, the one added after ``only_positive``'s clip."""

TERMINATION_CAUSES = ("nonfinite", "trunk_contact", "head_contact", "tilt", "low_base")
"""The rules that end an episode early; rule ``i`` sets bit ``1 << i`` of ``termination_cause``: a
non-finite or too fast state, the trunk body's geoms touching the ground, the head's (with
``termination.head_contact``), the base tilted past ``max_tilt_cos``, the base below
``min_base_height`` over the ground."""
CAUSE_NONFINITE = wp.constant(1 << TERMINATION_CAUSES.index("nonfinite"))
CAUSE_TRUNK = wp.constant(1 << TERMINATION_CAUSES.index("trunk_contact"))
CAUSE_HEAD = wp.constant(1 << TERMINATION_CAUSES.index("head_contact"))
CAUSE_TILT = wp.constant(1 << TERMINATION_CAUSES.index("tilt"))
CAUSE_LOW_BASE = wp.constant(1 << TERMINATION_CAUSES.index("low_base"))


@wp.struct
class StepParams:
    """Scalars of the per-step logic (built once by the env from its config)."""

    dt: float
    """Control step [s]."""
    tracking_sigma: float
    air_time_target: float
    only_positive: int
    max_episode_length: int
    resample_steps: int
    cmd_low: wp.vec3
    cmd_high: wp.vec3
    cmd_min_norm: float
    trunk_contact: int
    head_contact: int
    """1: the head's contacts end episodes too (with ``trunk_contact``)."""
    trunk_link: int
    max_tilt_cos: float
    min_base_height: float
    base_height_target: float
    """Base height above the ground that the ``base_height`` term aims at [m]."""
    clearance_target: float
    """Foot height in the trunk frame that the ``foot_clearance`` term aims at [m]."""
    head_clearance_target: float
    """Head height over the terrain below which the ``head_clearance`` term acts [m]."""
    scales: wp.array[float]
    """Reward scale x dt per term, shape (NUM_TERMS,)."""
    soft_lower: wp.array[float]
    soft_upper: wp.array[float]
    penalized_links: wp.array[int]
    """1 for links whose ground contact is a collision penalty, shape (links,)."""


@wp.func
def finite_or_zero(x: float) -> float:
    if wp.isfinite(x):
        return x
    return 0.0


@wp.func
def foot_clearance_leg(z_in: wp.array2d[float], env: int, leg: int, w: wp.vec3, target: float) -> float:
    """(foot z - target)^2 x planar foot speed of leg ``leg``, trunk frame, with the trunk's rotation."""
    p, dp = foot_trunk(z_in, env, leg)
    v = dp + wp.cross(w, p)
    h = p[2] - target
    return h * h * wp.sqrt(v[0] * v[0] + v[1] * v[1])


@wp.func
def write_command(p: StepParams, rng: wp.uint32, env: int, commands_out: wp.array2d[float]):
    """Draw a uniform velocity command; planar commands below ``cmd_min_norm`` become zero."""
    cx = p.cmd_low[0] + (p.cmd_high[0] - p.cmd_low[0]) * wp.randf(rng)
    cy = p.cmd_low[1] + (p.cmd_high[1] - p.cmd_low[1]) * wp.randf(rng)
    cw = p.cmd_low[2] + (p.cmd_high[2] - p.cmd_low[2]) * wp.randf(rng)
    if wp.sqrt(cx * cx + cy * cy) < p.cmd_min_norm:
        cx = 0.0
        cy = 0.0
    commands_out[env, 0] = cx
    commands_out[env, 1] = cy
    commands_out[env, 2] = cw


@wp.kernel(enable_backward=False)
def resample_commands_kernel(
    p: StepParams,
    seed: int,
    episode_length_in: wp.array[wp.int64],
    force: int,
    # outputs
    commands_out: wp.array2d[float],
):
    """New commands for envs whose episode time reaches a multiple of the period this step (the
    length is incremented by :func:`rewards_kernel` right after), or for every env (``force``)."""
    env = wp.tid()
    if force == 0 and (episode_length_in[env] + wp.int64(1)) % wp.int64(p.resample_steps) != wp.int64(0):
        return
    rng = wp.rand_init(seed, env)
    write_command(p, rng, env, commands_out)


@wp.kernel(enable_backward=False)
def rewards_kernel(
    p: StepParams,
    z_in: wp.array2d[float],
    lin_vel_b_in: wp.array2d[float],
    ang_vel_b_in: wp.array2d[float],
    gravity_b_in: wp.array2d[float],
    finite_in: wp.array[wp.int32],
    ground_height_in: wp.array[float],
    head_clearance_in: wp.array[float],
    swing_clearance_in: wp.array[float],
    commands_in: wp.array2d[float],
    actions_in: wp.array2d[float],
    torques_in: wp.array2d[float],
    link_contact_in: wp.array2d[wp.int32],
    foot_contact_in: wp.array2d[wp.int32],
    head_contact_in: wp.array[wp.int32],
    # outputs
    episode_length_io: wp.array[wp.int64],
    last_actions_io: wp.array2d[float],
    last_joint_vel_io: wp.array2d[float],
    air_time_io: wp.array2d[float],
    last_foot_contact_io: wp.array2d[wp.int32],
    episode_sums_io: wp.array2d[float],
    terms_out: wp.array2d[float],
    reward_out: wp.array[float],
    terminated_out: wp.array[wp.bool],
    time_out_out: wp.array[wp.bool],
    termination_cause_out: wp.array[wp.int32],
):
    env = wp.tid()
    ep_len = episode_length_io[env] + wp.int64(1)
    episode_length_io[env] = ep_len

    # terminations: the bits of TERMINATION_CAUSES whose rules hold
    cause = int(0)
    if finite_in[env] == 0:
        cause += CAUSE_NONFINITE
    if p.trunk_contact != 0 and link_contact_in[env, p.trunk_link] != 0:
        cause += CAUSE_TRUNK
    if p.trunk_contact != 0 and p.head_contact != 0 and head_contact_in[env] != 0:
        cause += CAUSE_HEAD
    if -gravity_b_in[env, 2] < p.max_tilt_cos:
        cause += CAUSE_TILT
    if z_in[env, Z_BASE_HEIGHT_AT] - ground_height_in[env] < p.min_base_height:
        cause += CAUSE_LOW_BASE
    term = cause != 0
    time_out = ep_len >= wp.int64(p.max_episode_length) and not term
    terminated_out[env] = term
    time_out_out[env] = time_out
    termination_cause_out[env] = wp.int32(cause)

    # feet air time (legged_gym: contact filtered over two steps, reward on touch-down)
    cmd_norm = wp.sqrt(commands_in[env, 0] * commands_in[env, 0] + commands_in[env, 1] * commands_in[env, 1])
    air = float(0.0)
    for f in range(4):
        contact = foot_contact_in[env, f] != 0
        filt = contact or last_foot_contact_io[env, f] != 0
        last_foot_contact_io[env, f] = wp.where(contact, 1, 0)
        t_air = air_time_io[env, f]
        if t_air > 0.0 and filt:
            air += t_air + p.dt - p.air_time_target
        air_time_io[env, f] = wp.where(filt, 0.0, t_air + p.dt)
    if cmd_norm <= 0.1:
        air = 0.0

    ex = commands_in[env, 0] - lin_vel_b_in[env, 0]
    ey = commands_in[env, 1] - lin_vel_b_in[env, 1]
    ew = commands_in[env, 2] - ang_vel_b_in[env, 2]
    torque_sq = float(0.0)
    acc_sq = float(0.0)
    rate_sq = float(0.0)
    limits = float(0.0)
    for j in range(12):
        torque_sq += torques_in[env, j] * torques_in[env, j]
        qd = z_in[env, Z_JOINT_VEL_AT + j]
        acc = (last_joint_vel_io[env, j] - qd) / p.dt
        acc_sq += acc * acc
        da = last_actions_io[env, j] - actions_in[env, j]
        rate_sq += da * da
        q = z_in[env, Z_JOINT_POS_AT + j]
        limits += wp.max(p.soft_lower[j] - q, 0.0) + wp.max(q - p.soft_upper[j], 0.0)
        last_actions_io[env, j] = actions_in[env, j]
        last_joint_vel_io[env, j] = qd
    collisions = float(0.0)
    for link in range(link_contact_in.shape[1]):
        if p.penalized_links[link] != 0 and link_contact_in[env, link] != 0:
            collisions += 1.0

    values = wp.vector(dtype=float, length=NUM_TERMS)
    values[0] = wp.exp(-(ex * ex + ey * ey) / p.tracking_sigma)
    values[1] = wp.exp(-(ew * ew) / p.tracking_sigma)
    values[2] = lin_vel_b_in[env, 2] * lin_vel_b_in[env, 2]
    values[3] = ang_vel_b_in[env, 0] * ang_vel_b_in[env, 0] + ang_vel_b_in[env, 1] * ang_vel_b_in[env, 1]
    values[4] = torque_sq
    values[5] = acc_sq
    values[6] = rate_sq
    values[7] = air
    values[8] = collisions
    values[9] = limits
    values[10] = gravity_b_in[env, 0] * gravity_b_in[env, 0] + gravity_b_in[env, 1] * gravity_b_in[env, 1]
    dh = z_in[env, Z_BASE_HEIGHT_AT] - ground_height_in[env] - p.base_height_target
    values[11] = dh * dh
    w = wp.vec3(ang_vel_b_in[env, 0], ang_vel_b_in[env, 1], ang_vel_b_in[env, 2])
    clearance = float(0.0)
    for leg in range(4):
        clearance += foot_clearance_leg(z_in, env, leg, w, p.clearance_target)
    values[12] = clearance
    values[13] = wp.max(p.head_clearance_target - head_clearance_in[env], 0.0)
    values[14] = swing_clearance_in[env]
    values[TERM_TERMINATION] = wp.where(term, 1.0, 0.0)
    total = float(0.0)
    for k in range(NUM_TERMS):
        v = finite_or_zero(values[k]) * p.scales[k]
        terms_out[env, k] = v
        episode_sums_io[env, k] = episode_sums_io[env, k] + v
        if k != TERM_TERMINATION:
            total += v
    if p.only_positive != 0:
        total = wp.max(total, 0.0)
    # legged_gym adds the termination term after the clip, so that a termination penalty still acts
    reward_out[env] = total + terms_out[env, TERM_TERMINATION]


@wp.struct
class ObsParams:
    """Observation scales and noise."""

    ang_vel: float
    joint_pos: float
    joint_vel: float
    lin_vel: float
    clip: float
    noise: wp.array[float]
    """Uniform noise half-width per policy column, shape (POLICY_OBS_DIM,)."""
    command_scale: wp.vec3
    default_joint_pos: wp.array[float]


@wp.func
def clip_obs(x: float, c: float) -> float:
    return wp.clamp(x, -c, c)


@wp.kernel(enable_backward=False)
def observations_kernel(
    p: ObsParams,
    seed: int,
    z_in: wp.array2d[float],
    lin_vel_b_in: wp.array2d[float],
    ang_vel_b_in: wp.array2d[float],
    gravity_b_in: wp.array2d[float],
    commands_in: wp.array2d[float],
    actions_in: wp.array2d[float],
    friction_in: wp.array[float],
    added_mass_in: wp.array[float],
    push_vel_in: wp.array2d[float],
    foot_contact_in: wp.array2d[wp.int32],
    strength_in: wp.array2d[float],
    episode_length_in: wp.array[wp.int64],
    # outputs
    history_io: wp.array3d[float],
    policy_out: wp.array2d[float],
    critic_out: wp.array2d[float],
):
    """Policy (noisy), critic (clean + privileged) and the history roll (filled on a fresh episode)."""
    env = wp.tid()
    fresh = episode_length_in[env] == wp.int64(0)
    clean = wp.vector(dtype=float, length=POLICY_OBS_DIM_C)
    for k in range(3):
        clean[OBS_ANG_VEL_AT + k] = ang_vel_b_in[env, k] * p.ang_vel
        clean[OBS_GRAVITY_AT + k] = gravity_b_in[env, k]
        clean[OBS_COMMANDS_AT + k] = commands_in[env, k] * p.command_scale[k]
    for j in range(12):
        clean[OBS_JOINT_POS_AT + j] = (z_in[env, Z_JOINT_POS_AT + j] - p.default_joint_pos[j]) * p.joint_pos
        clean[OBS_JOINT_VEL_AT + j] = z_in[env, Z_JOINT_VEL_AT + j] * p.joint_vel
        clean[OBS_ACTIONS_AT + j] = actions_in[env, j]
    rng = wp.rand_init(seed, env)
    m = history_io.shape[1]
    for k in range(POLICY_OBS_DIM_C):
        noisy = clean[k] + (2.0 * wp.randf(rng) - 1.0) * p.noise[k]
        policy_out[env, k] = clip_obs(noisy, p.clip)
        critic_out[env, k] = clip_obs(clean[k], p.clip)
        if fresh:
            for h in range(m):
                history_io[env, h, k] = clean[k]
        else:
            for h in range(m - 1):
                history_io[env, h, k] = history_io[env, h + 1, k]
            history_io[env, m - 1, k] = clean[k]
    for k in range(3):
        critic_out[env, CRITIC_LIN_VEL_AT + k] = clip_obs(lin_vel_b_in[env, k] * p.lin_vel, p.clip)
    critic_out[env, CRITIC_FRICTION_AT] = friction_in[env]
    critic_out[env, CRITIC_ADDED_MASS_AT] = added_mass_in[env]
    for k in range(2):
        critic_out[env, CRITIC_PUSH_VEL_AT + k] = push_vel_in[env, k]
    for f in range(4):
        critic_out[env, CRITIC_FOOT_CONTACT_AT + f] = float(foot_contact_in[env, f])
    for j in range(12):
        critic_out[env, CRITIC_MOTOR_STRENGTH_AT + j] = strength_in[env, j]


@wp.struct
class ResetParams:
    """Reset distribution (``InitConfig``) and the joint layout."""

    coords_per_world: int
    dofs_per_world: int
    base_height: float
    jitter: float
    """Random xy offset [m] around the env origin (terrain spawn points)."""
    joint_scale_low: float
    joint_scale_high: float
    base_vel: float
    default_joint_pos: wp.array[float]
    joint_lower: wp.array[float]
    joint_upper: wp.array[float]


@wp.kernel(enable_backward=False)
def reset_kernel(
    r: ResetParams,
    p: StepParams,
    seed: int,
    done_in: wp.array[wp.bool],
    origins_in: wp.array2d[float],
    # outputs
    joint_q_out: wp.array[float],
    joint_qd_out: wp.array[float],
    yaw_out: wp.array[float],
    world_mask_out: wp.array[wp.bool],
    commands_out: wp.array2d[float],
    actions_out: wp.array2d[float],
    last_actions_out: wp.array2d[float],
    last_joint_vel_out: wp.array2d[float],
    air_time_out: wp.array2d[float],
    last_foot_contact_out: wp.array2d[wp.int32],
    push_vel_out: wp.array2d[float],
    episode_length_out: wp.array[wp.int64],
    episode_sums_out: wp.array2d[float],
):
    """Re-initialize the envs flagged in ``done_in`` (legged_gym's reset distribution)."""
    env = wp.tid()
    world_mask_out[env] = done_in[env]
    if not done_in[env]:
        return
    rng = wp.rand_init(seed, env)
    qs = env * r.coords_per_world
    ds = env * r.dofs_per_world
    yaw = wp.pi * (2.0 * wp.randf(rng) - 1.0)
    joint_q_out[qs + 0] = origins_in[env, 0] + r.jitter * (2.0 * wp.randf(rng) - 1.0)
    joint_q_out[qs + 1] = origins_in[env, 1] + r.jitter * (2.0 * wp.randf(rng) - 1.0)
    joint_q_out[qs + 2] = origins_in[env, 2] + r.base_height
    joint_q_out[qs + 3] = 0.0
    joint_q_out[qs + 4] = 0.0
    joint_q_out[qs + 5] = wp.sin(0.5 * yaw)
    joint_q_out[qs + 6] = wp.cos(0.5 * yaw)
    yaw_out[env] = yaw
    for k in range(6):
        joint_qd_out[ds + k] = r.base_vel * (2.0 * wp.randf(rng) - 1.0)
    for j in range(12):
        scale = r.joint_scale_low + (r.joint_scale_high - r.joint_scale_low) * wp.randf(rng)
        q = wp.clamp(r.default_joint_pos[j] * scale, r.joint_lower[j], r.joint_upper[j])
        joint_q_out[qs + 7 + j] = q
        joint_qd_out[ds + 6 + j] = 0.0
        actions_out[env, j] = 0.0
        last_actions_out[env, j] = 0.0
        last_joint_vel_out[env, j] = 0.0
    for f in range(4):
        air_time_out[env, f] = 0.0
        last_foot_contact_out[env, f] = 0
    push_vel_out[env, 0] = 0.0
    push_vel_out[env, 1] = 0.0
    episode_length_out[env] = wp.int64(0)
    for k in range(NUM_TERMS):
        episode_sums_out[env, k] = 0.0
    write_command(p, rng, env, commands_out)
