"""Height generators of one tile, on its vertex grid (NumPy).

A tile of ``n`` cells per side has ``(n + 1) x (n + 1)`` vertices, indexed ``[iy, ix]`` (rows
along y, as :class:`newton.Heightfield` and MuJoCo store them); vertex ``(iy, ix)`` sits at
``(ix, iy) * cell_size`` from the tile corner. The outer ring of every pyramid type is at height
0, so neighbouring tiles meet without a seam. Heights are float64 here; exact parameters
(step height, slope) are multiples of the requested value.

Newton's ``Mesh.create_terrain`` builds triangle meshes (no slopes, no inverted stairs), which
cannot be collided right under MuJoCo's contacts, so the grid types are generated here.
"""

from __future__ import annotations

import numpy as np

from .config import TerrainConfig

__all__ = ["generate_tile", "ring_distance", "stair_tread_cells"]


def ring_distance(n: int) -> np.ndarray:
    """Distance of each vertex of an ``n``-cell tile to the tile edge, in cells (Chebyshev rings)."""
    k = np.arange(n + 1)
    d1 = np.minimum(k, n - k)
    return np.minimum(d1[:, None], d1[None, :])


def stair_tread_cells(cfg: TerrainConfig, cell_size: float) -> int:
    """Tread depth in whole cells (at least 2)."""
    return max(2, int(round(cfg.step_width / cell_size)))


def _platform_half_gap(n: int, platform_size: float, cell_size: float) -> int:
    """Cells from the tile edge to the central platform's edge."""
    platform = int(round(platform_size / cell_size))
    return max(0, (n - platform) // 2)


def _pyramid_slope(n: int, cell_size: float, cfg: TerrainConfig, sign: float) -> np.ndarray:
    edge = _platform_half_gap(n, cfg.platform_size, cell_size)
    d = np.minimum(ring_distance(n), edge)
    return sign * cfg.slope * cell_size * d


def _pyramid_stairs(n: int, cell_size: float, cfg: TerrainConfig, sign: float) -> np.ndarray:
    tread = stair_tread_cells(cfg, cell_size)
    edge = _platform_half_gap(n, cfg.platform_size, cell_size)
    num_steps = edge // tread  # the central platform stays at least platform_size wide
    level = np.minimum(ring_distance(n) // tread, num_steps)
    return sign * cfg.step_height * level


def _uniform_noise(n: int, cell_size: float, cfg: TerrainConfig, rng: np.random.Generator) -> np.ndarray:
    """legged_gym's random_uniform_terrain: quantized uniform heights on a coarse grid, linearly
    interpolated to the vertices."""
    size = n * cell_size
    coarse = max(2, int(round(size / cfg.noise_scale)) + 1)
    if cfg.noise_step > 0.0:
        levels = np.arange(-cfg.noise, cfg.noise + 0.5 * cfg.noise_step, cfg.noise_step)
        samples = rng.choice(levels, size=(coarse, coarse))
    else:
        samples = rng.uniform(-cfg.noise, cfg.noise, size=(coarse, coarse))
    xc = np.linspace(0.0, size, coarse)
    xv = np.arange(n + 1) * cell_size
    rows = np.stack([np.interp(xv, xc, row) for row in samples])  # (coarse, n + 1)
    return np.stack([np.interp(xv, xc, col) for col in rows.T], axis=1)  # (n + 1, n + 1)


def _discrete_obstacles(n: int, cell_size: float, cfg: TerrainConfig, rng: np.random.Generator) -> np.ndarray:
    """legged_gym's discrete_obstacles_terrain: rectangles of height +-h or +-h/2, flat platform."""
    heights = np.zeros((n + 1, n + 1))
    lo = max(1, int(round(cfg.obstacle_min_size / cell_size)))
    hi = max(lo, int(round(cfg.obstacle_max_size / cell_size)))
    h = cfg.obstacle_height
    choices = np.array([-h, -h / 2.0, h / 2.0, h])
    for _ in range(cfg.num_obstacles):
        wx, wy = rng.integers(lo, hi + 1, size=2)
        x0 = rng.integers(0, max(1, n - wx + 1))
        y0 = rng.integers(0, max(1, n - wy + 1))
        heights[y0 : y0 + wy + 1, x0 : x0 + wx + 1] = rng.choice(choices)
    edge = _platform_half_gap(n, cfg.platform_size, cell_size)
    heights[edge : n + 1 - edge, edge : n + 1 - edge] = 0.0
    return heights


def generate_tile(cfg: TerrainConfig, n: int, cell_size: float, rng: np.random.Generator) -> np.ndarray:
    """Heights [m] of one tile, shape ``(n + 1, n + 1)`` float64, indexed ``[iy, ix]``.

    Args:
        cfg: The tile config (resolved here if it still has ``None`` parameters).
        n: Cells per tile side.
        cell_size: Grid spacing [m].
        rng: Source of the random types' randomness.
    """
    cfg = cfg.resolved()
    t = cfg.type
    if t == "flat":
        return np.zeros((n + 1, n + 1))
    if t == "slope_up":
        return _pyramid_slope(n, cell_size, cfg, -1.0)
    if t == "slope_down":
        return _pyramid_slope(n, cell_size, cfg, 1.0)
    if t == "rough_slope":
        return _pyramid_slope(n, cell_size, cfg, 1.0) + _uniform_noise(n, cell_size, cfg, rng)
    if t == "random_rough":
        return _uniform_noise(n, cell_size, cfg, rng)
    if t == "stairs_up":
        return _pyramid_stairs(n, cell_size, cfg, -1.0)
    if t == "stairs_down":
        return _pyramid_stairs(n, cell_size, cfg, 1.0)
    if t == "discrete_obstacles":
        return _discrete_obstacles(n, cell_size, cfg, rng)
    raise ValueError(f"unknown terrain type {t!r}")  # unreachable: TerrainConfig validates
