"""Export views of a :class:`~pepc_warp.terrains.TerrainGrid`: trimesh, USD stage, PNG preview.

The mesh is Newton's ``Mesh.create_heightfield`` of the grid (the surface triangulated as the
collision heightfield is, plus side walls and a bottom), so its top vertices carry the grid's
exact heights. The USD stage holds that mesh as ``/Terrain/Mesh`` (``UsdGeom.Mesh``, Z up,
metres) and one ``UsdGeom.Xform`` per tile under ``/Terrain/Tiles`` at the tile's spawn origin,
with attributes ``pepc:type`` (string), ``pepc:difficulty`` (float), ``pepc:origin`` (float3,
world) and ``pepc:row`` / ``pepc:col`` (int), and its parameters as ``customData``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import trimesh

    from .grid import TerrainGrid

__all__ = ["grid_to_png", "grid_to_trimesh", "grid_to_usd", "mesh_arrays"]


def mesh_arrays(grid: TerrainGrid, *, thickness: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float32 and triangles (F, 3) int32 of the watertight grid mesh.

    The first ``nx * ny`` vertices are the surface, vertex ``ix * ny + iy`` at grid ``[iy, ix]``.
    """
    import newton  # noqa: PLC0415

    if not thickness > 0.0:
        raise ValueError(f"thickness must be positive, got {thickness}")
    xmin, xmax, ymin, ymax = grid.extent
    mesh = newton.Mesh.create_heightfield(
        heightfield=grid.heights.T,  # Newton's helper is indexed [ix, iy]
        extent_x=xmax - xmin,
        extent_y=ymax - ymin,
        center_x=0.5 * (xmin + xmax),
        center_y=0.5 * (ymin + ymax),
        ground_z=float(grid.heights.min()) - thickness,
        compute_inertia=False,
    )
    return mesh.vertices, mesh.indices.reshape(-1, 3)


def grid_to_trimesh(grid: TerrainGrid, *, thickness: float = 1.0) -> trimesh.Trimesh:
    """Watertight :class:`trimesh.Trimesh` of the grid (see :func:`mesh_arrays`)."""
    import trimesh  # noqa: PLC0415

    vertices, faces = mesh_arrays(grid, thickness=thickness)
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)


def grid_to_usd(grid: TerrainGrid, path: str | Path, *, thickness: float = 1.0) -> Path:
    """Write the grid as a USD stage to ``path`` (``.usda`` text, ``.usd``/``.usdc`` binary)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt  # noqa: PLC0415

    path = Path(path)
    if path.suffix not in (".usd", ".usda", ".usdc"):
        raise ValueError(f"USD path must end in .usd, .usda or .usdc, got {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    vertices, faces = mesh_arrays(grid, thickness=thickness)

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Terrain")
    stage.SetDefaultPrim(root.GetPrim())
    root.GetPrim().SetCustomDataByKey("pepc:cell_size", grid.cell_size)
    root.GetPrim().SetCustomDataByKey("pepc:tile_size", grid.tile_size)
    root.GetPrim().SetCustomDataByKey("pepc:border", grid.border)
    root.GetPrim().SetCustomDataByKey("pepc:grid_shape", Gf.Vec2i(grid.num_rows, grid.num_cols))

    mesh = UsdGeom.Mesh.Define(stage, "/Terrain/Mesh")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(vertices, dtype=np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces.ravel())))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))

    UsdGeom.Scope.Define(stage, "/Terrain/Tiles")
    for i in range(grid.num_rows):
        for j in range(grid.num_cols):
            meta = grid.tile_metadata(i, j)
            tile = UsdGeom.Xform.Define(stage, f"/Terrain/Tiles/tile_{i}_{j}")
            tile.AddTranslateOp().Set(Gf.Vec3d(*meta["origin"]))
            prim = tile.GetPrim()
            prim.CreateAttribute("pepc:type", Sdf.ValueTypeNames.String).Set(meta["type"])
            prim.CreateAttribute("pepc:difficulty", Sdf.ValueTypeNames.Float).Set(meta["difficulty"])
            prim.CreateAttribute("pepc:origin", Sdf.ValueTypeNames.Float3).Set(Gf.Vec3f(*meta["origin"]))
            prim.CreateAttribute("pepc:row", Sdf.ValueTypeNames.Int).Set(i)
            prim.CreateAttribute("pepc:col", Sdf.ValueTypeNames.Int).Set(j)
            for key, value in meta["params"].items():
                prim.SetCustomDataByKey(f"pepc:{key}", value)
    stage.GetRootLayer().Save()
    return path


def _param_label(params: dict) -> str:
    """Short label of a tile's main parameter for the preview."""
    for key, fmt in (
        ("step_height", "step {:.2f} m"),
        ("slope", "slope {:.2f}"),
        ("obstacle_height", "obstacles {:.2f} m"),
        ("noise", "noise {:.2f} m"),
    ):
        if key in params:
            return fmt.format(params[key])
    return ""


def grid_to_png(grid: TerrainGrid, path: str | Path, *, max_pixels: int = 4000) -> Path:
    """Write a height-map preview of the grid to ``path`` (tile outlines, type and difficulty labels)."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # noqa: PLC0415

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    heights = grid.heights
    stride = max(1, int(np.ceil(max(heights.shape) / max_pixels)))
    xmin, xmax, ymin, ymax = grid.extent
    aspect = (xmax - xmin) / max(ymax - ymin, 1e-9)
    fig, ax = plt.subplots(figsize=(min(16.0, 4.0 + 8.0 * aspect), 8.0), dpi=120)
    image = ax.imshow(
        heights[::stride, ::stride],
        origin="lower",
        extent=(xmin, xmax, ymin, ymax),
        cmap="terrain",
        interpolation="nearest",
    )
    fig.colorbar(image, ax=ax, label="height [m]")
    corners = grid.tile_corners()
    small = grid.num_rows * grid.num_cols > 60
    for i in range(grid.num_rows):
        for j in range(grid.num_cols):
            x, y = corners[i, j]
            ax.add_patch(plt.Rectangle((x, y), grid.tile_size, grid.tile_size, fill=False, lw=0.4, ec="k", alpha=0.6))
            label = f"{grid.tile_types[i, j]}\n{_param_label(grid.tile_configs[i][j].params)}"
            ax.text(
                x + 0.5 * grid.tile_size,
                y + 0.5 * grid.tile_size,
                label,
                ha="center",
                va="center",
                fontsize=3 if small else 7,
            )
    ax.set_xlabel("x [m] (difficulty rows)")
    ax.set_ylabel("y [m] (type columns)")
    ax.set_title(f"terrain {grid.num_rows} x {grid.num_cols} tiles, cell {grid.cell_size} m")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
