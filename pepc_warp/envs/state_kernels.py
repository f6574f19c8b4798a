"""Per-step Warp kernels of :class:`~pepc_warp.envs.Go1Env` with their typed launchers.

- :func:`launch_base_state`: Newton's free-joint state -> the generalized state z, body-frame
  base velocities, projected gravity and a valid-state flag (finite, no speed beyond a bound), one
  thread per env.
- :func:`launch_contact_flags`: MuJoCo-Warp's contact list -> per-env link, foot and head contact flags.
- :func:`launch_head_clearance`: the lowest height of the head's points over the terrain, per env.
- :func:`launch_swing_clearance`: the feet's shortfall below a clearance over the terrain, weighted by
  their planar speed, per env.
"""

from __future__ import annotations

import warp as wp

from pepc_warp.envs.actuators import JointLayout
from pepc_warp.envs.coords import omega_to_rpy_rates, quat_to_rpy, rpy_to_quat, wrap_to_pi
from pepc_warp.envs.leg_kinematics import foot_trunk
from pepc_warp.envs.observations import Z_BASE_RPY_AT, Z_BASE_VEL_AT
from pepc_warp.robots import go1
from pepc_warp.terrains.height_scan import HeightGridData, grid_height

FOOT_RADIUS = wp.constant(go1.FOOT_RADIUS)


@wp.kernel(enable_backward=False)
def base_state_kernel(
    layout: JointLayout,
    joint_q_in: wp.array[float],
    joint_qd_in: wp.array[float],
    trunk_com_in: wp.vec3,
    max_speed: float,
    # outputs
    yaw_io: wp.array[float],
    z_out: wp.array2d[float],
    base_lin_vel_b_out: wp.array2d[float],
    base_ang_vel_b_out: wp.array2d[float],
    projected_gravity_out: wp.array2d[float],
    finite_out: wp.array[wp.int32],
):
    env = wp.tid()
    qs = env * layout.coords_per_world
    ds = env * layout.dofs_per_world
    pos = wp.vec3(joint_q_in[qs + 0], joint_q_in[qs + 1], joint_q_in[qs + 2])
    rot = wp.normalize(wp.quat(joint_q_in[qs + 3], joint_q_in[qs + 4], joint_q_in[qs + 5], joint_q_in[qs + 6]))
    v_com = wp.vec3(joint_qd_in[ds + 0], joint_qd_in[ds + 1], joint_qd_in[ds + 2])
    omega = wp.vec3(joint_qd_in[ds + 3], joint_qd_in[ds + 4], joint_qd_in[ds + 5])
    # Newton's free-joint linear velocity is the trunk COM's; q holds the trunk origin.
    v = v_com - wp.cross(omega, wp.quat_rotate(rot, trunk_com_in))

    rpy = quat_to_rpy(rot)
    yaw = yaw_io[env] + wrap_to_pi(rpy[2] - yaw_io[env])
    yaw_io[env] = yaw
    rpy = wp.vec3(rpy[0], rpy[1], yaw)
    rates = omega_to_rpy_rates(rpy, omega)

    ok = int(1)  # a dynamic Warp variable (mutated in the loop below), not a constant
    for k in range(3):
        z_out[env, k] = pos[k]
        z_out[env, 3 + k] = rpy[k]
        z_out[env, 18 + k] = v[k]
        z_out[env, 21 + k] = rates[k]
    for j in range(12):
        z_out[env, 6 + j] = joint_q_in[qs + layout.q_offset + j]
        z_out[env, 24 + j] = joint_qd_in[ds + layout.qd_offset + j]
    for k in range(36):
        if not wp.isfinite(z_out[env, k]):
            ok = 0
    for k in range(18, 36):  # an exploded state is finite but moves absurdly fast
        if wp.abs(z_out[env, k]) > max_speed:
            ok = 0
    vb = wp.quat_rotate_inv(rot, v)
    wb = wp.quat_rotate_inv(rot, omega)
    gb = wp.quat_rotate_inv(rot, wp.vec3(0.0, 0.0, -1.0))
    for k in range(3):
        base_lin_vel_b_out[env, k] = vb[k]
        base_ang_vel_b_out[env, k] = wb[k]
        projected_gravity_out[env, k] = gb[k]
    finite_out[env] = ok


def launch_base_state(
    layout, joint_q, joint_qd, trunk_com, max_speed, yaw, z, lin_vel_b, ang_vel_b, gravity_b, finite, device
):
    """Fill z (N, 36), body-frame base velocities, projected gravity and ``finite`` (N,): 0 where z
    is not finite or a velocity coordinate exceeds ``max_speed``."""
    wp.launch(
        base_state_kernel,
        dim=z.shape[0],
        inputs=[layout, joint_q, joint_qd, trunk_com, float(max_speed)],
        outputs=[yaw, z, lin_vel_b, ang_vel_b, gravity_b, finite],
        device=device,
    )


@wp.kernel(enable_backward=False)
def contact_flags_kernel(
    nacon_in: wp.array[int],
    contact_geom_in: wp.array[wp.vec2i],
    contact_dist_in: wp.array[float],
    contact_worldid_in: wp.array[int],
    geom_link_in: wp.array[int],
    geom_foot_in: wp.array[int],
    geom_head_in: wp.array[int],
    contact_distance: float,
    # outputs
    link_contact_out: wp.array2d[wp.int32],
    foot_contact_out: wp.array2d[wp.int32],
    head_contact_out: wp.array[wp.int32],
):
    c = wp.tid()
    if c >= nacon_in[0]:
        return
    if contact_dist_in[c] >= contact_distance:
        return
    world = contact_worldid_in[c]
    pair = contact_geom_in[c]
    for side in range(2):
        g = pair[side]
        link = geom_link_in[g]
        if link >= 0:
            link_contact_out[world, link] = 1
        foot = geom_foot_in[g]
        if foot >= 0:
            foot_contact_out[world, foot] = 1
        if geom_head_in[g] != 0:
            head_contact_out[world] = 1


def launch_contact_flags(
    mjw_data, geom_link, geom_foot, contact_distance, link_contact, foot_contact, device, *, geom_head, head_contact
):
    """OR this substep's touching contacts into ``link_contact`` (N, links), ``foot_contact`` (N, 4) and
    ``head_contact`` (N,): a geom's link, foot and head flags come from ``geom_link``, ``geom_foot``
    (-1: none) and ``geom_head`` (1: one of the head's geoms)."""
    wp.launch(
        contact_flags_kernel,
        dim=mjw_data.contact.dist.shape[0],
        inputs=[
            mjw_data.nacon,
            mjw_data.contact.geom,
            mjw_data.contact.dist,
            mjw_data.contact.worldid,
            geom_link,
            geom_foot,
            geom_head,
            float(contact_distance),
        ],
        outputs=[link_contact, foot_contact, head_contact],
        device=device,
    )


@wp.kernel(enable_backward=False)
def head_clearance_kernel(
    layout: JointLayout,
    joint_q_in: wp.array[float],
    grid: HeightGridData,
    points_in: wp.array[wp.vec3],
    # outputs
    clearance_out: wp.array[float],
):
    env = wp.tid()
    qs = env * layout.coords_per_world
    pos = wp.vec3(joint_q_in[qs + 0], joint_q_in[qs + 1], joint_q_in[qs + 2])
    rot = wp.normalize(wp.quat(joint_q_in[qs + 3], joint_q_in[qs + 4], joint_q_in[qs + 5], joint_q_in[qs + 6]))
    lowest = float(1.0e6)
    for k in range(points_in.shape[0]):
        p = pos + wp.quat_rotate(rot, points_in[k])
        lowest = wp.min(lowest, p[2] - grid_height(grid, p[0], p[1]))
    clearance_out[env] = lowest


def launch_head_clearance(layout, joint_q, grid, points, clearance, device):
    """``clearance`` (N,) = the lowest height [m] of the trunk-frame ``points`` over the terrain under
    them, the trunk posed by Newton's free-joint coordinates ``joint_q``."""
    wp.launch(
        head_clearance_kernel,
        dim=clearance.shape[0],
        inputs=[layout, joint_q, grid, points],
        outputs=[clearance],
        device=device,
    )


@wp.kernel(enable_backward=False)
def swing_clearance_kernel(
    z_in: wp.array2d[float],
    ang_vel_b_in: wp.array2d[float],
    grid: HeightGridData,
    target: float,
    # outputs
    shortfall_out: wp.array[float],
):
    env = wp.tid()
    base = wp.vec3(z_in[env, 0], z_in[env, 1], z_in[env, 2])
    rot = rpy_to_quat(wp.vec3(z_in[env, Z_BASE_RPY_AT], z_in[env, Z_BASE_RPY_AT + 1], z_in[env, Z_BASE_RPY_AT + 2]))
    v_base = wp.vec3(z_in[env, Z_BASE_VEL_AT], z_in[env, Z_BASE_VEL_AT + 1], z_in[env, Z_BASE_VEL_AT + 2])
    w = wp.vec3(ang_vel_b_in[env, 0], ang_vel_b_in[env, 1], ang_vel_b_in[env, 2])
    total = float(0.0)
    for leg in range(4):
        p, dp = foot_trunk(z_in, env, leg)
        foot = base + wp.quat_rotate(rot, p)
        v = v_base + wp.quat_rotate(rot, dp + wp.cross(w, p))
        clearance = foot[2] - FOOT_RADIUS - grid_height(grid, foot[0], foot[1])
        total += wp.max(target - clearance, 0.0) * wp.sqrt(v[0] * v[0] + v[1] * v[1])
    shortfall_out[env] = total


def launch_swing_clearance(z, ang_vel_b, grid, target, shortfall, device):
    """``shortfall`` (N,) = the sum over feet of how far [m] the foot sphere's bottom is below ``target``
    over the terrain under it, times the foot's planar speed in the world [m/s], from the generalized
    state ``z`` (N, 36) and the body-frame angular velocity ``ang_vel_b`` (N, 3)."""
    wp.launch(
        swing_clearance_kernel,
        dim=shortfall.shape[0],
        inputs=[z, ang_vel_b, grid, float(target)],
        outputs=[shortfall],
        device=device,
    )
