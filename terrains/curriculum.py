"""Terrain curriculum: per-env difficulty levels (grid rows) and spawn points, batched in torch.

Each env has a fixed type column and a level (row). On reset, :meth:`TerrainCurriculum.update`
moves the reset envs (legged_gym's rules, without its time-out bug):

- promote (row + 1) when the robot walked more than half a tile (> 4 m on 8 m tiles);
- else demote (row - 1) when it covered less than half of its commanded distance
  (``|command| * episode time``), but never when the episode ended by a time-out;
- robots promoted past the top row go to a uniformly random row; levels never go below 0.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["TerrainCurriculum"]


class TerrainCurriculum:
    """Levels and spawn points of ``num_envs`` robots on a grid of tiles.

    Args:
        tile_origins: Spawn points (num_rows, num_cols, 3) [m], e.g. ``TerrainGrid.tile_origins``.
        num_envs: Number of robots.
        tile_size: Tile side [m]; promotion needs a walk of more than ``tile_size / 2``.
        max_init_level: Initial levels are uniform in ``[0, max_init_level]`` (legged_gym: 5),
            clipped to the grid; ``None`` starts everyone at the top row (evaluation, or no
            curriculum), and 0 everyone at the bottom row.
        device: Torch device of the state.
        seed: Seed of the initial levels and of the random rows after the top.
    """

    def __init__(
        self,
        tile_origins: np.ndarray | torch.Tensor,
        num_envs: int,
        *,
        tile_size: float = 8.0,
        max_init_level: int | None = 5,
        device: str | torch.device = "cpu",
        seed: int = 0,
    ):
        origins = torch.as_tensor(np.asarray(tile_origins, dtype=np.float32), device=device)
        if origins.ndim != 3 or origins.shape[-1] != 3:
            raise ValueError(f"tile_origins must have shape (num_rows, num_cols, 3), got {tuple(origins.shape)}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.device = torch.device(device)
        self.tile_origins: torch.Tensor = origins
        """Spawn points [m], shape (num_rows, num_cols, 3)."""
        self.num_rows, self.num_cols = int(origins.shape[0]), int(origins.shape[1])
        self.num_envs = int(num_envs)
        self.tile_size = float(tile_size)
        self.promote_distance: float = 0.5 * self.tile_size
        """Walked distance [m] above which a robot is promoted."""
        self._generator = torch.Generator(device=self.device)
        self._generator.manual_seed(seed)
        # Columns spread evenly over the envs (legged_gym: floor(env / (num_envs / num_cols))).
        env = torch.arange(self.num_envs, device=self.device)
        self.types: torch.Tensor = torch.div(env * self.num_cols, self.num_envs, rounding_mode="floor")
        """Type column of each env, shape (num_envs,) int64 (fixed)."""
        top = self.num_rows - 1
        if max_init_level is None:
            self.levels = torch.full((self.num_envs,), top, dtype=torch.long, device=self.device)
        else:
            high = min(max(int(max_init_level), 0), top)
            self.levels = torch.randint(0, high + 1, (self.num_envs,), generator=self._generator, device=self.device)
        self.levels: torch.Tensor
        """Difficulty row of each env, shape (num_envs,) int64."""

    def update(
        self,
        env_ids: torch.Tensor,
        walked_distance: torch.Tensor,
        commanded_distance: torch.Tensor,
        timed_out: torch.Tensor,
    ) -> torch.Tensor:
        """Move the envs ``env_ids`` after their episodes; returns their new levels.

        Args:
            env_ids: Envs being reset, shape (n,) int.
            walked_distance: Horizontal distance from the spawn point [m], shape (n,).
            commanded_distance: ``|command xy| * episode time`` [m], shape (n,).
            timed_out: Whether each episode ended by its time limit, shape (n,) bool.
        """
        env_ids = torch.as_tensor(env_ids, device=self.device, dtype=torch.long)
        walked = torch.as_tensor(walked_distance, device=self.device, dtype=torch.float32)
        commanded = torch.as_tensor(commanded_distance, device=self.device, dtype=torch.float32)
        timed_out = torch.as_tensor(timed_out, device=self.device, dtype=torch.bool)
        up = walked > self.promote_distance
        down = (walked < 0.5 * commanded) & ~up & ~timed_out
        levels = self.levels[env_ids] + up.long() - down.long()
        random_rows = torch.randint(0, self.num_rows, levels.shape, generator=self._generator, device=self.device)
        levels = torch.where(levels >= self.num_rows, random_rows, levels.clamp(min=0))
        self.levels[env_ids] = levels
        return levels

    def spawn_origins(self, env_ids: torch.Tensor | None = None) -> torch.Tensor:
        """Spawn points (n, 3) [m] of the envs ``env_ids`` (all envs when ``None``): their tile centres."""
        if env_ids is None:
            return self.tile_origins[self.levels, self.types]
        env_ids = torch.as_tensor(env_ids, device=self.device, dtype=torch.long)
        return self.tile_origins[self.levels[env_ids], self.types[env_ids]]

    def mean_level(self) -> float:
        """Mean level over the envs (for logging)."""
        return float(self.levels.float().mean())

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Levels, columns and generator state, for the training checkpoint."""
        return {
            "levels": self.levels.clone(),
            "types": self.types.clone(),
            "grid_shape": torch.tensor([self.num_rows, self.num_cols]),
            "generator": self._generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict`; the grid shape and env count must match."""
        shape = tuple(int(v) for v in state["grid_shape"])
        if shape != (self.num_rows, self.num_cols):
            raise ValueError(
                f"checkpoint curriculum is for a {shape} grid, this one is {(self.num_rows, self.num_cols)}"
            )
        levels = torch.as_tensor(state["levels"], device=self.device, dtype=torch.long)
        if levels.shape != (self.num_envs,):
            raise ValueError(f"checkpoint curriculum has {levels.shape[0]} envs, this one {self.num_envs}")
        if int(levels.min()) < 0 or int(levels.max()) >= self.num_rows:
            raise ValueError("checkpoint curriculum levels are outside the grid")
        self.levels = levels.clone()
        self.types = torch.as_tensor(state["types"], device=self.device, dtype=torch.long).clone()
        if "generator" in state:
            # set_state takes a CPU ByteTensor, wherever map_location put the checkpoint's
            self._generator.set_state(torch.as_tensor(state["generator"]).cpu())
