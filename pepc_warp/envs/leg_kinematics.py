"""The Go1's leg forward kinematics as Warp functions (the torch reference is ``rewards.feet_b``)."""

from __future__ import annotations

import warp as wp

from pepc_warp.envs.observations import Z_JOINT_POS_AT, Z_JOINT_VEL_AT
from pepc_warp.robots import go1

_HIP_X, _HIP_Y = go1.HIP_OFFSETS[0][:2]
if go1.HIP_OFFSETS != tuple((sx * _HIP_X, sy * _HIP_Y, 0.0) for sx in (1, -1) for sy in (1, -1)):
    raise ValueError("foot_trunk assumes hips mirrored about the trunk's x and y axes (FL, FR, RL, RR)")
HIP_X = wp.constant(_HIP_X)
HIP_Y = wp.constant(_HIP_Y)
THIGH_Y = wp.constant(go1.THIGH_OFFSET_Y)
THIGH_L = wp.constant(go1.THIGH_LENGTH)
CALF_L = wp.constant(-go1.CALF_TO_FOOT[2])


@wp.func
def foot_trunk(z_in: wp.array2d[float], env: int, leg: int):
    """Foot centre of leg ``leg`` in the trunk frame and its rate from the joint velocities alone, from
    row ``env`` of the generalized state: the hip (x axis), thigh and calf (y axes) chain."""
    j = Z_JOINT_POS_AT + 3 * leg
    jd = Z_JOINT_VEL_AT + 3 * leg
    a, t, c = z_in[env, j], z_in[env, j + 1], z_in[env, j + 2]
    ad, td, tcd = z_in[env, jd], z_in[env, jd + 1], z_in[env, jd + 1] + z_in[env, jd + 2]
    fore = wp.where(leg < 2, 1.0, -1.0)
    side = wp.where(leg % 2 == 0, 1.0, -1.0)
    st, ct, stc, ctc = wp.sin(t), wp.cos(t), wp.sin(t + c), wp.cos(t + c)
    kx = -THIGH_L * st - CALF_L * stc
    kz = -THIGH_L * ct - CALF_L * ctc
    kxd = -THIGH_L * ct * td - CALF_L * ctc * tcd
    kzd = THIGH_L * st * td + CALF_L * stc * tcd
    y = side * THIGH_Y
    sa, ca = wp.sin(a), wp.cos(a)
    p = wp.vec3(fore * HIP_X + kx, side * HIP_Y + y * ca - kz * sa, y * sa + kz * ca)
    dp = wp.vec3(kxd, -(y * sa + kz * ca) * ad - kzd * sa, (y * ca - kz * sa) * ad + kzd * ca)
    return p, dp
