"""Physics on the terrain heightfield: a PD-held Go1 on flat ground, across a 16 cm stair riser
and on a 0.3 slope stays on the surface for 1 s under SolverMuJoCo (Warp CPU device), with the
env's solver settings (:class:`pepc_warp.envs.physics.Physics`) and each collision setup the
terrain benchmark compares: MuJoCo-Warp contacts on one heightfield, on 3 x 3 heightfield chunks,
and Newton's collision pipeline.

One module-scoped simulation per setup (3 worlds, 200 steps of 5 ms) feeds all the checks. Cold Warp
compile on CPU adds about 2 minutes the first time (heightfield collision kernels ~20 s of
it); warm runs take ~10 s.
"""

from __future__ import annotations

import math
import warnings

import newton
import numpy as np
import pytest
import warp as wp

from pepc_warp.envs import SimConfig
from pepc_warp.envs.coords import quat_rotate_np
from pepc_warp.envs.physics import Physics
from pepc_warp.robots import go1
from pepc_warp.terrains import TerrainConfig, TerrainGrid, TerrainGridConfig
from pepc_warp.warp_logging import quiet_warp

pytestmark = pytest.mark.slow

SIM_DT = 0.005
STEPS = 200  # 1 s
STEP_HEIGHT = 0.16
SLOPE = 0.3
WORLDS = ("flat", "stairs", "slope")
CLEARANCE = 0.01  # initial gap between the lowest foot and the terrain [m]


def _new_builder() -> newton.ModelBuilder:
    builder = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(builder)
    builder.rigid_gap = 0.01
    return builder


def _go1_builder(xform) -> newton.ModelBuilder:
    robot = _new_builder()
    robot.add_mjcf(
        str(go1.MJCF_PATH),
        floating=True,
        parse_visuals=False,
        parse_sites=False,
        collapse_fixed_joints=True,
        enable_self_collisions=False,
        override_root_xform=True,
        xform=xform,
    )
    robot.joint_q[7:] = go1.DEFAULT_JOINT_POS.tolist()
    for dof in range(6, robot.joint_dof_count):
        robot.joint_target_ke[dof] = go1.DEFAULT_KP
        robot.joint_target_kd[dof] = go1.DEFAULT_KD
        robot.joint_target_mode[dof] = int(newton.JointTargetMode.POSITION)
    return robot


def _body_index(builder: newton.ModelBuilder, suffix: str) -> int:
    return next(i for i, name in enumerate(builder.body_label) if name.endswith(suffix))


def _feet_world(body_q: np.ndarray, calves: list[int]) -> np.ndarray:
    """Foot sphere centres (4, 3) from body transforms (p, q x-y-z-w)."""
    calf = body_q[calves]
    return calf[:, :3] + quat_rotate_np(calf[:, 3:], np.array(go1.CALF_TO_FOOT))


def _pitch_rotation(pitch: float) -> np.ndarray:
    """Quaternion (x-y-z-w) of a nose-up pitch (rotation about -y)."""
    return np.array([0.0, -math.sin(0.5 * pitch), 0.0, math.cos(0.5 * pitch)])


def _joint_pose(pitch: float) -> np.ndarray:
    """Default pose with the thighs turned by the base pitch: legs as vertical as when level."""
    joints = go1.DEFAULT_JOINT_POS.astype(np.float64).copy()
    joints[1::3] += pitch
    return joints


class _Stance:
    """Foot positions of the Go1 in a pitched base frame, by forward kinematics."""

    def __init__(self, robot: newton.ModelBuilder, calves: list[int]):
        self.model = robot.finalize(device="cpu")
        self.state = self.model.state()
        self.calves = calves

    def feet(self, pitch: float) -> np.ndarray:
        """Foot centres (4, 3) relative to the base position, base pitched nose-up by ``pitch``."""
        q = np.zeros(7 + go1.NU, dtype=np.float32)
        q[3:7] = _pitch_rotation(pitch)
        q[7:] = _joint_pose(pitch)
        newton.eval_fk(self.model, wp.array(q, dtype=float), self.model.joint_qd, self.state)
        return _feet_world(self.state.body_q.numpy(), self.calves)

    def solve_pitch(self, rise) -> float:
        """Pitch at which front feet stand ``rise(dx)`` above the rear ones (dx: their spacing)."""
        lo, hi = 0.0, 0.8
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            f = self.feet(mid)
            dz = f[:2, 2].mean() - f[2:, 2].mean()
            dx = f[:2, 0].mean() - f[2:, 0].mean()
            lo, hi = (mid, hi) if dz < rise(dx) else (lo, mid)
        return 0.5 * (lo + hi)


def _root_pose(grid: TerrainGrid, feet: np.ndarray, feet_mid_xy: np.ndarray, pitch: float) -> np.ndarray:
    """Root coordinates (px, py, pz, qx, qy, qz, qw) putting the feet ``feet`` (relative to the
    base) centred on ``feet_mid_xy``, the lowest foot CLEARANCE above the terrain under it."""
    xy = feet_mid_xy - feet[:, :2].mean(axis=0)
    world = feet + np.array([xy[0], xy[1], 0.0])
    gap = world[:, 2] - go1.FOOT_RADIUS - grid.height_at(world[:, :2])
    return np.concatenate([[xy[0], xy[1], CLEARANCE - gap.min()], _pitch_rotation(pitch)])


SETUPS = {  # name: (collision pipeline, heightfield chunks)
    "mujoco": ("mujoco", 1),
    "mujoco-chunks": ("mujoco", 3),
    "newton": ("newton", 1),
}


@pytest.fixture(scope="module", params=list(SETUPS))
def rollout(request):
    pipeline, chunks = SETUPS[request.param]
    quiet_warp()
    tiles = (
        TerrainConfig("flat"),
        TerrainConfig("stairs_up", step_height=STEP_HEIGHT),
        TerrainConfig("slope_up", slope=SLOPE),
    )
    grid = TerrainGrid.from_config(
        TerrainGridConfig(num_rows=1, num_cols=3, border=1.0, tiles=tiles, difficulty_by_row=False)
    )
    robot = _go1_builder(wp.transform_identity())
    calves, trunk = (
        [_body_index(robot, f"{leg}_calf") for leg in go1.LEGS],
        _body_index(robot, go1.TRUNK_BODY),
    )
    stance = _Stance(robot, calves)
    centres = grid.tile_origins[0, :, :2]

    # Stairs: the feet straddle a riser on the +x side (climbing out of the pit).
    cy = int(round((centres[1, 1] - grid.origin[1]) / grid.cell_size))
    x = grid.vertex_xy()[0]
    risers = np.nonzero((np.abs(np.diff(grid.heights[cy])) > 1e-6) & (x[:-1] > centres[1, 0] + 2.0))[0]
    riser = risers[len(risers) // 2]
    # Slope: on the +x flank, well inside it, facing uphill.
    placements = {
        "flat": (centres[0], 0.0),
        "stairs": (
            np.array([0.5 * (x[riser] + x[riser + 1]), centres[1, 1]]),
            stance.solve_pitch(lambda dx: STEP_HEIGHT),
        ),
        "slope": (np.array([centres[2, 0] + 2.5, centres[2, 1]]), stance.solve_pitch(lambda dx: SLOPE * dx)),
    }

    scene = _new_builder()
    scene.replicate(robot, len(WORLDS), spacing=(0.0, 0.0, 0.0))
    coords, bodies = robot.joint_coord_count, robot.body_count
    for w, name in enumerate(WORLDS):
        mid, pitch = placements[name]
        scene.joint_q[w * coords : w * coords + 7] = _root_pose(grid, stance.feet(pitch), mid, pitch).tolist()
        scene.joint_q[w * coords + 7 : (w + 1) * coords] = _joint_pose(pitch).tolist()
    grid.add_to_builder(scene, chunks=chunks)
    model = scene.finalize(device="cpu")
    sim = SimConfig(collision_pipeline=pipeline, contacts_per_world=128, constraints_per_world=512)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "margin zeroed for native CCD"
        physics = Physics(model, sim, len(WORLDS))

    state_0, state_1 = model.state(), model.state()
    control = model.control()
    control.joint_target_q.assign(model.joint_q)
    newton.eval_fk(model, model.joint_q, model.joint_qd, state_0)
    history = []  # (step, world, feet (4, 3), base (3,))
    for step in range(STEPS):
        physics.step(state_0, state_1, control, SIM_DT)
        state_0, state_1 = state_1, state_0
        if step % 10 == 9:
            body_q = state_0.body_q.numpy()
            for w in range(len(WORLDS)):
                feet = _feet_world(body_q, [w * bodies + c for c in calves])
                history.append((step, w, feet, body_q[w * bodies + trunk, :3].copy()))
    return grid, history, placements


def _foot_gaps(grid, feet):
    return feet[:, 2] - go1.FOOT_RADIUS - grid.height_at(feet[:, :2])


@pytest.mark.parametrize("world", range(len(WORLDS)), ids=WORLDS)
def test_feet_stay_on_surface(rollout, world):
    grid, history, _ = rollout
    last = [h for h in history if h[1] == world and h[0] >= STEPS // 2]
    gaps = np.array([_foot_gaps(grid, feet) for _, _, feet, _ in last])  # (samples, 4)
    print(f"{WORLDS[world]}: foot gap to terrain over the last 0.5 s: min {gaps.min():+.4f} m, max {gaps.max():+.4f} m")
    assert np.all(np.abs(gaps) < 0.02), f"{WORLDS[world]}: foot gaps {gaps.min():.4f}..{gaps.max():.4f} m"


@pytest.mark.parametrize("world", range(len(WORLDS)), ids=WORLDS)
def test_nothing_falls_through(rollout, world):
    grid, history, _ = rollout
    samples = [h for h in history if h[1] == world]
    for step, _, feet, base in samples:
        assert _foot_gaps(grid, feet).min() > -0.03, f"{WORLDS[world]}: a foot sank at step {step}"
        base_gap = base[2] - grid.height_at(base[:2])
        assert base_gap > 0.15, f"{WORLDS[world]}: base {base_gap:.3f} m above terrain at step {step}"


def test_stairs_feet_on_two_treads(rollout):
    """Across the riser, front feet stand one full step (16 cm) above the rear feet."""
    grid, history, _ = rollout
    _, _, feet, _ = [h for h in history if h[1] == WORLDS.index("stairs")][-1]
    ground = grid.height_at(feet[:, :2])
    assert ground[:2].mean() - ground[2:].mean() == pytest.approx(STEP_HEIGHT, abs=1e-4)


def test_robots_stay_in_place(rollout):
    """Held by friction: the base moves less than 5 cm horizontally in 1 s (settling), and less
    than 1 cm over the last 0.5 s (no sliding down the slope or off the tread)."""
    _, history, _ = rollout
    for w, name in enumerate(WORLDS):
        samples = [h for h in history if h[1] == w]
        half = next(h for h in samples if h[0] >= STEPS // 2)
        drift = np.linalg.norm(samples[-1][3][:2] - samples[0][3][:2])
        late = np.linalg.norm(samples[-1][3][:2] - half[3][:2])
        print(f"{name}: base drift {drift:.4f} m in 1 s, {late:.4f} m in the last 0.5 s")
        assert drift < 0.05, f"{name}: base drifted {drift:.3f} m"
        assert late < 0.01, f"{name}: base still sliding, {late:.3f} m in the last 0.5 s"
