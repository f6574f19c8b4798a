"""The terrain grid: one height grid, the single source of truth, and its views.

:class:`TerrainGrid` holds the heights of the whole curriculum grid (tiles and border) on a
regular vertex grid and hands out the views: a Newton heightfield for collision
(:meth:`TerrainGrid.add_to_builder`), a watertight :class:`trimesh.Trimesh`, a USD stage, a PNG
preview (:mod:`pepc_warp.terrains.export`), NumPy height queries (:meth:`TerrainGrid.height_at`)
and the Warp height scanner (:class:`pepc_warp.terrains.HeightScanner`).

Surface between vertices: every cell is split into two triangles along the diagonal from
``(x0, y1)`` to ``(x1, y0)``, the triangulation MuJoCo's heightfield collision and Newton's
``Mesh.create_heightfield`` use, so collision, mesh, height queries and the scan see the same
surface.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .config import TerrainConfig, TerrainGridConfig
from .generators import generate_tile, stair_tread_cells

if TYPE_CHECKING:
    import newton
    import trimesh
    import warp as wp

__all__ = ["TerrainGrid", "interpolate_heights"]


def interpolate_heights(
    heights: np.ndarray, origin: tuple[float, float], cell_size: float, xy: np.ndarray
) -> np.ndarray:
    """Surface height [m] under world points ``xy`` (shape (..., 2)) -> shape (...), float64.

    ``heights`` is indexed ``[iy, ix]`` with vertex ``(iy, ix)`` at
    ``origin + (ix, iy) * cell_size``. Points outside the grid take the height of the nearest
    edge. This is the NumPy reference of the Warp height scanner.
    """
    h = np.asarray(heights)
    ny, nx = h.shape
    xy = np.asarray(xy, dtype=np.float64)
    u = np.clip((xy[..., 0] - origin[0]) / cell_size, 0.0, nx - 1.0)
    v = np.clip((xy[..., 1] - origin[1]) / cell_size, 0.0, ny - 1.0)
    ix = np.minimum(np.floor(u).astype(np.int64), nx - 2)
    iy = np.minimum(np.floor(v).astype(np.int64), ny - 2)
    fu, fv = u - ix, v - iy
    h00, h10 = h[iy, ix].astype(np.float64), h[iy, ix + 1].astype(np.float64)
    h01, h11 = h[iy + 1, ix].astype(np.float64), h[iy + 1, ix + 1].astype(np.float64)
    lower = h00 + fu * (h10 - h00) + fv * (h01 - h00)
    upper = h11 + (1.0 - fu) * (h01 - h11) + (1.0 - fv) * (h10 - h11)
    return np.where(fu + fv <= 1.0, lower, upper)


class TerrainGrid:
    """Heights of a grid of terrain tiles and its views (collision, mesh, USD, PNG, queries).

    Build one with :meth:`from_config` (a curriculum or evaluation grid) or :meth:`from_tile`
    (a single tile, for tests and export).
    """

    def __init__(
        self,
        heights: np.ndarray,
        cell_size: float,
        origin: tuple[float, float],
        tile_configs: list[list[TerrainConfig]],
        tile_size: float,
        border: float,
        *,
        spawn_window: float = 2.0,
    ):
        self.heights: np.ndarray = np.ascontiguousarray(heights, dtype=np.float32)
        """Vertex heights [m], shape (ny, nx) float32, indexed ``[iy, ix]`` (rows along y)."""
        self.cell_size: float = float(cell_size)
        """Vertex spacing [m]."""
        self.origin: tuple[float, float] = (float(origin[0]), float(origin[1]))
        """World xy [m] of vertex ``[0, 0]`` (the grid corner, border included)."""
        self.tile_configs: list[list[TerrainConfig]] = tile_configs
        """Resolved config of each tile, ``[row][col]``."""
        self.tile_size: float = float(tile_size)
        """Tile side [m]."""
        self.border: float = float(border)
        """Width of the flat border [m]."""
        self.num_rows: int = len(tile_configs)
        """Difficulty levels (tiles along x)."""
        self.num_cols: int = len(tile_configs[0])
        """Type columns (tiles along y)."""
        self.tile_types: np.ndarray = np.array([[c.type for c in row] for row in tile_configs], dtype=object)
        """Type name of each tile, shape (num_rows, num_cols)."""
        self.difficulty: np.ndarray = np.array([[c.difficulty for c in row] for row in tile_configs], dtype=np.float32)
        """Difficulty of each tile in [0, 1], shape (num_rows, num_cols)."""
        self.spawn_window: float = float(spawn_window)
        """Side of the square at each tile centre whose highest point sets the spawn height [m]."""
        centres = self.tile_corners() + 0.5 * self.tile_size
        xs, ys = self.vertex_xy()
        z = np.array([[self._window_max(c, xs, ys) for c in row] for row in centres]).reshape(centres.shape[:2])
        self.tile_origins: np.ndarray = np.concatenate([centres, z[..., None]], axis=-1).astype(np.float32)
        """Spawn points [m], shape (num_rows, num_cols, 3): the tile centres, at the height of the
        highest terrain point within :attr:`spawn_window` of them (legged_gym's rule: 2 m), so a
        base placed ``h`` above it never starts with a foot in the ground. On the flat platforms
        of the pyramid and obstacle tiles this is the surface height at the centre."""

    def _window_max(self, centre: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> float:
        """Highest vertex within the spawn window around ``centre`` (the centre's height if none)."""
        half = 0.5 * self.spawn_window + 1e-6
        ix = np.nonzero(np.abs(xs - centre[0]) <= half)[0]
        iy = np.nonzero(np.abs(ys - centre[1]) <= half)[0]
        z = float(self.height_at(np.asarray(centre)))
        if len(ix) and len(iy):
            z = max(z, float(self.heights[iy[0] : iy[-1] + 1, ix[0] : ix[-1] + 1].max()))
        return z

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_config(cls, cfg: TerrainGridConfig, *, progress: bool = False) -> TerrainGrid:
        """Generate the grid described by ``cfg`` (deterministic in ``cfg.seed``).

        Args:
            cfg: The grid config.
            progress: Show a tqdm progress bar over the tiles.
        """
        n, b = cfg.tile_cells, cfg.border_cells
        nx = cfg.num_rows * n + 2 * b + 1
        ny = cfg.num_cols * n + 2 * b + 1
        heights = np.zeros((ny, nx), dtype=np.float64)
        configs = [[cfg.tile_config(i, j) for j in range(cfg.num_cols)] for i in range(cfg.num_rows)]
        tiles: Iterable[tuple[int, int]] = [(i, j) for i in range(cfg.num_rows) for j in range(cfg.num_cols)]
        if progress:
            from tqdm import tqdm  # noqa: PLC0415

            tiles = tqdm(tiles, desc="terrain tiles", unit="tile")
        for i, j in tiles:
            rng = np.random.default_rng([cfg.seed, i, j])
            tile = generate_tile(configs[i][j], n, cfg.cell_size, rng)
            x0, y0 = b + i * n, b + j * n
            # A tile owns its first n vertices per side; the shared edge vertex belongs to the next
            # tile (pyramid types are at 0 there), the last tile's to the border (flat at 0).
            heights[y0 : y0 + n, x0 : x0 + n] = tile[:n, :n]
        if cfg.origin is None:
            origin = (-cfg.border, -cfg.border)
        else:
            origin = cfg.origin
        return cls(heights, cfg.cell_size, origin, configs, cfg.tile_size, cfg.border)

    @classmethod
    def from_tile(
        cls,
        tile: TerrainConfig,
        *,
        tile_size: float = 8.0,
        border: float = 1.0,
        cell_size: float = 0.1,
        seed: int = 0,
        origin: tuple[float, float] | None = None,
    ) -> TerrainGrid:
        """A 1 x 1 grid of the tile ``tile`` (parameters as given, difficulty kept)."""
        cfg = TerrainGridConfig(
            num_rows=1,
            num_cols=1,
            tile_size=tile_size,
            border=border,
            cell_size=cell_size,
            tiles=(tile,),
            difficulty_by_row=False,
            seed=seed,
            origin=origin,
        )
        return cls.from_config(cfg)

    # ------------------------------------------------------------------ geometry
    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) vertex counts."""
        return self.heights.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """World bounds (xmin, xmax, ymin, ymax) [m]."""
        ny, nx = self.heights.shape
        x0, y0 = self.origin
        return (x0, x0 + (nx - 1) * self.cell_size, y0, y0 + (ny - 1) * self.cell_size)

    def vertex_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """World x (nx,) and y (ny,) of the vertex columns and rows [m]."""
        ny, nx = self.heights.shape
        return (
            self.origin[0] + np.arange(nx) * self.cell_size,
            self.origin[1] + np.arange(ny) * self.cell_size,
        )

    def tile_corners(self) -> np.ndarray:
        """World xy [m] of each tile's lower corner, shape (num_rows, num_cols, 2)."""
        i = np.arange(self.num_rows, dtype=np.float64)[:, None]
        j = np.arange(self.num_cols, dtype=np.float64)[None, :]
        x = self.origin[0] + self.border + i * self.tile_size + 0.0 * j
        y = self.origin[1] + self.border + j * self.tile_size + 0.0 * i
        return np.stack([x, y], axis=-1)

    def tile_slice(self, row: int, col: int) -> tuple[slice, slice]:
        """Index slices ``(iy, ix)`` of the ``(n + 1) x (n + 1)`` vertices of tile ``(row, col)``."""
        n = int(round(self.tile_size / self.cell_size))
        b = int(round(self.border / self.cell_size))
        x0, y0 = b + row * n, b + col * n
        return slice(y0, y0 + n + 1), slice(x0, x0 + n + 1)

    def tile_metadata(self, row: int, col: int) -> dict:
        """Type, difficulty, spawn origin and resolved parameters of tile ``(row, col)``."""
        cfg = self.tile_configs[row][col]
        params = dict(cfg.params)
        if "step_width" in params:
            params["step_width"] = round(stair_tread_cells(cfg, self.cell_size) * self.cell_size, 9)
        return {
            "type": cfg.type,
            "difficulty": float(cfg.difficulty),
            "origin": tuple(float(v) for v in self.tile_origins[row, col]),
            "params": params,
        }

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """Surface height [m] under world points ``xy`` (shape (..., 2)) -> (...), float64."""
        return interpolate_heights(self.heights, self.origin, self.cell_size, xy)

    # ------------------------------------------------------------------ collision
    def heightfield(self) -> newton.Heightfield:
        """The grid as a :class:`newton.Heightfield`, centred on its frame (:meth:`heightfield_xform`)."""
        import newton  # noqa: PLC0415

        ny, nx = self.heights.shape
        lo, hi = float(self.heights.min()), float(self.heights.max())
        if hi <= lo:  # a flat grid: give the field a range so that it sits at lo
            hi = lo + 1e-3
        return newton.Heightfield(
            data=self.heights,
            nrow=ny,
            ncol=nx,
            hx=0.5 * (nx - 1) * self.cell_size,
            hy=0.5 * (ny - 1) * self.cell_size,
            min_z=lo,
            max_z=hi,
        )

    def heightfield_xform(self):
        """World transform of the heightfield shape (its centre)."""
        import warp as wp  # noqa: PLC0415

        xmin, xmax, ymin, ymax = self.extent
        return wp.transform(wp.vec3(0.5 * (xmin + xmax), 0.5 * (ymin + ymax), 0.0), wp.quat_identity())

    def heightfield_chunks(self, chunks: int) -> list[tuple[wp.transform, newton.Heightfield]]:
        """The grid as ``chunks`` x ``chunks`` heightfields (world transform, field) that share
        their edge rows and columns, so together they are the same surface as :meth:`heightfield`."""
        import newton  # noqa: PLC0415
        import warp as wp  # noqa: PLC0415

        ny, nx = self.heights.shape
        if not 1 <= chunks <= min(nx, ny) - 1:
            raise ValueError(f"chunks must be in [1, {min(nx, ny) - 1}] for a {ny} x {nx} grid, got {chunks}")
        if chunks == 1:
            return [(self.heightfield_xform(), self.heightfield())]
        xmin, _, ymin, _ = self.extent
        rows = np.linspace(0, ny - 1, chunks + 1).round().astype(int)
        cols = np.linspace(0, nx - 1, chunks + 1).round().astype(int)
        out = []
        for r0, r1 in zip(rows[:-1], rows[1:], strict=True):
            for c0, c1 in zip(cols[:-1], cols[1:], strict=True):
                h = np.ascontiguousarray(self.heights[r0 : r1 + 1, c0 : c1 + 1])
                lo, hi = float(h.min()), float(h.max())
                if hi <= lo:
                    hi = lo + 1e-3
                field = newton.Heightfield(
                    data=h,
                    nrow=h.shape[0],
                    ncol=h.shape[1],
                    hx=0.5 * (c1 - c0) * self.cell_size,
                    hy=0.5 * (r1 - r0) * self.cell_size,
                    min_z=lo,
                    max_z=hi,
                )
                centre = wp.vec3(xmin + 0.5 * (c0 + c1) * self.cell_size, ymin + 0.5 * (r0 + r1) * self.cell_size, 0.0)
                out.append((wp.transform(centre, wp.quat_identity()), field))
        return out

    def add_to_builder(
        self,
        builder: newton.ModelBuilder,
        cfg: newton.ModelBuilder.ShapeConfig | None = None,
        *,
        label: str = "terrain",
        chunks: int = 1,
        base: float | None = None,
    ) -> list[int]:
        """Add the terrain to ``builder`` as static heightfield shapes; returns their shape indices.

        One shape by default, or ``chunks`` x ``chunks`` shapes (:meth:`heightfield_chunks`).
        Call it on the scene builder after ``scene.replicate(...)``: a static shape added then is
        shared by all worlds. ``cfg`` defaults to a copy of ``builder.default_shape_cfg`` with
        ``gap=0`` (the robot shapes' own gap, ``builder.rigid_gap`` of about 0.01, is enough;
        a large terrain gap fills MuJoCo's 50 heightfield contacts per geom pair with far
        prisms). Collides right under SolverMuJoCo (MuJoCo-Warp heightfield prisms); do not
        collide :meth:`to_trimesh` through MuJoCo contacts, which uses its convex hull.

        ``ModelBuilder.finalize`` then also builds a BVH of the field for Newton's own queries:
        about 20 s on Warp's CPU device for the full 10 x 20 grid at 5 cm (6 M cells).

        ``base`` [m] sets the depth of MuJoCo's solid under the lowest point (``mujoco:hfield_base``;
        the builder needs ``SolverMuJoCo.register_custom_attributes``); ``None`` keeps Newton's
        1e-4, whose prisms at the lowest cells are 0.1 mm thick.
        """
        if cfg is None:
            cfg = dataclasses.replace(builder.default_shape_cfg, gap=0.0)
        extra = None
        if base is not None:
            if not base > 0.0:
                raise ValueError(f"base must be > 0, got {base}")
            if "mujoco:hfield_base" not in builder.custom_attributes:
                raise ValueError("base needs the builder's MuJoCo attributes: call "
                                 "newton.solvers.SolverMuJoCo.register_custom_attributes(builder) first")  # fmt: skip
            extra = {"mujoco:hfield_base": float(base)}
        parts = self.heightfield_chunks(chunks)
        return [
            builder.add_shape_heightfield(
                xform=xform,
                heightfield=field,
                cfg=cfg,
                label=label if len(parts) == 1 else f"{label}_{k}",
                custom_attributes=extra,
            )
            for k, (xform, field) in enumerate(parts)
        ]

    # ------------------------------------------------------------------ exports
    def to_trimesh(self, *, thickness: float = 1.0) -> trimesh.Trimesh:
        """Watertight mesh: the surface, side walls and a bottom ``thickness`` below the lowest point."""
        from .export import grid_to_trimesh  # noqa: PLC0415

        return grid_to_trimesh(self, thickness=thickness)

    def to_usd(self, path: str | Path, *, thickness: float = 1.0) -> Path:
        """Write a USD stage (``UsdGeom.Mesh`` plus per-tile metadata prims) to ``path``."""
        from .export import grid_to_usd  # noqa: PLC0415

        return grid_to_usd(self, path, thickness=thickness)

    def to_png(self, path: str | Path) -> Path:
        """Write a height-map preview (matplotlib, tile outlines and labels) to ``path``."""
        from .export import grid_to_png  # noqa: PLC0415

        return grid_to_png(self, path)
