import numpy as np
import pytest

from defnet_core.robot.config import JointLimitsConfig, MotionConfig
from defnet_core.robot.kinematics import Ur5Kinematics
from defnet_core.robot.trajectory import JointTrajectory, TrajectoryPlanner

LIMITS = JointLimitsConfig()
MOTION = MotionConfig()
HOME = np.array(MOTION.home_joints)


@pytest.fixture(scope="module")
def planner():
    return TrajectoryPlanner(Ur5Kinematics(), LIMITS, MOTION)


def _assert_within_limits_and_continuous(trajectory):
    dt = 1.0 / MOTION.sample_rate_hz
    assert np.all(np.diff(trajectory.times) <= dt + 1e-9)
    assert np.all(np.abs(trajectory.velocities) <= np.array(LIMITS.velocity_max) + 1e-9)
    assert np.all(trajectory.positions >= np.array(LIMITS.position_min))
    assert np.all(trajectory.positions <= np.array(LIMITS.position_max))
    # Positions and velocities agree: each step is the trapezoid of the two sampled velocities.
    steps = np.diff(trajectory.positions, axis=0)
    trapezoid = 0.5 * (trajectory.velocities[1:] + trajectory.velocities[:-1]) * np.diff(trajectory.times)[:, None]
    np.testing.assert_allclose(steps, trapezoid, atol=2e-4)


def test_joint_move_is_rest_to_rest_within_limits(planner):
    goal = HOME + np.array([0.8, -0.3, 0.4, 0.2, -0.5, 1.5])
    move = planner.joint_move(HOME, goal)
    np.testing.assert_allclose(move.start, HOME)
    np.testing.assert_allclose(move.goal, goal, atol=1e-9)
    np.testing.assert_allclose(move.velocities[[0, -1]], 0.0, atol=1e-9)
    _assert_within_limits_and_continuous(move)
    # At a fraction of the limit: the 1.5 rad wrist_3 move cannot take under 1.5 / (fraction * 2) s.
    wrist_speed = MOTION.transit_velocity_fraction * LIMITS.velocity_max[5]
    assert move.duration >= 1.5 / wrist_speed
    assert np.abs(move.velocities).max(axis=0)[5] <= wrist_speed + 1e-9


def test_cartesian_line_is_straight_with_fixed_orientation(planner):
    kin = planner.kinematics
    start = kin.fk(HOME)
    goal = start[:3, 3] + np.array([0.05, -0.04, -0.2])
    line = planner.cartesian_line(HOME, goal)
    _assert_within_limits_and_continuous(line)
    direction = (goal - start[:3, 3]) / np.linalg.norm(goal - start[:3, 3])
    for q in line.positions:
        pose = kin.fk(q)
        offset = pose[:3, 3] - start[:3, 3]
        np.testing.assert_allclose(offset, (offset @ direction) * direction, atol=1e-6)  # on the line
        np.testing.assert_allclose(pose[:3, :3], start[:3, :3], atol=1e-6)
    np.testing.assert_allclose(kin.fk(line.goal)[:3, 3], goal, atol=1e-6)
    # A 1-D ruckig profile: the TCP speed never exceeds the configured Cartesian speed.
    speeds = [np.linalg.norm(kin.jacobian(q)[:3] @ v) for q, v in zip(line.positions, line.velocities)]
    assert max(speeds) <= MOTION.cartesian_speed_m_s + 1e-6
    assert max(speeds) > 0.9 * MOTION.cartesian_speed_m_s  # 0.21 m is long enough to reach it


def test_chain_joins_segments_and_refuses_a_gap(planner):
    first = planner.joint_move(HOME, HOME + 0.2, "a")
    second = planner.joint_move(first.goal, HOME, "b")
    both = JointTrajectory.chain([first, second])
    assert both.duration == pytest.approx(first.duration + second.duration)
    assert len(both.times) == len(first.times) + len(second.times) - 1
    assert [name for name, _, _ in both.segments] == ["a", "b"]
    assert both.segments[1][1] == pytest.approx(first.duration)
    with pytest.raises(ValueError, match="starts 0.2"):
        JointTrajectory.chain([first, planner.joint_move(HOME, HOME + 0.1)])


def test_positions_at_interpolates_and_clamps():
    trajectory = JointTrajectory([0.0, 1.0], [np.zeros(6), np.ones(6)], np.zeros((2, 6)))
    np.testing.assert_allclose(trajectory.positions_at([0.25, 2.0]), [[0.25] * 6, [1.0] * 6])


def test_trajectory_refuses_bad_samples():
    with pytest.raises(ValueError, match="increase strictly"):
        JointTrajectory([0.0, 0.0], np.zeros((2, 6)), np.zeros((2, 6)))
    with pytest.raises(ValueError, match=r"positions must be finite, got .*nan.* at sample 1"):
        JointTrajectory([0.0, 1.0], [np.zeros(6), [np.nan] * 6], np.zeros((2, 6)))
    with pytest.raises(ValueError, match=r"\(2, 6\)"):
        JointTrajectory([0.0, 1.0], np.zeros((2, 5)), np.zeros((2, 6)))
