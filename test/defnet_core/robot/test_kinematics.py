import math

import numpy as np
import pytest

from defnet_core.robot.config import KinematicsConfig, RobotConfig
from defnet_core.robot.errors import IkError, SafetyError
from defnet_core.robot.kinematics import (Ur5Kinematics, base_link_to_rtde_base, grasp_rotation, pose_from, rtde_pose_vector,
                                          rtde_base_to_base_link, top_down_rotation)

HOME = np.array(RobotConfig().motion.home_joints)


@pytest.fixture(scope="module")
def kin():
    return Ur5Kinematics()


def test_zero_pose_matches_the_ur5_dimensions(kin):
    # UR5 DH: a2 = 0.425, a3 = 0.39225, d1 = 0.089159, d4 = 0.10915, d5 = 0.09465, d6 = 0.0823;
    # at zero joints the arm lies along base_link +x and tool0 points along +y.
    tool0 = kin.frame_pose(np.zeros(6), "tool0")
    np.testing.assert_allclose(tool0[:3, 3], [0.425 + 0.39225, 0.10915 + 0.0823, 0.089159 - 0.09465], atol=1e-9)
    np.testing.assert_allclose(tool0[:3, 2], [0, 1, 0], atol=1e-9)
    # The TCP is 0.15 m further along tool0 z.
    np.testing.assert_allclose(kin.fk(np.zeros(6))[:3, 3], tool0[:3, 3] + [0, 0.15, 0], atol=1e-9)


def test_home_points_the_tcp_down_over_the_table_centre(kin):
    pose = kin.fk(HOME)
    np.testing.assert_allclose(pose[:3, 3], [0.45, 0.0, 0.35], atol=1e-3)
    np.testing.assert_allclose(pose[:3, 2], [0, 0, -1], atol=1e-3)


def test_configurable_tcp_offset():
    kin = Ur5Kinematics(KinematicsConfig(tcp_offset_in_flange=(0.0, 0.0, 0.05)))
    tool0 = kin.frame_pose(HOME, "tool0")
    np.testing.assert_allclose(kin.fk(HOME)[:3, 3], tool0[:3, 3] + 0.05 * tool0[:3, 2], atol=1e-12)


def test_rtde_base_is_base_link_turned_half_a_turn(kin):
    np.testing.assert_allclose(base_link_to_rtde_base([0.45, 0.1, 0.2]), [-0.45, -0.1, 0.2])
    pose = kin.fk(HOME)
    in_base = base_link_to_rtde_base(pose)
    # The URDF's own `base` frame gives the same answer.
    np.testing.assert_allclose(in_base, np.linalg.inv(kin.frame_pose(HOME, "base")) @ pose, atol=1e-9)
    np.testing.assert_allclose(rtde_base_to_base_link(in_base), pose, atol=1e-12)


def test_fk_ik_round_trip_on_random_configurations(kin):
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = HOME + rng.uniform(-0.6, 0.6, 6)
        seed = q + rng.uniform(-0.1, 0.1, 6)
        solution = kin.ik(kin.fk(q), seed)
        np.testing.assert_allclose(kin.fk(solution), kin.fk(q), atol=1e-6)
        np.testing.assert_allclose(solution, q, atol=1e-4)  # a seed this close finds the same branch


def test_top_down_rotation_closes_the_jaws_along_the_direction():
    rotation = top_down_rotation([0.0, 2.0])
    np.testing.assert_allclose(rotation[:, 1], [0, 1, 0], atol=1e-12)   # jaws close along TCP y
    np.testing.assert_allclose(rotation[:, 2], [0, 0, -1], atol=1e-12)  # TCP z down
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    # The fold from (0.5, 0.1) to (0.4, 0.0): the jaws close along (-1, -1)/sqrt(2), across the crease.
    np.testing.assert_allclose(grasp_rotation([0.5, 0.1], [0.4, 0.0])[:, 1], [-math.sqrt(0.5), -math.sqrt(0.5), 0])
    with pytest.raises(ValueError, match="1 mm"):
        grasp_rotation([0.5, 0.1], [0.5, 0.1])


def test_wrist_takes_the_whole_turn_nearest_the_seed(kin):
    target = kin.fk(HOME)
    seed = HOME.copy()
    seed[5] = HOME[5] + 2 * math.pi  # 6.038, inside the +-2 pi limits: taken as it is
    assert kin.ik(target, seed)[5] == pytest.approx(seed[5], abs=1e-6)
    seed[5] = -6.2  # nearest equivalent HOME[5] - 2 pi = -6.528 is beyond -2 pi: one turn back in
    assert kin.ik(target, seed)[5] == pytest.approx(HOME[5], abs=1e-6)


def test_half_turn_symmetric_grasp_keeps_the_wrist_near_the_seed(kin):
    rotation = kin.fk(HOME)[:3, :3]
    twin = rotation @ np.diag([-1.0, -1.0, 1.0])  # the same jaws turned pi about TCP z
    target = pose_from(twin, [0.45, 0.05, 0.2])
    assert abs(kin.ik(target, HOME)[5] - HOME[5]) == pytest.approx(math.pi, abs=0.3)
    assert abs(kin.ik(target, HOME, half_turn_symmetric=True)[5] - HOME[5]) < 0.3


def test_unreachable_pose_raises_ik_error(kin):
    with pytest.raises(IkError, match="unreachable") as info:
        kin.ik(pose_from(np.eye(3), [1.5, 0.0, 0.3]), HOME)
    assert isinstance(info.value, SafetyError) and info.value.check == "reachability"


def test_bad_poses_and_joints_are_refused(kin):
    with pytest.raises(ValueError, match="finite 4x4"):
        kin.ik(pose_from(np.eye(3), [np.nan, 0.0, 0.3]), HOME)
    with pytest.raises(ValueError, match="not a rotation"):
        kin.ik(pose_from(2 * np.eye(3), [0.4, 0.0, 0.3]), HOME)
    with pytest.raises(ValueError, match="6 finite joint angles"):
        kin.fk([0.0] * 5)


def test_rtde_pose_vector_is_in_base_with_a_rotation_vector():
    # Jaws along base_link -x: in base_link x_tcp = -y, y_tcp = -x, z_tcp = -z; in base (x, y negated)
    # that is x_tcp = +y, y_tcp = +x, z_tcp = -z: half a turn about (1, 1, 0) / sqrt(2).
    pose = pose_from(top_down_rotation([-1.0, 0.0]), [0.45, 0.1, 0.2])
    x, y, z, rx, ry, rz = rtde_pose_vector(pose)
    assert (x, y, z) == pytest.approx((-0.45, -0.1, 0.2))
    half_turn = math.pi / math.sqrt(2)
    assert (abs(rx), abs(ry), rz) == pytest.approx((half_turn, half_turn, 0.0), abs=1e-9)
    assert rx * ry > 0
