"""The encoder's observation history, kept per robot exactly as :class:`~pepc_warp.envs.Go1Env`
keeps its ``history`` group: the last M observations, oldest first; a robot's first observation
after a reset fills all M slots."""

from __future__ import annotations

import torch


class ObservationHistory:
    """The last ``length`` observations (B, M, p) of ``num_robots`` robots.

    Args:
        num_robots: B.
        length: M, observations kept (``Go1EnvConfig.history_length``).
        obs_dim: p, width of one observation.
        device: torch device of the buffers.
    """

    def __init__(self, num_robots: int, length: int, obs_dim: int, device="cpu"):
        if min(num_robots, length, obs_dim) < 1:
            raise ValueError(f"need num_robots, length, obs_dim >= 1, got {num_robots}, {length}, {obs_dim}")
        self.buffer = torch.zeros(num_robots, length, obs_dim, device=device)
        """(B, M, p), oldest first."""
        self.fresh = torch.ones(num_robots, dtype=torch.bool, device=device)
        """Robots whose next observation starts an episode (fills every slot)."""

    @property
    def flat(self) -> torch.Tensor:
        """The history as the encoder reads it, (B, M p)."""
        return self.buffer.flatten(1)

    def push(self, obs: torch.Tensor) -> torch.Tensor:
        """Append one observation per robot (B, p); returns :attr:`flat`."""
        fresh = self.fresh[:, None, None]
        rolled = torch.cat([self.buffer[:, 1:], obs[:, None]], dim=1)
        self.buffer = torch.where(fresh, obs[:, None].expand_as(self.buffer), rolled)
        self.fresh.zero_()
        return self.flat

    def reset(self, robots: torch.Tensor) -> None:
        """Start new episodes for ``robots`` (indices): their next observation fills their history."""
        self.fresh[robots] = True
        self.buffer[robots] = 0.0
