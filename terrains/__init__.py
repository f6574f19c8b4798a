"""Terrains for pepc-warp: tile configs, the curriculum grid and its views, height scan, curriculum.

One height grid is the single source of truth (:class:`TerrainGrid`, 5 cm cells by default);
from it come the collision heightfield (:meth:`TerrainGrid.add_to_builder`), a watertight
trimesh, a USD stage and a PNG preview, NumPy height queries and the Warp height scan
(:class:`HeightScanner`).

Typical env wiring::

    grid = TerrainGrid.from_config(TerrainGridConfig(seed=seed))
    scene.replicate(robot, num_envs)           # robots first
    grid.add_to_builder(scene)                 # one static heightfield shared by all worlds
    curriculum = TerrainCurriculum(grid.tile_origins, num_envs, tile_size=grid.tile_size)
    scanner = HeightScanner(grid, device=device)
    spawn = curriculum.spawn_origins(env_ids)  # (n, 3) surface points; add base height
    scan = scanner(base_pos, base_quat=base_quat)  # (N, 187): base_z - terrain_z
    curriculum.update(env_ids, walked, commanded, timed_out)
"""

from .config import (
    EVAL_TERRAINS,
    LEGGED_GYM_PROPORTIONS,
    TERRAIN_TYPES,
    TerrainConfig,
    TerrainGridConfig,
    eval_grid_config,
    eval_terrain_config,
)
from .curriculum import TerrainCurriculum
from .grid import TerrainGrid, interpolate_heights
from .height_scan import HeightScanner, height_scan_points, height_scan_reference, yaw_from_quat

__all__ = [
    "EVAL_TERRAINS",
    "LEGGED_GYM_PROPORTIONS",
    "TERRAIN_TYPES",
    "HeightScanner",
    "TerrainConfig",
    "TerrainCurriculum",
    "TerrainGrid",
    "TerrainGridConfig",
    "eval_grid_config",
    "eval_terrain_config",
    "height_scan_points",
    "height_scan_reference",
    "interpolate_heights",
    "yaw_from_quat",
]
