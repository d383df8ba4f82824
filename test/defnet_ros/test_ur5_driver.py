"""ur5_driver without other processes: request parsing, the result message, and the node's refusals."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from defnet_core.robot import ExecutionResult, Outcome, RobotConfig, UR_JOINT_NAMES
from defnet_ros.conversions import points_to_pose_array
from defnet_ros.ur5_driver import (RequestError, Ur5Driver, parse_request, parse_result, request_frames,
                                   result_message, trajectory_message)

FRAMES = request_frames("kinect2_ir_optical_frame")
STAMP = TimeMsg(sec=12, nanosec=345)


def request_msg(points, frame_id="base_link", stamp=STAMP):
    msg = points_to_pose_array(np.array(points, dtype=np.float64))
    msg.header.frame_id, msg.header.stamp = frame_id, stamp
    return msg


def test_a_request_is_grasp_then_place_in_its_frame():
    request = parse_request(request_msg([[0.4, 0.1, 0.01], [0.5, -0.1, 0.02]], "table"), FRAMES)
    assert request.frame == "table" and request.frame_id == "table" and request.stamp == STAMP
    np.testing.assert_array_equal(request.grasp, [0.4, 0.1, 0.01])
    np.testing.assert_array_equal(request.place, [0.5, -0.1, 0.02])


@pytest.mark.parametrize("frame_id, frame", [("base_link", "base_link"), ("table", "table"),
                                             ("defnet_table", "table"), ("kinect2_ir_optical_frame", "camera")])
def test_known_frames(frame_id, frame):
    assert parse_request(request_msg([[0, 0, 0.9], [0.1, 0, 0.9]], frame_id), FRAMES).frame == frame


@pytest.mark.parametrize("msg, match", [
    (request_msg([[0.4, 0.0, 0.01]]), "2 poses .* got 1"),
    (request_msg([[0.4, 0.0, 0.01]] * 3), "2 poses .* got 3"),
    (request_msg([[0.4, 0.0, 0.01], [np.nan, 0.0, 0.01]]), r"place position \[nan, 0.0, 0.01\] is not finite"),
    (request_msg([[np.inf, 0.0, 0.01], [0.4, 0.0, 0.01]]), "grasp position .* not finite"),
    (request_msg([[0.4, 0.0, 0.01], [0.5, 0.0, 0.01]], "map"), "unknown frame 'map'"),
    (request_msg([[0.4, 0.0, 0.01], [0.5, 0.0, 0.01]], stamp=TimeMsg()), "must not be zero"),
])
def test_malformed_requests_are_refused_with_the_reason(msg, match):
    with pytest.raises(RequestError, match=match):
        parse_request(msg, FRAMES)


@pytest.mark.parametrize("result", [ExecutionResult(Outcome.DONE, "done in 5 steps", 5),
                                    ExecutionResult(Outcome.STOPPED, "emergency stop during the trajectory", 2)])
def test_the_result_carries_the_request_stamp_success_and_message(result):
    msg = result_message(STAMP, "table", result)
    assert msg.header.stamp == STAMP and msg.header.frame_id == "table"
    assert msg.status[0].level == (DiagnosticStatus.OK if result.success else DiagnosticStatus.ERROR)
    assert parse_result(msg) == (result.success, result.outcome.value, result.message)


def test_a_foreign_diagnostic_array_is_not_a_result():
    with pytest.raises(ValueError, match="ur5_driver/pick_place"):
        parse_result(DiagnosticArray(status=[DiagnosticStatus(name="kinect")]))


def test_trajectory_message_times_and_the_empty_stop():
    positions = np.arange(12, dtype=float).reshape(2, 6)
    msg = trajectory_message(UR_JOINT_NAMES, np.array([0.0, 1.5]), positions, np.zeros((2, 6)))
    assert msg.joint_names == list(UR_JOINT_NAMES)
    assert (msg.points[1].time_from_start.sec, msg.points[1].time_from_start.nanosec) == (1, 500_000_000)
    assert list(msg.points[1].positions) == positions[1].tolist()
    assert trajectory_message(UR_JOINT_NAMES, np.zeros(0), np.zeros((0, 6)), np.zeros((0, 6))).points == []


@pytest.fixture
def context(monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=10 + os.getpid() % 90)
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture
def driver(context):
    node = Ur5Driver(context=context)
    results = []
    node.result_pub.publish = results.append   # what the driver answers, without a subscriber process
    node.results = results
    yield node
    node.destroy_node()


def wait_for(condition, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_an_unknown_back_end_is_refused_at_start(context):
    with pytest.raises(ValueError, match="backend must be one of .* got 'serial'"):
        Ur5Driver(context=context, parameter_overrides=[Parameter("backend", value="serial")])


def test_a_malformed_request_is_answered_under_its_stamp(driver):
    driver.on_request(request_msg([[0.4, 0.0, 0.01]] * 3))
    [answer] = driver.results
    assert answer.header.stamp == STAMP
    assert parse_result(answer)[:2] == (False, "refused")


def test_without_joint_states_a_request_is_refused(driver):
    driver.on_request(request_msg([[0.4, 0.0, 0.01], [0.5, 0.0, 0.01]]))
    success, outcome, message = parse_result(driver.results[0])
    assert (success, outcome) == (False, "refused")
    assert "no joint state" in message


def test_joint_states_that_stop_mid_motion_end_it_with_a_fault(driver):
    home = RobotConfig.load().motion.home_joints
    driver.on_joint_state(JointState(name=list(UR_JOINT_NAMES), position=list(home)))
    driver.on_request(request_msg([[0.4, 0.0, 0.01], [0.5, 0.0, 0.01]]))
    assert driver.results == []          # accepted: executing in the worker thread
    # no controller answers: after joint_state_timeout_s (0.5 s) the backend stops and reports
    wait_for(lambda: driver.results)
    success, outcome, message = parse_result(driver.results[0])
    assert (success, outcome) == (False, "motion fault")
    assert "no joint state" in message and "stopped the arm" in message


def test_a_second_request_while_one_runs_is_refused_and_stop_ends_the_first(driver):
    home = RobotConfig.load().motion.home_joints
    driver.on_joint_state(JointState(name=list(UR_JOINT_NAMES), position=list(home)))
    driver.on_request(request_msg([[0.4, 0.0, 0.01], [0.5, 0.0, 0.01]]))
    second = TimeMsg(sec=13)
    driver.on_request(request_msg([[0.4, 0.0, 0.01], [0.5, 0.0, 0.01]], stamp=second))
    [busy] = driver.results
    assert busy.header.stamp == second
    assert parse_result(busy)[:2] == (False, "refused") and "busy" in parse_result(busy)[2]
    response = driver.on_stop(Trigger.Request(), Trigger.Response())
    assert response.success and "stopping" in response.message
    wait_for(lambda: len(driver.results) == 2)
    assert driver.results[1].header.stamp == STAMP
    assert parse_result(driver.results[1])[:2] == (False, "stopped")


def test_stop_while_idle_says_so(driver):
    response = driver.on_stop(Trigger.Request(), Trigger.Response())
    assert response.success and "no motion in progress" in response.message
