import numpy as np
import pytest

from defnet_core.robot.config import MotionConfig, RobotConfig, SafetyConfig
from defnet_core.robot.errors import SafetyError
from defnet_core.robot.pick_place import PickPlacePlanner
from defnet_core.robot.safety import EmergencyStop
from defnet_core.robot.trajectory import JointTrajectory

CONFIG = RobotConfig()
HOME = np.array(CONFIG.motion.home_joints)


@pytest.fixture(scope="module")
def planner():
    return PickPlacePlanner(CONFIG)


def _refusal(planner, grasp, place, frame="table", **kwargs):
    with pytest.raises(SafetyError) as info:
        planner.plan(grasp, place, HOME, frame=frame, **kwargs)
    return info.value


def test_outside_the_workspace_box_is_refused(planner):
    error = _refusal(planner, [0.1, 0.0, 0.01], [0.9, 0.0, 0.01], frame="base_link")
    assert error.check == "workspace box"
    assert "place at [0.9, 0.0, 0.01]" in str(error)


def test_below_the_table_is_refused(planner):
    error = _refusal(planner, [0.0, 0.0, -0.005], [0.1, 0.0, 0.01])
    assert error.check == "height above table" and error.value == pytest.approx(-0.005)
    assert "-0.0050 m above the table" in str(error)


def test_nan_pose_is_refused(planner):
    error = _refusal(planner, [0.0, np.nan, 0.01], [0.1, 0.0, 0.01])
    assert error.check == "finite pose" and "nan" in str(error)


def test_unreachable_pose_is_refused():
    # A box that lets a target 1.2 m out through: only IK can tell that the arm does not reach it.
    wide = RobotConfig(safety=SafetyConfig(workspace_min=(-2.0, -2.0, -0.01), workspace_max=(2.0, 2.0, 1.0)))
    error = _refusal(PickPlacePlanner(wide), [0.45, 0.0, 0.01], [1.2, 0.0, 0.01], frame="base_link")
    assert error.check == "reachability" and "unreachable" in str(error)


def test_over_velocity_is_refused(planner):
    # Straight lines at 1 m/s: the descent to the grasp needs joint velocities beyond velocity_max.
    fast = RobotConfig(motion=MotionConfig(cartesian_speed_m_s=1.0, cartesian_acceleration_m_s2=10.0,
                                           cartesian_jerk_m_s3=1000.0))
    error = _refusal(PickPlacePlanner(fast), [-0.2, 0.0, 0.01], [0.2, 0.0, 0.01])
    assert error.check == "joint velocity limits"
    assert "exceeds the limit" in str(error) and abs(error.value) > 1.5


def test_trajectory_checks_name_the_sample(planner):
    checker = planner.safety
    times = np.array([0.0, 0.01])
    still = np.stack([HOME, HOME])
    too_fast = np.zeros((2, 6))
    too_fast[1, 2] = 1.6  # elbow, limit 1.5 rad/s
    with pytest.raises(SafetyError, match=r"sample 1 \(t=0.010 s\): joint 2 at 1.6000 rad/s exceeds the limit 1.5"):
        checker.check_trajectory(JointTrajectory(times, still, too_fast))
    jump = still.copy()
    jump[1, 0] += 0.1  # 0.1 rad in 10 ms = 10 rad/s
    with pytest.raises(SafetyError, match="continuity.*joint 0 steps 0.1000 rad"):
        checker.check_trajectory(JointTrajectory(times, jump, np.zeros((2, 6))))
    beyond = still.copy()
    beyond[:, 2] = 3.2  # elbow limit pi
    with pytest.raises(SafetyError, match="joint position limits.*joint 2 at 3.2000 rad"):
        checker.check_trajectory(JointTrajectory(times, beyond, np.zeros((2, 6))))
    below = planner.kinematics.fk(HOME)
    below[2, 3] = -0.01
    down = planner.kinematics.ik(below, HOME)
    with pytest.raises(SafetyError, match="height above table"):
        checker.check_trajectory(JointTrajectory([0.0], [down], np.zeros((1, 6))))


def test_emergency_stop_latches_until_reset():
    stop = EmergencyStop()
    assert not stop.is_set()
    stop.trigger("operator")
    stop.trigger("second")
    assert stop.is_set() and stop.reason == "operator"
    stop.reset()
    assert not stop.is_set() and stop.reason == ""


def test_a_fold_of_no_length_is_refused(planner):
    error = _refusal(planner, [0.0, 0.0, 0.01], [0.0005, 0.0, 0.01])
    assert error.check == "fold length" and error.value == pytest.approx(0.0005)
