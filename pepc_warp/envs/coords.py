"""Generalized coordinates of the Go1: Warp functions and their NumPy references.

pepc-warp describes the robot by ``q`` (18) = base position (world, 3), base orientation as
roll-pitch-yaw (intrinsic Z-Y-X Euler angles, ``R = Rz(yaw) Ry(pitch) Rx(roll)``, 3) and the 12
joint angles, and by ``qdot`` (18) = ``dq/dt`` exactly: the world-frame linear velocity of the
base origin, the Euler-angle rates and the joint velocities. ``z = [q, qdot]`` (36).

Newton stores the floating base as a position and an ``x, y, z, w`` quaternion, and its
velocity as the world-frame linear velocity of the trunk's centre of mass plus the world-frame
angular velocity; the functions here convert between the two.

The Euler-rate map is singular at pitch = +-pi/2 (the robot standing on its nose or tail); the
env terminates long before that, and the functions clamp ``cos(pitch)`` away from zero.
"""

from __future__ import annotations

import numpy as np
import warp as wp

COS_PITCH_MIN = 1.0e-4
"""Smallest ``|cos(pitch)|`` used when dividing by it (gimbal lock guard)."""


@wp.func
def wrap_to_pi(a: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return a - 2.0 * wp.pi * wp.floor((a + wp.pi) / (2.0 * wp.pi))


@wp.func
def quat_to_rpy(q: wp.quat) -> wp.vec3:
    """Roll, pitch, yaw (Z-Y-X Euler angles) of a unit quaternion ``(x, y, z, w)``."""
    x = q[0]
    y = q[1]
    z = q[2]
    w = q[3]
    roll = wp.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sp = wp.clamp(2.0 * (w * y - z * x), -1.0, 1.0)
    pitch = wp.asin(sp)
    yaw = wp.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return wp.vec3(roll, pitch, yaw)


@wp.func
def rpy_to_quat(rpy: wp.vec3) -> wp.quat:
    """Unit quaternion ``(x, y, z, w)`` of roll, pitch, yaw (Z-Y-X Euler angles)."""
    cr = wp.cos(0.5 * rpy[0])
    sr = wp.sin(0.5 * rpy[0])
    cp = wp.cos(0.5 * rpy[1])
    sp = wp.sin(0.5 * rpy[1])
    cy = wp.cos(0.5 * rpy[2])
    sy = wp.sin(0.5 * rpy[2])
    return wp.quat(
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


@wp.func
def omega_to_rpy_rates(rpy: wp.vec3, omega_world: wp.vec3) -> wp.vec3:
    """Euler-angle rates ``(roll', pitch', yaw')`` from the world-frame angular velocity."""
    cp = wp.cos(rpy[1])
    sp = wp.sin(rpy[1])
    if wp.abs(cp) < COS_PITCH_MIN:
        cp = wp.where(cp < 0.0, -COS_PITCH_MIN, COS_PITCH_MIN)
    cy = wp.cos(rpy[2])
    sy = wp.sin(rpy[2])
    along_heading = omega_world[0] * cy + omega_world[1] * sy
    roll_rate = along_heading / cp
    pitch_rate = -omega_world[0] * sy + omega_world[1] * cy
    yaw_rate = omega_world[2] + roll_rate * sp
    return wp.vec3(roll_rate, pitch_rate, yaw_rate)


@wp.func
def rpy_rates_to_omega(rpy: wp.vec3, rates: wp.vec3) -> wp.vec3:
    """World-frame angular velocity from Euler-angle rates (inverse of :func:`omega_to_rpy_rates`)."""
    cp = wp.cos(rpy[1])
    sp = wp.sin(rpy[1])
    cy = wp.cos(rpy[2])
    sy = wp.sin(rpy[2])
    # omega = roll' * Rz Ry e_x + pitch' * Rz e_y + yaw' * e_z
    return wp.vec3(
        rates[0] * cy * cp - rates[1] * sy,
        rates[0] * sy * cp + rates[1] * cy,
        -rates[0] * sp + rates[2],
    )


# ---------------------------------------------------------------------------------------------
# NumPy references (float64), used by the tests and by host-side code such as resets.
# ---------------------------------------------------------------------------------------------


def quat_rotate_np(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors ``v`` (..., 3) rotated by unit quaternions ``q`` (..., 4) in ``x, y, z, w`` order,
    broadcast against each other, in the inputs' dtype."""
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_to_rpy_np(q: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw of quaternions ``(..., 4)`` in ``x, y, z, w`` order."""
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def rpy_to_quat_np(rpy: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` (``x, y, z, w``) of roll, pitch, yaw ``(..., 3)``."""
    r, p, y = np.moveaxis(np.asarray(rpy, dtype=np.float64) * 0.5, -1, 0)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def rpy_to_matrix_np(rpy: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = np.moveaxis(np.asarray(rpy, dtype=np.float64), -1, 0)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    m = np.empty(np.shape(r) + (3, 3))
    m[..., 0, 0] = cy * cp
    m[..., 0, 1] = cy * sp * sr - sy * cr
    m[..., 0, 2] = cy * sp * cr + sy * sr
    m[..., 1, 0] = sy * cp
    m[..., 1, 1] = sy * sp * sr + cy * cr
    m[..., 1, 2] = sy * sp * cr - cy * sr
    m[..., 2, 0] = -sp
    m[..., 2, 1] = cp * sr
    m[..., 2, 2] = cp * cr
    return m


def omega_to_rpy_rates_np(rpy: np.ndarray, omega_world: np.ndarray) -> np.ndarray:
    """Euler-angle rates from world-frame angular velocities, by solving ``E(rpy) rates = omega``."""
    rpy = np.asarray(rpy, dtype=np.float64)
    r, p, y = np.moveaxis(rpy, -1, 0)
    e = np.zeros(np.shape(r) + (3, 3))
    e[..., 0, 0] = np.cos(y) * np.cos(p)
    e[..., 1, 0] = np.sin(y) * np.cos(p)
    e[..., 2, 0] = -np.sin(p)
    e[..., 0, 1] = -np.sin(y)
    e[..., 1, 1] = np.cos(y)
    e[..., 2, 2] = 1.0
    return np.linalg.solve(e, np.asarray(omega_world, dtype=np.float64)[..., None])[..., 0]


def unwrap_yaw_np(prev_yaw: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Continuous yaw: the raw ``yaw`` in (-pi, pi] moved by 2 pi k to be nearest ``prev_yaw``."""
    delta = np.asarray(yaw) - np.asarray(prev_yaw)
    return prev_yaw + (delta + np.pi) % (2 * np.pi) - np.pi
