"""ur5_driver without other processes: request parsing, the result message, and the node's refusals."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from defnet_core.config import load_yaml
from defnet_core.robot import ExecutionResult, Outcome, RobotConfig, UR_JOINT_NAMES
from defnet_ros.conversions import points_to_pose_array
from defnet_ros.sim_graph import graph_environment
from defnet_ros.ur5_driver import (LATCHED, PROGRAM_RUNNING_TOPIC, RELIABLE, REQUEST_TOPIC, TRAJECTORY_TOPIC,
                                   RequestError, Ur5Driver, parse_request, parse_result, request_frames,
                                   result_message, trajectory_message)
from test.defnet_core.robot.conftest import Pge50Emulator

REPO = Path(__file__).resolve().parents[2]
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


def test_trajectory_message_times_and_positions():
    positions = np.arange(12, dtype=float).reshape(2, 6)
    msg = trajectory_message(UR_JOINT_NAMES, np.array([0.0, 1.5]), positions, np.zeros((2, 6)))
    assert msg.joint_names == list(UR_JOINT_NAMES)
    assert (msg.points[1].time_from_start.sec, msg.points[1].time_from_start.nanosec) == (1, 500_000_000)
    assert list(msg.points[1].positions) == positions[1].tolist()
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (0, 0)   # start now


@pytest.fixture
def context(monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=10 + os.getpid() % 90)
    yield context
    rclpy.try_shutdown(context=context)


def capture(node, **overrides):
    """Record what the driver answers and sends to the controller, without subscriber processes."""
    node.results, node.trajectories = [], []
    node.result_pub.publish = node.results.append
    node.trajectory_pub.publish = node.trajectories.append
    return node


@pytest.fixture
def driver(context):
    node = capture(Ur5Driver(context=context))
    yield node
    node.destroy_node()


def robot_ready(driver, joints=None, velocities=()):
    """ur_robot_driver's state: joints (home by default) and the External Control program running."""
    joints = RobotConfig.load().motion.home_joints if joints is None else joints
    driver.on_joint_state(JointState(name=list(UR_JOINT_NAMES), position=list(joints), velocity=list(velocities)))
    driver.backend.on_program_running(True)


def wait_for(condition, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_an_unknown_back_end_is_refused_at_start(context):
    with pytest.raises(ValueError, match="backend must be one of .* got 'serial'"):
        Ur5Driver(context=context, parameter_overrides=[Parameter("backend", value="serial")])


def test_every_parameter_is_read_only_after_start(driver):
    # the back end, the gripper and the config files are built once: a later set would change nothing
    names = driver.list_parameters([], 0).names
    assert {"backend", "gripper", "robot_file"} <= set(names)
    for name in names:
        if name != "use_sim_time":
            result = driver.set_parameters([Parameter(name, value=driver.get_parameter(name).value)])[0]
            assert not result.successful and "read-only" in result.reason, name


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
    robot_ready(driver)
    driver.on_request(request_msg([[0.4, 0.0, 0.01], [0.5, 0.0, 0.01]]))
    assert driver.results == []          # accepted: executing in the worker thread
    # no controller answers: after joint_state_timeout_s (0.5 s) the backend stops and reports
    wait_for(lambda: driver.results)
    success, outcome, message = parse_result(driver.results[0])
    assert (success, outcome) == (False, "motion fault")
    assert "no joint state" in message and "stopped the arm" in message
    hold = driver.trajectories[-1]   # the stop: a hold at the joints last heard, not an empty message
    assert len(hold.points) == 1 and list(hold.points[0].positions) == list(RobotConfig.load().motion.home_joints)


def test_a_second_request_while_one_runs_is_refused_and_stop_ends_the_first(driver):
    robot_ready(driver)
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
    assert "nothing sent" in response.message and driver.trajectories == []   # no joint state to hold at


def test_the_stop_service_holds_the_measured_joints(driver):
    joints = np.array(RobotConfig.load().motion.home_joints) + [0.05, 0, 0, 0, 0, 0]
    # shoulder pan at 0.8 rad/s: reached at rest in 4 x 0.8 / 10 rad/s^2 = 0.32 s
    robot_ready(driver, joints, velocities=[0.8, 0, 0, 0, 0, 0])
    response = driver.on_stop(Trigger.Request(), Trigger.Response())
    assert response.success and "hold at the measured joints in 0.32 s sent" in response.message
    [hold] = driver.trajectories
    assert hold.joint_names == list(UR_JOINT_NAMES) and len(hold.points) == 1
    np.testing.assert_allclose(hold.points[0].positions, joints, atol=1e-12)
    assert list(hold.points[0].velocities) == [0.0] * 6
    assert (hold.points[0].time_from_start.sec, hold.points[0].time_from_start.nanosec) == (0, 320_000_000)


def test_while_the_program_is_not_running_a_request_is_refused_and_nothing_is_sent(driver):
    robot_ready(driver)
    driver.backend.on_program_running(False)
    driver.on_request(request_msg([[0.4, 0.0, 0.01], [0.5, 0.0, 0.01]]))
    wait_for(lambda: driver.results)
    success, outcome, message = parse_result(driver.results[0])
    assert (success, outcome) == (False, "refused")
    assert "External Control program is not running" in message
    assert driver.trajectories == []


@pytest.fixture
def pge50_emulator():
    emulator = Pge50Emulator()   # the PGE-50-26's registers, RTU over TCP
    emulator.start()
    yield emulator
    emulator.stop()


@pytest.fixture
def modbus_driver(context, tmp_path, pge50_emulator):
    robot = load_yaml("robot.yaml")
    robot["gripper"].update(port=f"tcp://127.0.0.1:{pge50_emulator.port}", poll_period_s=0.001)
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(robot))
    node = capture(Ur5Driver(context=context, parameter_overrides=[
        Parameter("gripper", value="modbus"), Parameter("robot_file", value=str(tmp_path / "robot.yaml"))]))
    node.gripper_states = []
    node.gripper_state_pub.publish = node.gripper_states.append
    yield node
    node.destroy_node()
    node.gripper.client.close()


def test_the_modbus_gripper_is_initialised_only_on_activation(modbus_driver, pge50_emulator):
    assert pge50_emulator.writes == []   # the constructor sent nothing
    robot_ready(modbus_driver)
    modbus_driver.on_request(request_msg([[0.4, 0.0, 0.01], [0.5, 0.0, 0.01]]))
    wait_for(lambda: modbus_driver.results)
    success, outcome, message = parse_result(modbus_driver.results[0])
    assert (success, outcome) == (False, "refused") and "not initialised" in message
    assert modbus_driver.trajectories == [] and pge50_emulator.writes == []

    response = modbus_driver.on_activate_gripper(Trigger.Request(), Trigger.Response())

    assert response.success, response.message
    assert "PGE-50 initialised: grip state ARRIVED, opening 500/1000" == response.message
    assert pge50_emulator.writes[0] == (0x0100, 0xA5)
    assert [msg.data for msg in modbus_driver.gripper_states] == [1]   # /pge50/state: arrived


def test_activating_the_topic_gripper_is_a_no_op(driver):
    response = driver.on_activate_gripper(Trigger.Request(), Trigger.Response())
    assert response.success and "needs no initialisation" in response.message


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_mid_motion_sends_the_hold_before_the_driver_exits(context, tmp_path, signum):
    """The driver in its own process: its stop must go out while its context is still up."""
    domain_id = 10 + os.getpid() % 90
    log = tmp_path / "ur5_driver.log"
    home = list(RobotConfig.load().motion.home_joints)
    node = rclpy.create_node("test_signal", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    trajectories = []
    node.create_subscription(JointTrajectory, TRAJECTORY_TOPIC, trajectories.append, RELIABLE)
    diagnostics = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, RELIABLE)
    joint_pub = node.create_publisher(JointState, "/joint_states", RELIABLE)
    node.create_publisher(Bool, PROGRAM_RUNNING_TOPIC, LATCHED).publish(Bool(data=True))
    requests = node.create_publisher(PoseArray, REQUEST_TOPIC, RELIABLE)
    node.create_timer(0.02, lambda: joint_pub.publish(JointState(name=list(UR_JOINT_NAMES), position=home)))
    with open(log, "w") as out:
        process = subprocess.Popen([sys.executable, "-m", "defnet_ros.ur5_driver"], env=graph_environment(domain_id),
                                   cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    try:
        def spin_until(condition, what, timeout_s=60.0):
            deadline = time.monotonic() + timeout_s
            while not condition():
                assert time.monotonic() < deadline, f"timed out waiting for {what}:\n{log.read_text()}"
                executor.spin_once(timeout_sec=0.05)

        # ready: it hears the joint states and the program running (its diagnostics say so)
        spin_until(lambda: requests.get_subscription_count() > 0 and any(
            s.level == DiagnosticStatus.OK and {"key": "program_running", "value": "true"} in
            [{"key": kv.key, "value": kv.value} for kv in s.values] for d in diagnostics for s in d.status),
            "the driver to come up")
        requests.publish(request_msg([[0.4, 0.0, 0.01], [0.5, 0.0, 0.01]], stamp=node.get_clock().now().to_msg()))
        spin_until(lambda: trajectories, "the first trajectory")
        assert len(trajectories[0].points) > 100   # the motion, executing

        os.kill(process.pid, signum)
        spin_until(lambda: len(trajectories) >= 2, "the stop")
        assert process.wait(timeout=15) == 0, log.read_text()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10)
        executor.shutdown()
        node.destroy_node()
    hold = trajectories[1]
    assert len(hold.points) == 1 and list(hold.points[0].positions) == home
    assert list(hold.points[0].velocities) == [0.0] * 6
    text = log.read_text()
    assert f"{signal.Signals(signum).name} received: hold at the measured joints" in text
    assert "RCLError" not in text and "Traceback" not in text
