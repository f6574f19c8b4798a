"""Terrain configs and tile geometry: validation, schedule, exact step heights and slopes in the
grid and in the mesh, watertight meshes, spawn points, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pepc_warp.terrains import (
    EVAL_TERRAINS,
    TERRAIN_TYPES,
    TerrainConfig,
    TerrainGrid,
    TerrainGridConfig,
    eval_grid_config,
    eval_terrain_config,
    interpolate_heights,
)

CELL = 0.05


def _tile(cfg: TerrainConfig, **kwargs) -> TerrainGrid:
    kwargs.setdefault("cell_size", CELL)  # the exact-geometry checks below are written for 5 cm cells
    return TerrainGrid.from_tile(cfg, border=0.5, **kwargs)


def _centre_row(grid: TerrainGrid) -> np.ndarray:
    """Heights along x through the tile centre."""
    iy = int(round((grid.tile_origins[0, 0, 1] - grid.origin[1]) / grid.cell_size))
    return grid.heights[iy].astype(np.float64)


def _top_vertices(grid: TerrainGrid, mesh) -> np.ndarray:
    ny, nx = grid.shape
    return np.asarray(mesh.vertices[: nx * ny])


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"type": "stairz"}, r"type='stairz' is unknown: allowed \['flat'"),
        ({"type": "stairs_up", "step_height": 0.5}, r"step_height=0.5 is out of range: allowed \[0.0, 0.3\]"),
        ({"type": "slope_up", "slope": -0.1}, r"slope=-0.1 is out of range"),
        ({"type": "flat", "difficulty": 1.5}, r"difficulty=1.5 is out of range: allowed \[0.0, 1.0\]"),
        ({"type": "stairs_up", "slope": 0.2}, r"slope does not apply to type 'stairs_up'"),
        ({"type": "slope_up", "step_height": float("nan")}, r"step_height does not apply"),
        ({"type": "stairs_down", "step_height": float("nan")}, r"step_height must be a finite number"),
        ({"type": "discrete_obstacles", "obstacle_min_size": 3.0}, r"must not exceed obstacle_max_size"),
    ],
)
def test_config_errors_name_field_and_allowed_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TerrainConfig(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"tile_size": 8.02}, r"tile_size=8.02 is not a whole number of cells"),
        ({"num_rows": 0}, r"num_rows must be an int in \[1, 1000\]"),
        ({"cell_size": 2.0}, r"cell_size=2.0 is out of range"),
        ({"proportions": (("ramps", 1.0),)}, r"proportions entry \('ramps', 1.0\)"),
        ({"num_cols": 2, "tiles": (TerrainConfig(),)}, r"tiles has 1 configs, expected num_cols=2"),
    ],
)
def test_grid_config_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TerrainGridConfig(**kwargs)


def test_difficulty_schedule():
    assert TerrainConfig("stairs_up", difficulty=0.0).resolved().step_height == pytest.approx(0.05)
    assert TerrainConfig("stairs_down", difficulty=1.0).resolved().step_height == pytest.approx(0.23)
    assert TerrainConfig("slope_up", difficulty=0.5).resolved().slope == pytest.approx(0.2)
    assert TerrainConfig("discrete_obstacles", difficulty=1.0).resolved().obstacle_height == pytest.approx(0.25)
    assert TerrainConfig("rough_slope", difficulty=1.0).resolved().noise == pytest.approx(0.05)
    # explicit parameters win over the difficulty
    assert TerrainConfig("stairs_up", difficulty=1.0, step_height=0.14).resolved().step_height == 0.14


def test_grid_rows_are_difficulty_and_columns_follow_legged_gym_proportions():
    cfg = TerrainGridConfig()
    assert [cfg.row_difficulty(i) for i in (0, 9)] == [0.0, 1.0]
    types = cfg.column_types()
    counts = {t: types.count(t) for t in set(types)}
    assert counts == {
        "slope_up": 1,
        "slope_down": 1,
        "rough_slope": 2,
        "stairs_up": 7,
        "stairs_down": 5,
        "discrete_obstacles": 4,
    }
    steps = [cfg.tile_config(i, types.index("stairs_up")).step_height for i in range(cfg.num_rows)]
    assert steps[0] == pytest.approx(0.05) and steps[-1] == pytest.approx(0.23)
    assert np.all(np.diff(steps) > 0)


def test_eval_presets():
    assert set(EVAL_TERRAINS) == {"flat", "slopes", "rough", "stairs_12", "stairs_14", "stairs_16"}
    assert [eval_terrain_config(f"stairs_{h}").step_height for h in (12, 14, 16)] == [0.12, 0.14, 0.16]
    with pytest.raises(ValueError, match=r"unknown evaluation terrain 'stairs_99'"):
        eval_terrain_config("stairs_99")
    cfg = eval_grid_config("stairs_14", num_rows=3, num_cols=2, tile_size=4.0)
    assert all(cfg.tile_config(i, j).step_height == 0.14 for i in range(3) for j in range(2))


# ---------------------------------------------------------------- exact geometry
@pytest.mark.parametrize("step", [0.05, 0.12, 0.14, 0.16, 0.23])
@pytest.mark.parametrize("kind", ["stairs_up", "stairs_down"])
def test_stairs_step_heights_exact_in_grid_and_mesh(kind, step):
    grid = _tile(TerrainConfig(kind, step_height=step))
    sign = 1.0 if kind == "stairs_down" else -1.0
    row = _centre_row(grid)
    risers = np.diff(row)[np.abs(np.diff(row)) > 1e-6]
    # every riser is exactly one step, up towards the centre on a hill and down into a pit
    np.testing.assert_allclose(np.abs(risers), step, atol=1e-6)
    assert len(risers) == 16  # 8 steps each side: (8 m - 3 m platform) / 2 / 0.30 m treads
    # tread depth: 0.31 m rounded to whole 5 cm cells
    edges = np.nonzero(np.abs(np.diff(row)) > 1e-6)[0]
    np.testing.assert_allclose(np.diff(edges[:8]) * CELL, 0.30, atol=1e-9)
    assert grid.tile_metadata(0, 0)["params"]["step_width"] == pytest.approx(0.30)
    # every vertex height is a whole number of steps, the centre 8 steps from the edge
    levels = grid.heights / step
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-5)
    assert grid.tile_origins[0, 0, 2] == pytest.approx(sign * 8 * step, abs=1e-6)
    # the mesh carries the same heights
    top = _top_vertices(grid, grid.to_trimesh())
    z_levels = np.unique(np.round(top[:, 2] / step, 4))
    np.testing.assert_allclose(z_levels, np.sort(sign * np.arange(9)))
    np.testing.assert_allclose(np.sort(top[:, 2]), np.sort(grid.heights.ravel()), atol=0)


@pytest.mark.parametrize("slope", [0.1, 0.3, 0.4])
@pytest.mark.parametrize("kind", ["slope_up", "slope_down"])
def test_slopes_exact_in_grid_and_mesh(kind, slope):
    grid = _tile(TerrainConfig(kind, slope=slope))
    sign = 1.0 if kind == "slope_down" else -1.0
    row = _centre_row(grid)
    x = grid.vertex_xy()[0]
    centre = grid.tile_origins[0, 0, 0]
    flank = (x[:-1] > 0.05) & (x[1:] < centre - 1.5 - 0.05)  # left flank, rising to the platform
    np.testing.assert_allclose(np.diff(row)[flank] / CELL, sign * slope, atol=2e-5)
    np.testing.assert_allclose(grid.tile_origins[0, 0, 2], sign * slope * 2.5, atol=1e-5)
    # mesh faces on the flank (away from the pyramid's diagonals) incline by exactly the slope
    mesh = grid.to_trimesh()
    c = mesh.triangles_center
    on_flank = (np.abs(c[:, 1] - centre) < 1.0) & (c[:, 0] > 0.1) & (c[:, 0] < centre - 1.6)
    on_flank &= mesh.face_normals[:, 2] > 0.5
    n = mesh.face_normals[on_flank]
    assert len(n) > 100
    np.testing.assert_allclose(-n[:, 0] / n[:, 2], sign * slope, atol=1e-4)
    np.testing.assert_allclose(n[:, 1], 0.0, atol=1e-5)


def test_rough_and_obstacles_stay_in_range():
    rough = _tile(TerrainConfig("random_rough", noise=0.05))
    assert np.abs(rough.heights).max() <= 0.05 + 1e-6 and rough.heights.std() > 0.01
    obstacles = _tile(TerrainConfig("discrete_obstacles", obstacle_height=0.2))
    values = np.unique(obstacles.heights)
    np.testing.assert_allclose(values, [-0.2, -0.1, 0.0, 0.1, 0.2], atol=1e-7)
    # the 3 m spawn platform is flat
    ox, oy, oz = obstacles.tile_origins[0, 0]
    xy = np.stack(np.meshgrid(np.linspace(ox - 1.4, ox + 1.4, 15), np.linspace(oy - 1.4, oy + 1.4, 15)), -1)
    np.testing.assert_array_equal(obstacles.height_at(xy), 0.0)
    rough_slope = _tile(TerrainConfig("rough_slope", slope=0.2))
    assert rough_slope.heights.max() > 0.4


@pytest.mark.parametrize("kind", TERRAIN_TYPES)
def test_meshes_are_watertight(kind):
    grid = _tile(TerrainConfig(kind, difficulty=0.7), tile_size=4.0)
    mesh = grid.to_trimesh()
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0.0
    ny, nx = grid.shape
    assert len(mesh.vertices) == 2 * nx * ny


def test_grid_layout_spawn_points_and_determinism():
    mix = (("stairs_up", 1.0), ("random_rough", 1.0), ("discrete_obstacles", 2.0))
    cfg = TerrainGridConfig(num_rows=3, num_cols=4, tile_size=4.0, border=1.0, cell_size=0.1, proportions=mix, seed=7)
    grid = TerrainGrid.from_config(cfg)
    assert grid.shape == (4 * 40 + 21, 3 * 40 + 21)
    assert grid.extent == pytest.approx((-1.0, 13.0, -1.0, 17.0))
    assert grid.tile_origins.shape == (3, 4, 3)
    np.testing.assert_allclose(grid.tile_origins[2, 3, :2], [10.0, 14.0])
    # spawn height: the highest point of the central 2 m square (never below the surface)
    for i in range(3):
        for j in range(4):
            x, y, z = grid.tile_origins[i, j]
            g = np.stack(np.meshgrid(np.arange(x - 1, x + 1.01, 0.1), np.arange(y - 1, y + 1.01, 0.1)), -1)
            assert z == pytest.approx(grid.height_at(g).max(), abs=1e-6)
            if grid.tile_types[i, j] != "random_rough":  # flat spawn platforms
                assert z == pytest.approx(grid.height_at(np.array([x, y])), abs=1e-6)
    assert grid.tile_types.shape == (3, 4) and grid.difficulty[2, 0] == pytest.approx(1.0)
    # the border is flat at 0
    assert np.all(grid.heights[:10] == 0.0) and np.all(grid.heights[:, -10:] == 0.0)
    again = TerrainGrid.from_config(cfg)
    np.testing.assert_array_equal(grid.heights, again.heights)
    assert list(grid.tile_types[0]) == [
        "stairs_up",
        "random_rough",
        "discrete_obstacles",
        "discrete_obstacles",
    ]
    other = TerrainGrid.from_config(dataclasses.replace(cfg, seed=8))
    assert not np.array_equal(grid.heights, other.heights)


def test_height_at_uses_the_heightfield_triangles():
    """One cell, heights h00=0, h10=1, h01=2, h11=0.5: split along (x0, y1)-(x1, y0) as MuJoCo."""
    h = np.array([[0.0, 1.0], [2.0, 0.5]])
    at = lambda x, y: float(interpolate_heights(h, (0.0, 0.0), 1.0, np.array([x, y])))  # noqa: E731
    assert at(0.0, 0.0) == 0.0 and at(1.0, 0.0) == 1.0 and at(0.0, 1.0) == 2.0 and at(1.0, 1.0) == 0.5
    assert at(0.25, 0.25) == pytest.approx(0.25 * 1.0 + 0.25 * 2.0)  # lower triangle (0,0),(1,0),(0,1)
    assert at(0.75, 0.75) == pytest.approx(0.5 + 0.25 * 1.5 + 0.25 * 0.5)  # upper triangle
    assert at(0.5, 0.5) == pytest.approx(1.5)  # on the diagonal: midpoint of h10 and h01
    assert at(-3.0, 0.0) == 0.0 and at(5.0, 5.0) == 0.5  # clamped outside


def test_heightfield_view_matches_grid():
    """The Newton heightfield (normalized data, z range, centred transform) reproduces the grid."""
    newton = pytest.importorskip("newton")
    grid = _tile(TerrainConfig("stairs_down", step_height=0.16), tile_size=4.0)
    hf = grid.heightfield()
    ny, nx = grid.shape
    assert (hf.nrow, hf.ncol) == (ny, nx)
    z = hf.min_z + hf.data * (hf.max_z - hf.min_z)
    np.testing.assert_allclose(z, grid.heights, atol=1e-6)
    centre = np.array(grid.heightfield_xform().p)
    xs, ys = grid.vertex_xy()
    np.testing.assert_allclose(centre[0] + np.linspace(-hf.hx, hf.hx, nx), xs, atol=1e-5)
    np.testing.assert_allclose(centre[1] + np.linspace(-hf.hy, hf.hy, ny), ys, atol=1e-5)
    builder = newton.ModelBuilder()
    (shape,) = grid.add_to_builder(builder)
    assert builder.shape_type[shape] == newton.GeoType.HFIELD and builder.shape_body[shape] == -1
    assert builder.shape_gap[shape] == 0.0
    with pytest.raises(ValueError, match="register_custom_attributes"):
        grid.add_to_builder(newton.ModelBuilder(), base=1.0)  # no MuJoCo attributes to carry it
    mj = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(mj)
    with pytest.raises(ValueError, match="base must be > 0"):
        grid.add_to_builder(mj, base=0.0)
    (shape,) = grid.add_to_builder(mj, base=0.7)
    assert mj.custom_attributes["mujoco:hfield_base"].values[shape] == pytest.approx(0.7)
    flat = TerrainGrid.from_tile(TerrainConfig("flat"), tile_size=2.0).heightfield()
    assert flat.min_z == 0.0 and np.all(flat.data == 0.0)  # a flat field sits at its height


def test_heightfield_chunks_tile_the_same_surface():
    """3 x 3 chunks: every chunk vertex lands on a grid vertex with the grid's height, the chunks
    share their edges, and together they cover every grid vertex."""
    import newton  # noqa: PLC0415

    grid = TerrainGrid.from_config(TerrainGridConfig(num_rows=2, num_cols=3, tile_size=2.0, border=0.5, seed=4))
    xs, ys = grid.vertex_xy()
    ny, nx = grid.heights.shape
    covered = np.zeros((ny, nx), dtype=int)
    parts = grid.heightfield_chunks(3)
    assert len(parts) == 9
    for xform, hf in parts:
        centre = np.array(xform.p)
        cx = centre[0] + np.linspace(-hf.hx, hf.hx, hf.ncol)
        cy = centre[1] + np.linspace(-hf.hy, hf.hy, hf.nrow)
        c = np.rint((cx - xs[0]) / grid.cell_size).astype(int)
        r = np.rint((cy - ys[0]) / grid.cell_size).astype(int)
        np.testing.assert_allclose(xs[c], cx, atol=1e-5)
        np.testing.assert_allclose(ys[r], cy, atol=1e-5)
        z = hf.min_z + np.asarray(hf.data).reshape(hf.nrow, hf.ncol) * (hf.max_z - hf.min_z)
        np.testing.assert_allclose(z, grid.heights[np.ix_(r, c)], atol=1e-6)
        covered[np.ix_(r, c)] += 1
    assert covered.min() >= 1 and covered.max() == 4  # shared edges, shared corners
    builder = newton.ModelBuilder()
    shapes = grid.add_to_builder(builder, chunks=3)
    assert len(shapes) == 9 and all(builder.shape_type[s] == newton.GeoType.HFIELD for s in shapes)
    with pytest.raises(ValueError, match="chunks"):
        grid.heightfield_chunks(0)
