"""Unitree Go1 constants: joint order, default pose, actuator limits, link names.

Everything numeric about the robot lives here (one constants file per robot, as mjlab and Isaac
Lab do); configs reference these values instead of repeating them.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

MJCF_PATH: Path = Path(str(resources.files("pepc_warp") / "assets" / "go1.xml"))
"""The project's own MJCF of the Go1 (collision primitives only)."""

LEGS = ("FL", "FR", "RL", "RR")
"""Leg order used by every joint-indexed array in pepc-warp."""

JOINT_NAMES = tuple(f"{leg}_{part}_joint" for leg in LEGS for part in ("hip", "thigh", "calf"))
"""The 12 actuated joints, FL, FR, RL, RR x (hip, thigh, calf)."""

FOOT_SHAPES = tuple(f"{leg}_foot" for leg in LEGS)
"""Collision sphere of each foot (radius :data:`FOOT_RADIUS`), at the calf tip."""

FOOT_RADIUS = 0.023
"""Foot sphere radius [m]."""

CALF_TO_FOOT = (0.0, 0.0, -0.213)
"""Foot centre in the calf body frame [m]."""

HIP_OFFSETS = ((0.1881, 0.04675, 0.0), (0.1881, -0.04675, 0.0), (-0.1881, 0.04675, 0.0), (-0.1881, -0.04675, 0.0))
"""Hip joint of each leg (:data:`LEGS` order) in the trunk frame [m]; the hip turns about x."""

THIGH_OFFSET_Y = 0.08
"""Thigh joint in the hip frame, along y: + on the left legs, - on the right [m]; thigh and calf
turn about y."""

THIGH_LENGTH = 0.213
"""Thigh joint to calf joint, along the thigh's -z [m] (the calf joint to the foot is
:data:`CALF_TO_FOOT`)."""

NQ = 18
"""Generalized coordinates q: base position (3), roll-pitch-yaw (3), joints (12)."""
NU = 12
"""Actuated joints (the actions and the torques u); ``B u = [0_6, u]``."""
NROOT = NQ - NU
"""Unactuated root coordinates; ``tau[:NROOT]`` is the root force."""
NZ = 2 * NQ
"""Full state z = [q, qdot]."""

TOTAL_MASS = 12.7434
"""Total mass of the model [kg] (trunk 5.204 kg)."""

TRUNK_MASS = 5.204

# Default standing pose (legged_gym / Isaac Lab Go1 convention): hips +-0.1 (left +, right -),
# thighs 0.8 front / 1.0 rear, calves -1.5.
DEFAULT_JOINT_POS = np.array([0.1, 0.8, -1.5, -0.1, 0.8, -1.5, 0.1, 1.0, -1.5, -0.1, 1.0, -1.5], dtype=np.float32)
"""Default (nominal) joint angles [rad], shape (12,)."""

JOINT_LOWER = np.array([-0.863, -0.686, -2.818] * 4, dtype=np.float32)
JOINT_UPPER = np.array([0.863, 4.501, -0.888] * 4, dtype=np.float32)
"""Joint ranges [rad] (Menagerie's Go1), shape (12,)."""

TORQUE_LIMIT = np.array([23.7, 23.7, 35.55] * 4, dtype=np.float32)
"""Motor torque limits [N m] (Unitree spec: 23.7 hip/thigh, 35.55 knee), shape (12,)."""

VELOCITY_LIMIT = 30.1
"""Motor speed limit [rad/s] (about 30 rad/s by the Unitree spec)."""

BASE_SPAWN_HEIGHT = 0.35
"""Base height at reset [m]: the robot drops a few centimetres onto its feet."""

NOMINAL_BASE_HEIGHT = 0.30
"""Base height standing in :data:`DEFAULT_JOINT_POS` under the default PD gains [m]."""

TRUNK_BODY = "trunk"
"""Name of the floating base body."""

HEAD_SHAPES = ("head_face", "head_eye_left", "head_eye_right", "head_chin", "head_top")
"""The head's collision geoms on the trunk body, 25 cm ahead of its centre (Menagerie's Go1: a face
box, two eye capsules, a chin capsule 5 cm below the trunk's axis and a top capsule)."""

HEAD_CLEARANCE_POINTS = ((0.25, 0.0, -0.06), (0.25, 0.06, -0.06), (0.25, -0.06, -0.06), (0.30, 0.0, -0.06))
"""Trunk-frame points [m] whose lowest height over the terrain is the head's clearance: the bottom of
the chin capsule at its centre and both ends, and 5 cm ahead of its centre (where the next riser meets
the head first)."""

PENALIZED_CONTACT_BODIES = (
    "FL_thigh",
    "FR_thigh",
    "RL_thigh",
    "RR_thigh",
    "FL_calf",
    "FR_calf",
    "RL_calf",
    "RR_calf",
)
"""Bodies whose ground contact counts as a collision penalty (legged_gym: thighs and calves)."""

DEFAULT_KP = 40.0
DEFAULT_KD = 1.0
"""Default PD gains [N m/rad], [N m s/rad] of the joint actuators (see ``ActuatorConfig``)."""

ACTION_SCALE = 0.25
"""Joint target = DEFAULT_JOINT_POS + ACTION_SCALE * action."""

TRACKING_SIGMA = 0.25
"""Width of legged_gym's velocity-tracking rewards ``exp(-err^2 / sigma)`` [(m/s)^2, (rad/s)^2]: the
env's reward and the planners' command-tracking term."""

CONTROL_DT = 0.02
"""Policy / planner step [s] (sim dt 0.005 x decimation 4)."""
