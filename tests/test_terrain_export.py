"""Terrain exports: USD round trip through pxr (vertex count, bounds, per-tile metadata), the PNG
preview, and the export_terrain.py command line."""

from __future__ import annotations

import numpy as np
import pytest

from pepc_warp.terrains import TerrainGrid, TerrainGridConfig

from _scripts import load

Usd = pytest.importorskip("pxr.Usd")
UsdGeom = pytest.importorskip("pxr.UsdGeom")

SCRIPT = "scripts/export_terrain.py"


@pytest.fixture(scope="module")
def small_grid() -> TerrainGrid:
    mix = (("stairs_up", 1.0), ("slope_down", 1.0), ("discrete_obstacles", 1.0))
    cfg = TerrainGridConfig(num_rows=2, num_cols=3, tile_size=4.0, border=1.0, cell_size=0.1, proportions=mix)
    return TerrainGrid.from_config(cfg)


def _script():
    return load(SCRIPT)


@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_usd_round_trip(small_grid, tmp_path, suffix):
    path = small_grid.to_usd(tmp_path / f"terrain{suffix}")
    mesh = small_grid.to_trimesh()
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    usd_mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Terrain/Mesh"))
    points = np.asarray(usd_mesh.GetPointsAttr().Get())
    indices = np.asarray(usd_mesh.GetFaceVertexIndicesAttr().Get())
    assert len(points) == len(mesh.vertices)
    assert len(indices) == 3 * len(mesh.faces) and set(usd_mesh.GetFaceVertexCountsAttr().Get()) == {3}
    np.testing.assert_allclose(points.min(axis=0), mesh.bounds[0], atol=1e-6)
    np.testing.assert_allclose(points.max(axis=0), mesh.bounds[1], atol=1e-6)
    np.testing.assert_allclose(np.asarray(usd_mesh.GetExtentAttr().Get()), mesh.bounds, atol=1e-6)
    np.testing.assert_array_equal(indices.reshape(-1, 3), mesh.faces)
    # the surface vertices carry the grid heights exactly
    ny, nx = small_grid.shape
    np.testing.assert_array_equal(np.sort(points[: nx * ny, 2]), np.sort(small_grid.heights.ravel()))
    # per-tile metadata
    for i in range(small_grid.num_rows):
        for j in range(small_grid.num_cols):
            prim = stage.GetPrimAtPath(f"/Terrain/Tiles/tile_{i}_{j}")
            assert prim.GetAttribute("pepc:type").Get() == small_grid.tile_types[i, j]
            assert prim.GetAttribute("pepc:difficulty").Get() == pytest.approx(small_grid.difficulty[i, j])
            np.testing.assert_allclose(prim.GetAttribute("pepc:origin").Get(), small_grid.tile_origins[i, j], atol=1e-6)
    stairs = stage.GetPrimAtPath("/Terrain/Tiles/tile_1_0").GetCustomData()["pepc"]
    assert stairs["step_height"] == pytest.approx(0.23) and stairs["step_width"] == pytest.approx(0.3)


def test_png_preview(small_grid, tmp_path):
    path = small_grid.to_png(tmp_path / "preview.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image

    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and min(image.shape[:2]) > 200
    assert image[..., :3].std() > 0.05  # not blank


def test_bad_usd_suffix(small_grid, tmp_path):
    with pytest.raises(ValueError, match=r"must end in .usd, .usda or .usdc"):
        small_grid.to_usd(tmp_path / "terrain.obj")


def test_cli_tile_writes_usd_and_png(tmp_path, capsys):
    out = tmp_path / "stairs.usda"
    assert _script().main(["--type", "stairs", "--step-height", "0.14", "--tile-size", "4", "--out", str(out)]) == 0
    assert out.exists() and out.with_suffix(".png").exists()
    stage = Usd.Stage.Open(str(out))
    tile = stage.GetPrimAtPath("/Terrain/Tiles/tile_0_0")
    assert tile.GetAttribute("pepc:type").Get() == "stairs_up"
    assert tile.GetCustomData()["pepc"]["step_height"] == pytest.approx(0.14)
    assert "stairs_up" in capsys.readouterr().out


def test_cli_grid_and_mesh(tmp_path):
    out = tmp_path / "grid.usdc"
    args = [
        "--grid",
        "--rows",
        "2",
        "--cols",
        "5",
        "--tile-size",
        "2",
        "--cell-size",
        "0.1",
        "--border",
        "0.5",
    ]
    assert _script().main([*args, "--out", str(out), "--mesh", str(tmp_path / "grid.stl")]) == 0
    stage = Usd.Stage.Open(str(out))
    assert len(list(stage.GetPrimAtPath("/Terrain/Tiles").GetChildren())) == 10
    import trimesh

    assert trimesh.load(tmp_path / "grid.stl").is_watertight


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--type", "slope", "--step-height", "0.14"], "step_height does not apply to type 'slope_up'"),
        (["--type", "stairs", "--step-height", "0.5"], "step_height=0.5 is out of range"),
        (["--grid", "--slope", "0.2"], "--slope apply to one tile"),
        (["--type", "flat", "--out-format"], "unrecognized arguments"),
    ],
)
def test_cli_errors_are_clear(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as exit_info:
        _script().main([*argv, "--out", str(tmp_path / "x.usda")])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_cli_rejects_non_usd_output(tmp_path, capsys):
    with pytest.raises(SystemExit):
        _script().main(["--type", "flat", "--out", str(tmp_path / "x.obj")])
    assert "--out must end in .usd" in capsys.readouterr().err
