"""Height scan: the Warp kernel against the NumPy reference (random points, rotated frames),
an independent check of the rotation direction, and the array interop (NumPy, torch, wp.array)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import warp as wp

from pepc_warp.terrains import (
    HeightScanner,
    TerrainConfig,
    TerrainGrid,
    TerrainGridConfig,
    height_scan_points,
    height_scan_reference,
)


@pytest.fixture(scope="module")
def grid():
    tiles = (
        TerrainConfig("stairs_up", step_height=0.16),
        TerrainConfig("random_rough"),
        TerrainConfig("slope_down", slope=0.4),
    )
    cfg = TerrainGridConfig(num_rows=1, num_cols=3, tile_size=4.0, border=0.5, tiles=tiles, difficulty_by_row=False)
    return TerrainGrid.from_config(cfg)


@pytest.fixture(scope="module")
def scanner(grid):
    return HeightScanner(grid, device="cpu")


def _random_bases(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    # inside the grid, across its edge (clamped) and beyond
    pos = np.c_[rng.uniform(-1.5, 5.5, n), rng.uniform(-1.5, 13.5, n), rng.uniform(-0.5, 1.0, n)]
    yaw = rng.uniform(-math.pi, math.pi, n)
    return pos.astype(np.float32), yaw.astype(np.float32)


def test_points_layout():
    p = height_scan_points()
    assert p.shape == (187, 2)
    np.testing.assert_allclose(p[0], [-0.8, -0.5])
    np.testing.assert_allclose(p[1], [-0.8, -0.4], atol=1e-6)  # x-major: y varies fastest
    np.testing.assert_allclose(p[-1], [0.8, 0.5])


def test_matches_numpy_reference(grid, scanner):
    pos, yaw = _random_bases(256)
    scan = scanner(pos, yaw)
    assert scan.shape == (256, 187) and scan.dtype == np.float32
    ref = height_scan_reference(grid, scanner.points_np, pos, yaw)
    np.testing.assert_allclose(scan, ref, atol=2e-5)
    assert np.ptp(ref) > 0.5  # the scan sees the terrain, not a constant


def test_rotation_direction_on_a_ramp():
    """On a ramp z = 0.1 x, a robot at yaw 90 deg has its scan point (px, py) at world
    (bx - py, by + px): the scan varies with -py only."""
    x = np.arange(0, 101) * 0.1
    heights = np.tile(0.1 * x, (101, 1))
    ramp = TerrainGrid(heights, 0.1, (0.0, 0.0), [[TerrainConfig()]], tile_size=10.0, border=0.0)
    scanner = HeightScanner(ramp, device="cpu")
    base = np.array([[5.0, 5.0, 1.0]], dtype=np.float32)
    scan = scanner(base, np.array([math.pi / 2], dtype=np.float32))[0]
    px, py = scanner.points_np.T
    np.testing.assert_allclose(scan, 1.0 - 0.1 * (5.0 - py), atol=1e-5)
    scan0 = scanner(base, np.zeros(1, dtype=np.float32))[0]
    np.testing.assert_allclose(scan0, 1.0 - 0.1 * (5.0 + px), atol=1e-5)


def test_flat_scan_is_base_height():
    flat = TerrainGrid.from_tile(TerrainConfig("flat"), tile_size=2.0)
    scan = HeightScanner(flat, device="cpu")(np.array([[1.0, 1.0, 0.3]], np.float32), np.array([0.7], np.float32))
    np.testing.assert_allclose(scan, 0.3, atol=1e-7)


def test_quaternion_input_matches_yaw(scanner):
    pos, yaw = _random_bases(64, seed=1)
    # yaw plus some roll and pitch: the scan is yaw-aligned, roll and pitch are ignored
    roll, pitch = 0.2, -0.3
    cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    quat = np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    ).astype(np.float32)
    np.testing.assert_allclose(scanner(pos, base_quat=quat), scanner(pos, yaw), atol=2e-5)


def test_torch_and_warp_interop(scanner):
    pos, yaw = _random_bases(32, seed=2)
    expected = scanner(pos, yaw)
    out_t = scanner(torch.from_numpy(pos), torch.from_numpy(yaw))
    assert isinstance(out_t, torch.Tensor) and out_t.shape == (32, 187)
    np.testing.assert_allclose(out_t.numpy(), expected, atol=1e-7)
    out_w = scanner(wp.array(pos, dtype=wp.vec3), wp.array(yaw, dtype=float))
    assert isinstance(out_w, wp.array)
    np.testing.assert_allclose(out_w.numpy(), expected, atol=1e-7)
    # row-strided views of a (N, 19) joint_q-like tensor, as the env holds them
    joint_q = torch.zeros(32, 19)
    joint_q[:, :3] = torch.from_numpy(pos)
    joint_q[:, 3:7] = torch.stack(
        [
            torch.zeros(32),
            torch.zeros(32),
            torch.sin(torch.from_numpy(yaw) / 2),
            torch.cos(torch.from_numpy(yaw) / 2),
        ],
        -1,
    )
    out_q = scanner(joint_q[:, :3], base_quat=joint_q[:, 3:7])
    np.testing.assert_allclose(out_q.numpy(), expected, atol=2e-5)
    # a 2-D float32 wp.array and a preallocated torch output (zero-copy)
    buffer = torch.zeros(32, 187)
    returned = scanner(wp.array(pos, dtype=float), torch.from_numpy(yaw), out=buffer)
    assert returned is buffer
    np.testing.assert_allclose(buffer.numpy(), expected, atol=1e-7)


def test_bad_inputs(scanner):
    pos, yaw = _random_bases(4)
    with pytest.raises(ValueError, match="exactly one of base_yaw"):
        scanner(pos)
    with pytest.raises(ValueError, match="4 base positions but 3 orientations"):
        scanner(pos, yaw[:3])


def test_terrain_height_matches_height_at(grid, scanner):
    pos, _ = _random_bases(500, seed=3)
    xy = pos[:, :2]
    expected = grid.height_at(xy)
    np.testing.assert_allclose(scanner.terrain_height(xy), expected, atol=2e-5)
    joint_q = torch.zeros(500, 19)
    joint_q[:, :2] = torch.from_numpy(xy)
    out = scanner.terrain_height(joint_q[:, 0:2])  # a strided torch view
    assert isinstance(out, torch.Tensor) and out.shape == (500,)
    np.testing.assert_allclose(out.numpy(), expected, atol=2e-5)
