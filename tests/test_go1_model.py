"""The project's Go1 MJCF loads in Newton with the right mass, joints, ranges and limits."""

import numpy as np
import pytest

from pepc_warp.envs import ActuatorConfig, build_robot
from pepc_warp.robots import go1


@pytest.fixture(scope="module")
def robot():
    return build_robot(str(go1.MJCF_PATH))


def test_total_mass(robot):
    assert sum(robot.body_mass) == pytest.approx(12.74, abs=0.01)
    trunk = [m for m, label in zip(robot.body_mass, robot.body_label, strict=False) if label.endswith("/trunk")]
    assert trunk == [pytest.approx(go1.TRUNK_MASS)]


def test_joint_order_and_ranges(robot):
    names = [label.rsplit("/", 1)[-1] for label in robot.joint_label[1:]]
    assert tuple(names) == go1.JOINT_NAMES
    assert names[:3] == ["FL_hip_joint", "FL_thigh_joint", "FL_calf_joint"]
    lower = np.array(robot.joint_limit_lower[6:])
    upper = np.array(robot.joint_limit_upper[6:])
    np.testing.assert_allclose(lower, [-0.863, -0.686, -2.818] * 4, atol=1e-6)
    np.testing.assert_allclose(upper, [0.863, 4.501, -0.888] * 4, atol=1e-6)
    np.testing.assert_allclose(robot.joint_armature[6:], 0.01, atol=1e-9)


def test_torque_limits():
    limits = np.array(ActuatorConfig().torque_limits)
    np.testing.assert_allclose(limits, [23.7, 23.7, 35.55] * 4)


def test_default_pose_inside_limits():
    assert np.all(go1.DEFAULT_JOINT_POS > go1.JOINT_LOWER) and np.all(go1.DEFAULT_JOINT_POS < go1.JOINT_UPPER)


def test_bad_robot_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        build_robot(str(tmp_path / "missing.xml"))
    bad = tmp_path / "robot.obj"
    bad.write_text("x")
    with pytest.raises(ValueError, match="MJCF"):
        build_robot(str(bad))
