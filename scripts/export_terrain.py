#!/usr/bin/env python
"""Export a terrain tile or the whole curriculum grid as a USD stage and a PNG height map.

Examples::

    python scripts/export_terrain.py --type stairs --step-height 0.14 --out stairs.usda
    python scripts/export_terrain.py --type slope --slope 0.3 --out slope.usda
    python scripts/export_terrain.py --eval stairs_16 --out eval_stairs_16.usda
    python scripts/export_terrain.py --grid --out curriculum.usdc            # 10 x 20 tiles
    python scripts/export_terrain.py --grid --rows 4 --cols 5 --cell-size 0.1 --out small.usda

The PNG goes next to the USD file (same name, ``.png``) unless ``--png`` names another path;
``--mesh`` also writes the watertight trimesh (``.obj``, ``.stl``, ``.ply``, ``.glb``).
The full 10 x 20 grid at 5 cm cells has 6 M surface vertices: write it as binary ``.usdc``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pepc_warp.terrains import (
    EVAL_TERRAINS,
    TERRAIN_TYPES,
    TerrainConfig,
    TerrainGrid,
    TerrainGridConfig,
    eval_terrain_config,
)

ALIASES = {
    "stairs": "stairs_up",
    "slope": "slope_up",
    "rough": "random_rough",
    "obstacles": "discrete_obstacles",
}
"""Short names accepted by ``--type``."""

LARGE_USDA_VERTICES = 2_000_000


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description="Export a pepc-warp terrain (one tile or the curriculum grid) to USD + PNG.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument(
        "--type",
        choices=sorted(set(TERRAIN_TYPES) | set(ALIASES)),
        help="one tile of this type (stairs = stairs_up, slope = slope_up, rough = random_rough, "
        "obstacles = discrete_obstacles)",
    )
    what.add_argument("--eval", choices=sorted(EVAL_TERRAINS), help="one tile of an evaluation terrain")
    what.add_argument("--grid", action="store_true", help="the whole curriculum grid (legged_gym proportions)")
    tile = parser.add_argument_group("tile parameters (default: from --difficulty)")
    tile.add_argument("--difficulty", type=float, default=0.5, help="curriculum difficulty in [0, 1]")
    tile.add_argument("--step-height", type=float, help="stair riser [m]")
    tile.add_argument("--step-width", type=float, help="stair tread [m] (rounded to whole cells)")
    tile.add_argument("--slope", type=float, help="rise over run of the slope types")
    tile.add_argument("--noise", type=float, help="rough noise amplitude [m]")
    tile.add_argument("--obstacle-height", type=float, help="discrete obstacle height [m]")
    grid = parser.add_argument_group("grid")
    grid.add_argument("--rows", type=int, default=10, help="difficulty rows (with --grid)")
    grid.add_argument("--cols", type=int, default=20, help="type columns (with --grid)")
    grid.add_argument("--tile-size", type=float, default=8.0, help="tile side [m]")
    grid.add_argument("--border", type=float, help="flat border [m] (default: 25 for --grid, 1 for a tile)")
    grid.add_argument("--cell-size", type=float, default=0.05, help="height-grid spacing [m]")
    grid.add_argument("--seed", type=int, default=0, help="seed of the random tiles")
    out = parser.add_argument_group("output")
    out.add_argument("--out", type=Path, required=True, help="USD file (.usda text, .usd/.usdc binary)")
    out.add_argument("--png", type=Path, help="PNG preview path (default: --out with .png)")
    out.add_argument("--mesh", type=Path, help="also write the watertight mesh (any trimesh format)")
    out.add_argument("--thickness", type=float, default=1.0, help="mesh depth below the lowest point [m]")
    return parser


def _tile_config(args: argparse.Namespace) -> TerrainConfig:
    if args.eval is not None:
        return eval_terrain_config(args.eval)
    kind = ALIASES.get(args.type, args.type)
    params = {
        "step_height": args.step_height,
        "step_width": args.step_width,
        "slope": args.slope,
        "noise": args.noise,
        "obstacle_height": args.obstacle_height,
    }
    return TerrainConfig(kind, difficulty=args.difficulty, **{k: v for k, v in params.items() if v is not None})


def make_grid(args: argparse.Namespace) -> TerrainGrid:
    """The grid the arguments describe (raises ValueError on bad parameters)."""
    if args.grid:
        given = [f"--{n.replace('_', '-')}" for n in ("step_height", "step_width", "slope", "noise", "obstacle_height")]
        given = [flag for flag in given if getattr(args, flag[2:].replace("-", "_")) is not None]
        if given:
            raise ValueError(f"{', '.join(given)} apply to one tile; --grid sets them by row difficulty")
        cfg = TerrainGridConfig(
            num_rows=args.rows,
            num_cols=args.cols,
            tile_size=args.tile_size,
            border=TerrainGridConfig.border if args.border is None else args.border,
            cell_size=args.cell_size,
            seed=args.seed,
        )
        return TerrainGrid.from_config(cfg, progress=True)
    return TerrainGrid.from_tile(
        _tile_config(args),
        tile_size=args.tile_size,
        border=1.0 if args.border is None else args.border,
        cell_size=args.cell_size,
        seed=args.seed,
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.out.suffix not in (".usd", ".usda", ".usdc"):
        parser.error(f"--out must end in .usd, .usda or .usdc, got {str(args.out)!r}")
    try:
        grid = make_grid(args)
    except ValueError as err:
        parser.error(str(err))
    ny, nx = grid.shape
    if args.out.suffix == ".usda" and nx * ny > LARGE_USDA_VERTICES:
        print(
            f"warning: {nx * ny:,} surface vertices in a text .usda file; .usdc is much smaller and faster",
            file=sys.stderr,
        )
    t0 = time.perf_counter()
    usd = grid.to_usd(args.out, thickness=args.thickness)
    png = grid.to_png(args.png if args.png is not None else args.out.with_suffix(".png"))
    written = [usd, png]
    if args.mesh is not None:
        args.mesh.parent.mkdir(parents=True, exist_ok=True)
        grid.to_trimesh(thickness=args.thickness).export(args.mesh)
        written.append(args.mesh)
    lo, hi = float(grid.heights.min()), float(grid.heights.max())
    print(
        f"terrain {grid.num_rows} x {grid.num_cols} tiles ({', '.join(sorted(set(grid.tile_types.flat)))}), "
        f"{nx} x {ny} vertices at {grid.cell_size} m, heights {lo:+.3f}..{hi:+.3f} m; "
        f"wrote {', '.join(map(str, written))} in {time.perf_counter() - t0:.1f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
