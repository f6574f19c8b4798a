"""legged_gym reward terms as plain batched tensor functions (one value per env)."""

from __future__ import annotations

import torch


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
