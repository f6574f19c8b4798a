"""Column layout of Go1Env's observations and of the state z, named once for the env, its kernels
and its tests (Warp kernels read the ``*_AT`` first columns, which are compile-time constants)."""

from __future__ import annotations

import warp as wp

from pepc_warp.robots import go1

# The state z = [q, qdot] (36): q = base position (3), roll-pitch-yaw (3), joints (12); qdot alike.
Z_BASE_POS = slice(0, 3)
Z_BASE_XY = slice(0, 2)
Z_BASE_HEIGHT = 2
Z_BASE_RPY = slice(3, 6)
Z_BASE_YAW = 5
Z_BASE_VEL = slice(go1.NQ, go1.NQ + 3)
Z_JOINT_POS = slice(go1.NQ - go1.NU, go1.NQ)
Z_JOINT_VEL = slice(go1.NQ + go1.NQ - go1.NU, 2 * go1.NQ)

# The policy observation (45): each term's columns.
OBS_ANG_VEL = slice(0, 3)
"""Base angular velocity in the body frame, scaled by ``ObsScales.ang_vel``."""
OBS_GRAVITY = slice(3, 6)
"""Gravity's direction in the body frame."""
OBS_COMMANDS = slice(6, 9)
"""Commanded forward and lateral velocity and yaw rate, scaled (:func:`command_scale`)."""
OBS_JOINT_POS = slice(9, 21)
"""Joint angles less the default pose, scaled."""
OBS_JOINT_VEL = slice(21, 33)
"""Joint velocities, scaled."""
OBS_ACTIONS = slice(33, 45)
"""The last actions."""
POLICY_OBS_DIM = 45

# The critic: the noise-free policy terms, then the privileged ones (a height scan may follow).
CRITIC_LIN_VEL = slice(45, 48)
"""Base linear velocity in the body frame, scaled."""
CRITIC_FRICTION = 48
CRITIC_ADDED_MASS = 49
CRITIC_PUSH_VEL = slice(50, 52)
CRITIC_FOOT_CONTACT = slice(52, 56)
CRITIC_MOTOR_STRENGTH = slice(56, 68)
CRITIC_BASE_DIM = 68
"""Critic columns before the height scan."""


def command_scale(scales) -> tuple[float, float, float]:
    """What the observation's :data:`OBS_COMMANDS` columns multiply the command ``[v_x [m/s],
    v_y [m/s], yaw rate [rad/s]]`` by, for the env's :class:`~pepc_warp.envs.ObsScales`
    ``scales``: ``(lin_vel, lin_vel, ang_vel)`` (noise-free: the commands get no noise)."""
    return (float(scales.lin_vel), float(scales.lin_vel), float(scales.ang_vel))


# First columns for the Warp kernels.
Z_BASE_HEIGHT_AT = wp.constant(Z_BASE_HEIGHT)
Z_BASE_RPY_AT = wp.constant(Z_BASE_RPY.start)
Z_BASE_VEL_AT = wp.constant(Z_BASE_VEL.start)
Z_JOINT_POS_AT = wp.constant(Z_JOINT_POS.start)
Z_JOINT_VEL_AT = wp.constant(Z_JOINT_VEL.start)
OBS_ANG_VEL_AT = wp.constant(OBS_ANG_VEL.start)
OBS_GRAVITY_AT = wp.constant(OBS_GRAVITY.start)
OBS_COMMANDS_AT = wp.constant(OBS_COMMANDS.start)
OBS_JOINT_POS_AT = wp.constant(OBS_JOINT_POS.start)
OBS_JOINT_VEL_AT = wp.constant(OBS_JOINT_VEL.start)
OBS_ACTIONS_AT = wp.constant(OBS_ACTIONS.start)
POLICY_OBS_DIM_C = wp.constant(POLICY_OBS_DIM)
CRITIC_LIN_VEL_AT = wp.constant(CRITIC_LIN_VEL.start)
CRITIC_FRICTION_AT = wp.constant(CRITIC_FRICTION)
CRITIC_ADDED_MASS_AT = wp.constant(CRITIC_ADDED_MASS)
CRITIC_PUSH_VEL_AT = wp.constant(CRITIC_PUSH_VEL.start)
CRITIC_FOOT_CONTACT_AT = wp.constant(CRITIC_FOOT_CONTACT.start)
CRITIC_MOTOR_STRENGTH_AT = wp.constant(CRITIC_MOTOR_STRENGTH.start)
