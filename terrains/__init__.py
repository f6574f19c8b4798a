"""Terrains for pepc-warp: tile configs, the curriculum grid and its views, height scan, curriculum.

One height grid is the single source of truth (:class:`TerrainGrid`);
from it come the collision heightfield (:meth:`TerrainGrid.add_to_builder`), a watertight
trimesh, a USD stage and a PNG preview, NumPy height queries and the Warp height scan
(:class:`HeightScanner`).

Typical env wiring (robots at absolute spawn points, so replicate with zero spacing)::

    grid = TerrainGrid.from_config(TerrainGridConfig(seed=seed))   # or eval_grid_config("stairs_14")
    scene.replicate(robot, num_envs, spacing=(0.0, 0.0, 0.0))
    grid.add_to_builder(scene)              # one static heightfield, shared by all worlds
    curriculum = TerrainCurriculum(grid.tile_origins, num_envs, tile_size=grid.tile_size, device=dev)
    scanner = HeightScanner(grid, device=dev)
    # reset: tile centre (+ legged_gym's +-1 m xy jitter) + base height above the spawn point
    origins = curriculum.spawn_origins(env_ids)            # (n, 3), torch
    # critic: 187 heights, legged_gym scaling clip(scan - 0.5, -1, 1) * 5
    scan = scanner(joint_q[:, 0:3], base_quat=joint_q[:, 3:7], out=scan_buf)   # base_z - terrain_z
    ground = scanner.terrain_height(joint_q[:, 0:2])       # terrain under the base, (N,)
    # on reset, before moving the robots:
    curriculum.update(env_ids, walked_xy_distance, cmd_xy_norm * episode_length_s, time_outs)
    checkpoint["terrain_curriculum"] = curriculum.state_dict()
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
