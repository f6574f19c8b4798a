"""legged_gym reward terms as plain batched tensor functions (one value per env)."""

from __future__ import annotations

import torch

from pepc_warp.envs.observations import Z_BASE_POS, Z_BASE_RPY, Z_BASE_VEL, Z_JOINT_POS, Z_JOINT_VEL
from pepc_warp.robots import go1


def tracking_lin_vel(commands: torch.Tensor, base_lin_vel_b: torch.Tensor, sigma: float) -> torch.Tensor:
    """exp(-|v_cmd,xy - v_xy|^2 / sigma), base frame."""
    err = torch.sum(torch.square(commands[:, :2] - base_lin_vel_b[:, :2]), dim=1)
    return torch.exp(-err / sigma)


def tracking_ang_vel(commands: torch.Tensor, base_ang_vel_b: torch.Tensor, sigma: float) -> torch.Tensor:
    """exp(-(w_cmd,z - w_z)^2 / sigma)."""
    return torch.exp(-torch.square(commands[:, 2] - base_ang_vel_b[:, 2]) / sigma)


def lin_vel_z(base_lin_vel_b: torch.Tensor) -> torch.Tensor:
    return torch.square(base_lin_vel_b[:, 2])


def ang_vel_xy(base_ang_vel_b: torch.Tensor) -> torch.Tensor:
    return torch.sum(torch.square(base_ang_vel_b[:, :2]), dim=1)


def torques(u: torch.Tensor) -> torch.Tensor:
    return torch.sum(torch.square(u), dim=1)


def dof_acc(joint_vel: torch.Tensor, last_joint_vel: torch.Tensor, dt: float) -> torch.Tensor:
    return torch.sum(torch.square((last_joint_vel - joint_vel) / dt), dim=1)


def action_rate(actions: torch.Tensor, last_actions: torch.Tensor) -> torch.Tensor:
    return torch.sum(torch.square(last_actions - actions), dim=1)


def collision(link_contact: torch.Tensor, penalized_links: torch.Tensor) -> torch.Tensor:
    """Number of penalized links (thighs, calves) touching the ground."""
    return link_contact[:, penalized_links].float().sum(dim=1)


def dof_pos_limits(joint_pos: torch.Tensor, soft_lower: torch.Tensor, soft_upper: torch.Tensor) -> torch.Tensor:
    below = (soft_lower - joint_pos).clamp(min=0.0)
    above = (joint_pos - soft_upper).clamp(min=0.0)
    return torch.sum(below + above, dim=1)


def feet_air_time(
    first_contact: torch.Tensor, air_time: torch.Tensor, commands: torch.Tensor, target: float
) -> torch.Tensor:
    """Reward steps whose swing lasted longer than ``target``; nothing when commanded to stand."""
    rew = torch.sum((air_time - target) * first_contact.float(), dim=1)
    return rew * (torch.norm(commands[:, :2], dim=1) > 0.1).float()


def orientation(gravity_b: torch.Tensor) -> torch.Tensor:
    """Squared x, y of the projected gravity: zero when the base is level."""
    return torch.sum(torch.square(gravity_b[:, :2]), dim=1)


def base_height(base_z: torch.Tensor, ground_z: torch.Tensor, target: float) -> torch.Tensor:
    """Squared error of the base height above the ground."""
    return torch.square(base_z - ground_z - target)


def head_clearance(clearance: torch.Tensor, target: float) -> torch.Tensor:
    """How far [m] the head's clearance over the terrain is below ``target`` (0 above it)."""
    return (target - clearance).clamp(min=0.0)


def lowest_clearance(
    base_pos: torch.Tensor, base_quat_xyzw: torch.Tensor, points_b: torch.Tensor, terrain_height
) -> torch.Tensor:
    """Lowest height [m] over the terrain of trunk-frame points (P, 3) on bases at (N, 3), (N, 4);
    ``terrain_height`` maps world xy (..., 2) to heights (...)."""
    v = points_b.to(base_pos.dtype).expand(base_pos.shape[0], -1, -1)
    u, w = base_quat_xyzw[:, None, :3].expand_as(v), base_quat_xyzw[:, None, 3:]
    t = 2.0 * torch.cross(u, v, dim=-1)
    world = base_pos[:, None, :] + v + w * t + torch.cross(u, t, dim=-1)
    return (world[..., 2] - terrain_height(world[..., :2])).amin(dim=1)


def termination_causes(
    finite: torch.Tensor,
    trunk_touch: torch.Tensor,
    head_touch: torch.Tensor,
    gravity_b: torch.Tensor,
    base_height_over_ground: torch.Tensor,
    *,
    trunk_contact: bool,
    head_contact: bool,
    max_tilt_cos: float,
    min_base_height: float,
) -> torch.Tensor:
    """Per env, the bits (``1 << i``) of the rules of ``step_kernels.TERMINATION_CAUSES`` that hold:
    non-finite state, trunk body contact, head contact, tilt past ``max_tilt_cos``, base too low."""
    rules = (
        ~finite.bool(),
        trunk_touch.bool() & trunk_contact,
        head_touch.bool() & (trunk_contact and head_contact),
        -gravity_b[:, 2] < max_tilt_cos,
        base_height_over_ground < min_base_height,
    )
    return sum(rule.int() << i for i, rule in enumerate(rules))


def feet_b(joint_pos: torch.Tensor) -> torch.Tensor:
    """Foot centres in the trunk frame (N, 4, 3) from the 12 joint angles (forward kinematics)."""
    hips = torch.tensor(go1.HIP_OFFSETS, dtype=joint_pos.dtype, device=joint_pos.device)
    a, t, c = joint_pos.view(-1, 4, 3).unbind(-1)
    l1, l2 = go1.THIGH_LENGTH, -go1.CALF_TO_FOOT[2]
    side = torch.sign(hips[:, 1])
    x = -l1 * torch.sin(t) - l2 * torch.sin(t + c)
    y = go1.THIGH_OFFSET_Y * side.expand_as(x)
    z = -l1 * torch.cos(t) - l2 * torch.cos(t + c)
    leg = torch.stack([x, y * torch.cos(a) - z * torch.sin(a), y * torch.sin(a) + z * torch.cos(a)], dim=-1)
    return hips + leg


def rpy_matrix(rpy: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (N, 3, 3) = Rz(yaw) Ry(pitch) Rx(roll) of roll-pitch-yaw angles (N, 3)."""
    cr, cp, cy = torch.cos(rpy).unbind(-1)
    sr, sp, sy = torch.sin(rpy).unbind(-1)
    rows = (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def feet_world(z: torch.Tensor, base_ang_vel_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Foot centres (N, 4, 3) and their velocities (N, 4, 3) in the world, from the generalized state
    ``z`` (N, 36) and the body-frame angular velocity (N, 3)."""
    p, dp = torch.func.jvp(feet_b, (z[:, Z_JOINT_POS],), (z[:, Z_JOINT_VEL],))
    rot = rpy_matrix(z[:, Z_BASE_RPY])
    v_b = dp + torch.cross(base_ang_vel_b[:, None, :].expand_as(p), p, dim=-1)
    pos = z[:, None, Z_BASE_POS] + torch.einsum("nij,nfj->nfi", rot, p)
    return pos, z[:, None, Z_BASE_VEL] + torch.einsum("nij,nfj->nfi", rot, v_b)


def swing_clearance(z: torch.Tensor, base_ang_vel_b: torch.Tensor, terrain_height, target: float) -> torch.Tensor:
    """Sum over feet of the foot sphere's shortfall below ``target`` over the terrain under it times the
    foot's planar world speed; ``terrain_height`` maps world xy (..., 2) to heights (...)."""
    pos, vel = feet_world(z, base_ang_vel_b)
    clearance = pos[..., 2] - go1.FOOT_RADIUS - terrain_height(pos[..., :2])
    return torch.sum((target - clearance).clamp(min=0.0) * torch.linalg.vector_norm(vel[..., :2], dim=-1), dim=1)


def foot_clearance(
    joint_pos: torch.Tensor, joint_vel: torch.Tensor, base_ang_vel_b: torch.Tensor, target: float
) -> torch.Tensor:
    """HIMLoco's swing-height term: sum over feet of (foot z - ``target``)^2 x the foot's planar speed,
    both in the trunk frame (the speed relative to the trunk, with the trunk's rotation)."""
    p, dp = torch.func.jvp(feet_b, (joint_pos,), (joint_vel,))
    v = dp + torch.cross(base_ang_vel_b[:, None, :].expand_as(p), p, dim=-1)
    return torch.sum(torch.square(p[..., 2] - target) * torch.linalg.vector_norm(v[..., :2], dim=-1), dim=1)
