"""The heading frame of a state: z re-expressed with the base at the origin and zero yaw.

Proprioception cannot observe the base's world x, y or yaw, and the dynamics do not depend on
them (up to the terrain under the feet), so the encoder, the Dreamer and its training data use
states in the heading frame of a reference state: base xy relative to the reference's, rotated
by minus its yaw, yaw relative to its yaw, and the world linear velocity rotated likewise.
Roll, pitch, height, the Euler rates and the joints are unchanged (Z-Y-X Euler angles: a yaw
offset leaves roll, pitch and all three rates as they are). See :mod:`pepc_warp.envs.coords`.
"""

from __future__ import annotations

import torch

from pepc_warp.models.mlp import IGNORED_INPUT_STD, MIN_INPUT_STD, MLP
from pepc_warp.robots import go1

_NQ = go1.NQ
YAW = 5
"""Index of the base yaw in q (and in z)."""


def rotate_xy(xy: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """Planar vectors (..., 2) rotated by ``yaw`` [rad] about z."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    x, y = xy[..., 0], xy[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], dim=-1)


def to_heading_frame(z: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """``z`` (..., 36) in the heading frame of ``ref`` (..., 36); ``to_heading_frame(z, z)`` has x = y = yaw = 0."""
    if z.shape[-1] != 2 * _NQ or ref.shape[-1] != 2 * _NQ:
        raise ValueError(f"states must have shape (..., {2 * _NQ}), got {tuple(z.shape)} and {tuple(ref.shape)}")
    yaw = ref[..., YAW]
    out = z.clone()
    out[..., 0:2] = rotate_xy(z[..., 0:2] - ref[..., 0:2], -yaw)
    out[..., YAW] = z[..., YAW] - yaw
    out[..., _NQ : _NQ + 2] = rotate_xy(z[..., _NQ : _NQ + 2], -yaw)
    return out


def from_heading_frame(z: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """The inverse of :func:`to_heading_frame`: a state given in ``ref``'s heading frame, back in the world."""
    if z.shape[-1] != 2 * _NQ or ref.shape[-1] != 2 * _NQ:
        raise ValueError(f"states must have shape (..., {2 * _NQ}), got {tuple(z.shape)} and {tuple(ref.shape)}")
    yaw = ref[..., YAW]
    out = z.clone()
    out[..., 0:2] = rotate_xy(z[..., 0:2], yaw) + ref[..., 0:2]
    out[..., YAW] = z[..., YAW] + yaw
    out[..., _NQ : _NQ + 2] = rotate_xy(z[..., _NQ : _NQ + 2], yaw)
    return out


HEADING_COORDS = (0, 1, YAW)
"""Base x, y and yaw in q: 0 in every heading-frame state."""


@torch.no_grad()
def ignore_heading_inputs(*modules: torch.nn.Module) -> int:
    """Let the MLPs in ``modules`` (each one's inputs start with q) ignore base x, y and yaw where
    they were fit on heading-frame data before :data:`~pepc_warp.models.mlp.IGNORED_INPUT_STD`
    existed (``in_mean`` 0, ``in_std`` clamped to :data:`~pepc_warp.models.mlp.MIN_INPUT_STD`);
    returns how many columns changed."""
    changed = 0
    for module in modules:
        for net in (m for m in module.modules() if isinstance(m, MLP) and m.in_dim > YAW):
            for c in HEADING_COORDS:
                if net.in_mean[c] == 0 and net.in_std[c] <= MIN_INPUT_STD:
                    net.in_std[c] = IGNORED_INPUT_STD
                    changed += 1
    return changed
