"""Privileged height scan: terrain heights around each robot, yaw-aligned with its base (Warp).

The scan points form a ``17 x 11`` grid over ``1.6 m x 1.0 m`` (x forward, y left, 0.1 m apart,
legged_gym's ``measured_points``), flattened x-major: point ``k = i * 11 + j`` is
``(x_i, y_j)``. For each robot the points are rotated by its yaw only (not roll or pitch),
moved to its base xy, and the terrain height under them is looked up on the grid's surface
(the same triangles as the collision heightfield).

Returned value per point: ``base_z - terrain_z`` [m] (about 0.3 on flat ground under a standing
Go1), unclipped and unscaled; legged_gym's observation is ``clip(base_z - 0.5 - terrain_z, -1, 1)
* 5``, i.e. ``clip(scan - 0.5, -1, 1) * 5`` here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import warp as wp

from .grid import TerrainGrid, interpolate_heights

if TYPE_CHECKING:
    import torch

__all__ = [
    "HeightGridData",
    "HeightScanner",
    "flat_grid_data",
    "grid_height",
    "height_scan_points",
    "height_scan_reference",
]


def height_scan_points(size: tuple[float, float] = (1.6, 1.0), resolution: tuple[int, int] = (17, 11)) -> np.ndarray:
    """Scan points in the yaw frame [m], shape (nx * ny, 2) float32, x-major."""
    x = np.linspace(-0.5 * size[0], 0.5 * size[0], resolution[0])
    y = np.linspace(-0.5 * size[1], 0.5 * size[1], resolution[1])
    gx, gy = np.meshgrid(x, y, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=-1).astype(np.float32)


def yaw_from_quat(quat_xyzw: np.ndarray) -> np.ndarray:
    """Yaw [rad] of quaternions (x, y, z, w), shape (..., 4) -> (...)."""
    x, y, z, w = np.moveaxis(np.asarray(quat_xyzw, dtype=np.float64), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def height_scan_reference(
    grid: TerrainGrid, points: np.ndarray, base_pos: np.ndarray, base_yaw: np.ndarray
) -> np.ndarray:
    """NumPy reference of :class:`HeightScanner`: (N, 3) positions and (N,) yaws -> (N, P) float64."""
    base_pos = np.asarray(base_pos, dtype=np.float64)
    yaw = np.asarray(base_yaw, dtype=np.float64)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    px, py = points[None, :, 0].astype(np.float64), points[None, :, 1].astype(np.float64)
    wx = base_pos[:, 0:1] + c * px - s * py
    wy = base_pos[:, 1:2] + s * px + c * py
    terrain = interpolate_heights(grid.heights, grid.origin, grid.cell_size, np.stack([wx, wy], axis=-1))
    return base_pos[:, 2:3] - terrain


@wp.struct
class HeightGridData:
    """A height grid on the device."""

    heights: wp.array2d[float]
    """Vertex heights [m], shape (ny, nx), indexed [iy, ix]."""
    origin: wp.vec2
    """World xy of vertex [0, 0] [m]."""
    inv_cell: float
    """1 / cell size [1/m]."""


def flat_grid_data(device: wp.context.Devicelike = None) -> HeightGridData:
    """Flat ground at z = 0 as a :class:`HeightGridData`: 2 x 2 zero vertices, onto which
    :func:`grid_height` clamps every query."""
    data = HeightGridData()
    data.heights = wp.zeros((2, 2), dtype=float, device=device)
    data.origin = wp.vec2(0.0, 0.0)
    data.inv_cell = 1.0
    return data


@wp.func
def grid_height(grid: HeightGridData, x: float, y: float) -> float:
    """Surface height [m] at world (x, y); clamped to the grid's edge outside it."""
    ny = grid.heights.shape[0]
    nx = grid.heights.shape[1]
    u = wp.clamp((x - grid.origin[0]) * grid.inv_cell, 0.0, float(nx - 1))
    v = wp.clamp((y - grid.origin[1]) * grid.inv_cell, 0.0, float(ny - 1))
    ix = wp.min(int(wp.floor(u)), nx - 2)
    iy = wp.min(int(wp.floor(v)), ny - 2)
    fu = u - float(ix)
    fv = v - float(iy)
    h00 = grid.heights[iy, ix]
    h10 = grid.heights[iy, ix + 1]
    h01 = grid.heights[iy + 1, ix]
    h11 = grid.heights[iy + 1, ix + 1]
    if fu + fv <= 1.0:
        return h00 + fu * (h10 - h00) + fv * (h01 - h00)
    return h11 + (1.0 - fu) * (h01 - h11) + (1.0 - fv) * (h10 - h11)


@wp.func
def _scan_point(grid: HeightGridData, p: wp.vec3, yaw: float, point: wp.vec2) -> float:
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    x = p[0] + c * point[0] - s * point[1]
    y = p[1] + s * point[0] + c * point[1]
    return p[2] - grid_height(grid, x, y)


@wp.kernel(enable_backward=False)
def _scan_yaw_kernel(
    grid: HeightGridData,
    points: wp.array[wp.vec2],
    base_pos_in: wp.array[wp.vec3],
    base_yaw_in: wp.array[float],
    # outputs
    scan_out: wp.array2d[float],
):
    env, k = wp.tid()
    scan_out[env, k] = _scan_point(grid, base_pos_in[env], base_yaw_in[env], points[k])


@wp.kernel(enable_backward=False)
def _scan_quat_kernel(
    grid: HeightGridData,
    points: wp.array[wp.vec2],
    base_pos_in: wp.array[wp.vec3],
    base_quat_in: wp.array[wp.vec4],
    # outputs
    scan_out: wp.array2d[float],
):
    env, k = wp.tid()
    q = base_quat_in[env]  # x, y, z, w
    yaw = wp.atan2(2.0 * (q[3] * q[2] + q[0] * q[1]), 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))
    scan_out[env, k] = _scan_point(grid, base_pos_in[env], yaw, points[k])


@wp.kernel(enable_backward=False)
def _terrain_height_kernel(
    grid: HeightGridData,
    xy_in: wp.array[wp.vec2],
    # outputs
    height_out: wp.array[float],
):
    i = wp.tid()
    p = xy_in[i]
    height_out[i] = grid_height(grid, p[0], p[1])


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


class HeightScanner:
    """Height scan of a :class:`TerrainGrid` on a Warp device (``cpu`` or ``cuda``).

    Call with base positions (N, 3) and either yaws (N,) or base quaternions (N, 4, x-y-z-w),
    as ``wp.array`` (``vec3``/``float``/``vec4`` or 2-D ``float32``), torch tensors (zero-copy
    through ``wp.from_torch``, row-strided views such as ``joint_q[:, 0:3]`` and
    ``joint_q[:, 3:7]`` included) or NumPy arrays; the scan (N, :attr:`num_points`) float32 comes
    back in the same kind (``wp.array``, torch tensor on the input's device, NumPy). Values are
    ``base_z - terrain_z`` [m] (see the module docstring). Pass ``out`` (a preallocated
    (N, num_points) float32 tensor or ``wp.array``) to allocate nothing per call, e.g. inside a
    CUDA graph.

    Args:
        grid: The terrain.
        device: Warp device of the grid copy; torch inputs must live on the same device.
        size: Extent (x, y) of the scan pattern [m].
        resolution: Points (x, y) of the scan pattern.
    """

    def __init__(
        self,
        grid: TerrainGrid,
        *,
        device: wp.context.Devicelike = None,
        size: tuple[float, float] = (1.6, 1.0),
        resolution: tuple[int, int] = (17, 11),
    ):
        self.device = wp.get_device(device)
        self.points_np: np.ndarray = height_scan_points(size, resolution)
        """Scan points in the yaw frame [m], shape (num_points, 2)."""
        self.num_points: int = len(self.points_np)
        self.points = wp.array(self.points_np, dtype=wp.vec2, device=self.device)
        self.grid = grid
        self._data = HeightGridData()
        self._data.heights = wp.array(grid.heights, dtype=float, device=self.device)
        self._data.origin = wp.vec2(*grid.origin)
        self._data.inv_cell = 1.0 / grid.cell_size

    @property
    def grid_data(self) -> HeightGridData:
        """The grid on the device, for kernels that query :func:`grid_height` themselves."""
        return self._data

    def _to_wp(self, x: Any, dtype, name: str) -> wp.array:
        if isinstance(x, wp.array):
            if x.device != self.device:
                raise ValueError(f"{name} is on {x.device}, the scanner on {self.device}")
            if x.dtype == dtype:
                return x
            if x.dtype == wp.float32 and x.ndim == 2 and x.shape[1] == getattr(dtype, "_length_", 0):
                return x.view(dtype)
            raise ValueError(f"{name} must be a wp.array of {dtype.__name__}, got {x.dtype.__name__}")
        if _is_torch(x):
            if wp.device_from_torch(x.device) != self.device:
                raise ValueError(f"{name} is on torch device {x.device}, the scanner on {self.device}")
            import torch  # noqa: PLC0415

            t = x if x.dtype == torch.float32 else x.float()
            if t.ndim > 1 and t.stride(-1) != 1:
                t = t.contiguous()
            return wp.from_torch(t, dtype=dtype)  # strided views (joint_q[:, :3]) stay zero-copy
        return wp.array(np.asarray(x, dtype=np.float32), dtype=dtype, device=self.device)

    def terrain_height(
        self,
        xy: wp.array | torch.Tensor | np.ndarray,
        *,
        out: wp.array | torch.Tensor | None = None,
    ) -> wp.array | torch.Tensor | np.ndarray:
        """Terrain height [m] under world points ``xy`` (N, 2) -> (N,) float32, same kind as ``xy``.

        For the env's terrain-relative terms: base height above the ground (termination), foot
        clearance. Accepts the same array kinds as the scan (``wp.vec2`` arrays, (N, 2) float32
        arrays or tensors, strided views included).
        """
        pts = self._to_wp(xy, wp.vec2, "xy")
        n = pts.shape[0]
        torch_out = None
        if out is None:
            if _is_torch(xy):
                import torch  # noqa: PLC0415

                torch_out = torch.empty(n, dtype=torch.float32, device=xy.device)
                out_wp = wp.from_torch(torch_out)
            else:
                out_wp = wp.empty(n, dtype=float, device=self.device)
        elif _is_torch(out):
            torch_out, out_wp = out, wp.from_torch(out)
        else:
            out_wp = out
        if tuple(out_wp.shape) != (n,):
            raise ValueError(f"out must have shape {(n,)}, got {tuple(out_wp.shape)}")
        wp.launch(_terrain_height_kernel, dim=n, inputs=[self._data, pts], outputs=[out_wp], device=self.device)
        if torch_out is not None:
            return torch_out
        if isinstance(xy, wp.array) or isinstance(out, wp.array):
            return out_wp
        return out_wp.numpy()

    def __call__(
        self,
        base_pos: wp.array | torch.Tensor | np.ndarray,
        base_yaw: wp.array | torch.Tensor | np.ndarray | None = None,
        *,
        base_quat: wp.array | torch.Tensor | np.ndarray | None = None,
        out: wp.array | torch.Tensor | None = None,
    ) -> wp.array | torch.Tensor | np.ndarray:
        """Scan: ``base_z - terrain_z`` at the points, shape (N, num_points) float32."""
        if (base_yaw is None) == (base_quat is None):
            raise ValueError("pass exactly one of base_yaw (N,) and base_quat (N, 4)")
        pos = self._to_wp(base_pos, wp.vec3, "base_pos")
        n = pos.shape[0]
        if base_yaw is not None:
            rot, kernel = self._to_wp(base_yaw, wp.float32, "base_yaw"), _scan_yaw_kernel
        else:
            rot, kernel = self._to_wp(base_quat, wp.vec4, "base_quat"), _scan_quat_kernel
        if rot.shape[0] != n:
            raise ValueError(f"got {n} base positions but {rot.shape[0]} orientations")
        torch_out = None
        if out is None:
            if _is_torch(base_pos):
                import torch  # noqa: PLC0415

                torch_out = torch.empty((n, self.num_points), dtype=torch.float32, device=base_pos.device)
                out_wp = wp.from_torch(torch_out)
            else:
                out_wp = wp.empty((n, self.num_points), dtype=float, device=self.device)
        elif _is_torch(out):
            torch_out, out_wp = out, wp.from_torch(out)
        else:
            out_wp = out
        if tuple(out_wp.shape) != (n, self.num_points):
            raise ValueError(f"out must have shape {(n, self.num_points)}, got {tuple(out_wp.shape)}")
        wp.launch(
            kernel,
            dim=(n, self.num_points),
            inputs=[self._data, self.points, pos, rot],
            outputs=[out_wp],
            device=self.device,
        )
        if torch_out is not None:
            return torch_out
        if isinstance(base_pos, wp.array) or isinstance(out, wp.array):
            return out_wp
        return out_wp.numpy()
