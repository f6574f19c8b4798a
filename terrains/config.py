"""Terrain configs: one tile (:class:`TerrainConfig`) and the curriculum grid (:class:`TerrainGridConfig`).

Both are frozen dataclasses validated on construction: an unknown type or an out-of-range
parameter raises :class:`ValueError` naming the field and the allowed values.

Difficulty ``d`` in [0, 1] sets every parameter left at ``None`` (legged_gym's schedule):

- ``slope_up`` / ``slope_down`` / ``rough_slope``: slope (rise over run) ``0.4 d``;
- ``stairs_up`` / ``stairs_down``: step height ``0.05 + 0.18 d`` [m] (5-23 cm);
- ``discrete_obstacles``: obstacle height ``0.05 + 0.2 d`` [m];
- ``random_rough`` and ``rough_slope``: uniform noise of +-``0.05`` [m].

Directions are seen from the tile centre, where robots spawn: on ``stairs_up`` and ``slope_up``
(a pit) a robot walking out of the tile climbs; on ``stairs_down`` and ``slope_down`` (a hill)
it descends. ``rough_slope`` is a hill with noise, as legged_gym's rough slope.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

__all__ = [
    "EVAL_TERRAINS",
    "LEGGED_GYM_PROPORTIONS",
    "TERRAIN_TYPES",
    "TerrainConfig",
    "TerrainGridConfig",
    "eval_grid_config",
    "eval_terrain_config",
]

TERRAIN_TYPES: tuple[str, ...] = (
    "flat",
    "slope_up",
    "slope_down",
    "rough_slope",
    "random_rough",
    "stairs_up",
    "stairs_down",
    "discrete_obstacles",
)
"""Every tile type :class:`TerrainConfig` accepts."""

# Parameters each type reads; any other parameter set to a non-default value is an error.
_TYPE_PARAMS: dict[str, tuple[str, ...]] = {
    "flat": (),
    "slope_up": ("slope", "platform_size"),
    "slope_down": ("slope", "platform_size"),
    "rough_slope": ("slope", "platform_size", "noise", "noise_step", "noise_scale"),
    "random_rough": ("noise", "noise_step", "noise_scale"),
    "stairs_up": ("step_height", "step_width", "platform_size"),
    "stairs_down": ("step_height", "step_width", "platform_size"),
    "discrete_obstacles": (
        "obstacle_height",
        "obstacle_min_size",
        "obstacle_max_size",
        "num_obstacles",
        "platform_size",
    ),
}

# (low, high) inclusive ranges of the numeric parameters.
_RANGES: dict[str, tuple[float, float]] = {
    "difficulty": (0.0, 1.0),
    "slope": (0.0, 1.0),
    "step_height": (0.0, 0.3),
    "step_width": (0.1, 2.0),
    "noise": (0.0, 0.2),
    "noise_step": (0.0, 0.05),
    "noise_scale": (0.05, 2.0),
    "obstacle_height": (0.0, 0.5),
    "obstacle_min_size": (0.1, 4.0),
    "obstacle_max_size": (0.1, 4.0),
    "num_obstacles": (0, 200),
    "platform_size": (0.0, 8.0),
}

LEGGED_GYM_PROPORTIONS: tuple[tuple[str, float], ...] = (
    ("slope_up", 0.05),
    ("slope_down", 0.05),
    ("rough_slope", 0.1),
    ("stairs_up", 0.35),
    ("stairs_down", 0.25),
    ("discrete_obstacles", 0.2),
)
"""legged_gym's column proportions: smooth slope 0.1 (half up, half down), rough slope 0.1,
stairs up 0.35, stairs down 0.25, discrete obstacles 0.2."""


def _check_range(name: str, value: float) -> None:
    lo, hi = _RANGES[name]
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"TerrainConfig.{name} must be a finite number in [{lo}, {hi}], got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"TerrainConfig.{name}={value!r} is out of range: allowed [{lo}, {hi}]")


@dataclass(frozen=True)
class TerrainConfig:
    """One terrain tile: a type and its parameters (see the module docstring for the schedule).

    Parameters left at ``None`` follow from :attr:`difficulty`; :meth:`resolved` fills them in.
    """

    type: str = "flat"
    """Tile type, one of :data:`TERRAIN_TYPES`."""
    difficulty: float = 0.0
    """Curriculum difficulty in [0, 1]; sets the parameters left at ``None``."""
    slope: float | None = None
    """Rise over run of the slope types, in [0, 1] (0.3 = 16.7 degrees)."""
    step_height: float | None = None
    """Stair riser height [m], in [0, 0.3]."""
    step_width: float = 0.31
    """Stair tread depth [m]; rounded to whole grid cells (0.31 -> 0.30 at 5 cm cells)."""
    noise: float | None = None
    """Amplitude of the uniform height noise [m]: heights in [-noise, +noise]."""
    noise_step: float = 0.005
    """Quantum of the noise heights [m] (legged_gym: 0.005); 0 for continuous noise."""
    noise_scale: float = 0.2
    """Spacing of the noise samples [m], linearly interpolated to the grid (legged_gym: 0.2)."""
    obstacle_height: float | None = None
    """Discrete obstacle height [m]; each obstacle is +-h or +-h/2."""
    obstacle_min_size: float = 1.0
    """Smallest obstacle side [m]."""
    obstacle_max_size: float = 2.0
    """Largest obstacle side [m]."""
    num_obstacles: int = 20
    """Number of rectangular obstacles per tile."""
    platform_size: float = 3.0
    """Side of the flat square at the tile centre [m] (spawn area)."""

    def __post_init__(self) -> None:
        if self.type not in TERRAIN_TYPES:
            raise ValueError(f"TerrainConfig.type={self.type!r} is unknown: allowed {list(TERRAIN_TYPES)}")
        _check_range("difficulty", self.difficulty)
        allowed = _TYPE_PARAMS[self.type]
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        for name in _RANGES:
            if name == "difficulty":
                continue
            value = getattr(self, name)
            if name not in allowed and value != defaults[name]:
                raise ValueError(
                    f"TerrainConfig.{name} does not apply to type {self.type!r}: "
                    f"its parameters are {list(allowed) or 'none'}"
                )
            if value is not None:
                _check_range(name, value)
        if self.obstacle_min_size > self.obstacle_max_size:
            raise ValueError(
                f"TerrainConfig.obstacle_min_size={self.obstacle_min_size} must not exceed "
                f"obstacle_max_size={self.obstacle_max_size}"
            )
        if not isinstance(self.num_obstacles, int) or isinstance(self.num_obstacles, bool):
            raise ValueError(f"TerrainConfig.num_obstacles must be an int, got {self.num_obstacles!r}")

    def resolved(self) -> TerrainConfig:
        """This config with every ``None`` parameter its type uses set from :attr:`difficulty`."""
        d = self.difficulty
        allowed = _TYPE_PARAMS[self.type]
        schedule = {
            "slope": 0.4 * d,
            "step_height": 0.05 + 0.18 * d,
            "obstacle_height": 0.05 + 0.2 * d,
            "noise": 0.05,
        }
        changes = {name: value for name, value in schedule.items() if name in allowed and getattr(self, name) is None}
        return dataclasses.replace(self, **changes)

    @property
    def params(self) -> dict[str, float]:
        """The resolved parameters this type uses, by name (for metadata and display)."""
        cfg = self.resolved()
        return {name: getattr(cfg, name) for name in _TYPE_PARAMS[self.type]}


@dataclass(frozen=True)
class TerrainGridConfig:
    """A grid of tiles: rows are difficulty levels, columns are tile types.

    Row ``i`` has difficulty ``i / (num_rows - 1)`` (0 for a single row), so the top row reaches
    the end of the schedule (stairs 23 cm). Column ``j`` takes the type whose cumulative
    proportion first exceeds ``(j + 0.001) / num_cols`` (legged_gym's rule), unless :attr:`tiles`
    gives the columns' configs explicitly.

    World layout: the grid's corner (including the border) is at (:attr:`origin` x, y); tile
    ``(i, j)`` spans x in ``border + [i, i + 1] * tile_size`` and y in
    ``border + [j, j + 1] * tile_size`` from that corner.
    """

    num_rows: int = 10
    """Number of difficulty levels (tiles along x)."""
    num_cols: int = 20
    """Number of type columns (tiles along y)."""
    tile_size: float = 8.0
    """Tile side [m]; must be a whole number of cells."""
    border: float = 25.0
    """Flat border around the grid [m] (legged_gym's 25), a whole number of cells: a robot spawned on an
    edge tile stays on the map for a 20 s episode at the default commands' speed."""
    cell_size: float = 0.1
    """Height-grid spacing [m] (legged_gym's horizontal scale): 0.1 m keeps terrain contact cheap and
    under MuJoCo's 50 heightfield contacts per geom (timings in ``docs/results.md``)."""
    proportions: tuple[tuple[str, float], ...] = LEGGED_GYM_PROPORTIONS
    """(type, weight) pairs for the columns; weights are normalized."""
    tiles: tuple[TerrainConfig, ...] | None = None
    """Explicit per-column configs (length num_cols). Their difficulty is kept, not set by row;
    a parameter left at ``None`` still follows the row difficulty."""
    difficulty_by_row: bool = True
    """With :attr:`tiles`, whether unset parameters follow the row (True) or the tile's own
    difficulty (False)."""
    origin: tuple[float, float] | None = None
    """World xy of the grid corner (border included) [m]; ``None`` puts the first tile's corner at
    the world origin, as legged_gym does (the border then starts at ``(-border, -border)``)."""
    seed: int = 0
    """Seed of the random tiles (rough, obstacles); tile (i, j) uses ``(seed, i, j)``."""

    def __post_init__(self) -> None:
        for name in ("num_rows", "num_cols"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 1000:
                raise ValueError(f"TerrainGridConfig.{name} must be an int in [1, 1000], got {value!r}")
        if not 0.005 <= self.cell_size <= 1.0:
            raise ValueError(f"TerrainGridConfig.cell_size={self.cell_size} is out of range: allowed [0.005, 1.0]")
        for name, lo in (("tile_size", self.cell_size * 4), ("border", 0.0)):
            value = getattr(self, name)
            if not value >= lo:
                raise ValueError(f"TerrainGridConfig.{name}={value} must be >= {lo}")
            cells = value / self.cell_size
            if abs(cells - round(cells)) > 1e-6:
                raise ValueError(
                    f"TerrainGridConfig.{name}={value} is not a whole number of cells of {self.cell_size} m"
                )
        if self.tiles is None:
            if not self.proportions:
                raise ValueError("TerrainGridConfig.proportions must not be empty")
            for entry in self.proportions:
                if len(entry) != 2 or entry[0] not in TERRAIN_TYPES or not entry[1] >= 0.0:
                    raise ValueError(
                        f"TerrainGridConfig.proportions entry {entry!r} must be (type, weight >= 0) "
                        f"with type in {list(TERRAIN_TYPES)}"
                    )
            if sum(w for _, w in self.proportions) <= 0.0:
                raise ValueError("TerrainGridConfig.proportions weights must sum to a positive number")
        else:
            if len(self.tiles) != self.num_cols:
                raise ValueError(
                    f"TerrainGridConfig.tiles has {len(self.tiles)} configs, expected num_cols={self.num_cols}"
                )
            for tile in self.tiles:
                if not isinstance(tile, TerrainConfig):
                    raise ValueError(f"TerrainGridConfig.tiles entries must be TerrainConfig, got {tile!r}")

    @property
    def tile_cells(self) -> int:
        """Cells per tile side."""
        return int(round(self.tile_size / self.cell_size))

    @property
    def border_cells(self) -> int:
        """Cells of the border on each side."""
        return int(round(self.border / self.cell_size))

    def row_difficulty(self, row: int) -> float:
        """Difficulty of row ``row``: ``row / (num_rows - 1)``, 0 for a single row."""
        return row / (self.num_rows - 1) if self.num_rows > 1 else 0.0

    def column_types(self) -> tuple[str, ...]:
        """Tile type of each column."""
        if self.tiles is not None:
            return tuple(t.type for t in self.tiles)
        total = sum(w for _, w in self.proportions)
        cumulative, acc = [], 0.0
        for name, weight in self.proportions:
            acc += weight / total
            cumulative.append((acc, name))
        types = []
        for j in range(self.num_cols):
            choice = (j + 0.001) / self.num_cols
            types.append(next((name for acc, name in cumulative if choice < acc), cumulative[-1][1]))
        return tuple(types)

    def tile_config(self, row: int, col: int) -> TerrainConfig:
        """Resolved config of tile ``(row, col)``."""
        if self.tiles is not None:
            tile = self.tiles[col]
            if self.difficulty_by_row:
                tile = dataclasses.replace(tile, difficulty=self.row_difficulty(row))
            return tile.resolved()
        return TerrainConfig(type=self.column_types()[col], difficulty=self.row_difficulty(row)).resolved()


EVAL_TERRAINS: dict[str, TerrainConfig] = {
    "flat": TerrainConfig("flat"),
    "slopes": TerrainConfig("slope_up", slope=0.3),
    "rough": TerrainConfig("random_rough", noise=0.05),
    "stairs_12": TerrainConfig("stairs_up", step_height=0.12),
    "stairs_14": TerrainConfig("stairs_up", step_height=0.14),
    "stairs_16": TerrainConfig("stairs_up", step_height=0.16),
}
"""The evaluation terrains of the paper's Table II (flat, slopes, rough, stairs 12/14/16 cm),
with exact fixed parameters."""


def eval_terrain_config(name: str) -> TerrainConfig:
    """The evaluation tile ``name`` (one of :data:`EVAL_TERRAINS`)."""
    if name not in EVAL_TERRAINS:
        raise ValueError(f"unknown evaluation terrain {name!r}: allowed {list(EVAL_TERRAINS)}")
    return EVAL_TERRAINS[name]


def eval_grid_config(name: str, num_rows: int = 1, num_cols: int = 1, **kwargs) -> TerrainGridConfig:
    """A grid whose every tile is the evaluation terrain ``name`` (fixed parameters, any row).

    Extra keyword arguments go to :class:`TerrainGridConfig` (``tile_size``, ``border``, ``seed``...).
    """
    tile = eval_terrain_config(name)
    return TerrainGridConfig(
        num_rows=num_rows, num_cols=num_cols, tiles=(tile,) * num_cols, difficulty_by_row=False, **kwargs
    )
