"""sim_cloth and ur5_driver as separate processes: one pick-and-place request folds a towel corner.

Issue 5's multi-process test: the driver plans and sends joint trajectories and gripper commands on
the real drivers' topics, the simulated cell executes them in simulated time, and the corner moves
only because the simulated gripper, carried by the UR5's forward kinematics, grasped it. Every
process started here is stopped by its pid, also when a test fails.
"""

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
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.duration import Duration
from rclpy.time import Time
from sensor_msgs.msg import JointState, PointCloud2
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from defnet_core.config import resolve_config_path
from defnet_core.robot import RobotConfig
from defnet_ros.conversions import points_to_pose_array
from defnet_ros.sim_graph import graph_environment
from defnet_ros.ur5_driver import REQUEST_TOPIC, RESULT_TOPIC, STOP_SERVICE, TRAJECTORY_TOPIC, parse_result
from sim_bridge.ros_node import PARTICLES_TOPIC, cloud_to_particles

REPO = Path(__file__).resolve().parents[2]
GRID = 9
STARTUP_TIMEOUT_S = 60.0   # wall seconds: two Python processes importing MuJoCo, Pinocchio, rclpy
RESULT_TIMEOUT_S = 90.0    # wall seconds for one pick-and-place on the 9x9 towel
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Graph:
    """The two node processes and a client node in this process, on a domain of this run's own."""

    def __init__(self, tmp: Path):
        self.domain_id = 10 + os.getpid() % 90
        self.env = graph_environment(self.domain_id)
        self.logs = tmp
        self.processes: dict[str, subprocess.Popen] = {}
        params = str(resolve_config_path("nodes.yaml"))
        self.start("sim_cloth", "--params-file", params, "-p", f"grid:={GRID}", "-p", "camera_rate_hz:=0.5",
                   "-p", "publish_color:=false", "-p", "seed:=3",
                   # in real time, so the stop test's requests land while a motion runs, not between segments
                   "-p", "real_time_factor:=1.0")
        self.start("ur5_driver", "--params-file", params, "-p", "use_sim_time:=true", "-p", "diagnostics_period_s:=0.2")

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # read when the context starts
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.node = rclpy.create_node("test_sim_driver", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.particles: list[PointCloud2] = []
        self.joint_states: list[JointState] = []
        self.results: list[DiagnosticArray] = []
        self.trajectories: list[JointTrajectory] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.node.create_subscription(PointCloud2, PARTICLES_TOPIC, self.particles.append, LATCHED)
        self.node.create_subscription(JointState, "/joint_states", self.joint_states.append, RELIABLE)
        self.node.create_subscription(DiagnosticArray, RESULT_TOPIC, self.results.append, RELIABLE)
        self.node.create_subscription(JointTrajectory, TRAJECTORY_TOPIC, self.trajectories.append, RELIABLE)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, RELIABLE)
        self.requests = self.node.create_publisher(PoseArray, REQUEST_TOPIC, RELIABLE)
        self.reset_client = self.node.create_client(Trigger, "/sim_cloth/reset")
        self.stop_client = self.node.create_client(Trigger, STOP_SERVICE)
        self.param_client = self.node.create_client(SetParameters, "/sim_cloth/set_parameters")
        self.raw_trajectories = self.node.create_publisher(JointTrajectory, TRAJECTORY_TOPIC, RELIABLE)

    def start(self, node: str, *ros_args: str) -> None:
        log = open(self.logs / f"{node}.log", "w")
        self.processes[node] = subprocess.Popen([sys.executable, "-m", f"defnet_ros.{node}", "--ros-args", *ros_args],
                                                env=self.env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)

    def spin_until(self, condition, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            for name, process in self.processes.items():
                if process.poll() is not None:
                    raise AssertionError(f"{name} exited with {process.returncode} while waiting for {what}:\n"
                                         + self.log(name))
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}\n"
                                     + "\n".join(self.log(name) for name in self.processes))
            self.executor.spin_once(timeout_sec=0.05)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)

    def log(self, node: str) -> str:
        return f"--- {node} ---\n" + (self.logs / f"{node}.log").read_text()[-4000:]

    def driver_ready(self) -> bool:
        """The driver's diagnostics say OK: it hears the sim's joint states and nothing is stopped."""
        return any(s.name == "ur5_driver" and s.level == DiagnosticStatus.OK
                   for d in self.diagnostics for s in d.status)

    def wait_ready(self) -> None:
        self.spin_until(lambda: self.reset_client.service_is_ready() and self.requests.get_subscription_count() > 0
                        and self.node.count_publishers(RESULT_TOPIC) > 0 and self.joint_states and self.particles
                        and self.driver_ready(), STARTUP_TIMEOUT_S, "both nodes to come up")

    def reset(self, expect_success: bool = True) -> str:
        future = self.reset_client.call_async(Trigger.Request())
        self.spin_until(future.done, 30.0, "/sim_cloth/reset")
        assert future.result().success == expect_success, future.result().message
        return future.result().message

    def fresh_particles(self) -> np.ndarray:
        """Particles published after now (base_link, vertex order of ClothSim)."""
        self.particles.clear()
        self.spin_until(lambda: len(self.particles) >= 1, 10.0, "a ground-truth particle message")
        return cloud_to_particles(self.particles[-1])

    def send(self, grasp, place, frame_id="base_link"):
        """Publish a request; returns its stamp."""
        stamp = self.node.get_clock().now().to_msg()
        msg = points_to_pose_array(np.array([grasp, place]))
        msg.header.stamp, msg.header.frame_id = stamp, frame_id
        self.requests.publish(msg)
        return stamp

    def result(self, stamp) -> tuple[bool, str, str]:
        answered = lambda: [r for r in self.results if r.header.stamp == stamp]  # noqa: E731
        self.spin_until(answered, RESULT_TIMEOUT_S, "the driver's result")
        return parse_result(answered()[0])

    def request(self, grasp, place, frame_id="base_link") -> tuple[bool, str, str]:
        return self.result(self.send(grasp, place, frame_id))

    def set_sim(self, name: str, value) -> None:
        """Set one of sim_cloth's parameters (the robot's state: speed_scaling, program_running)."""
        self.spin_until(self.param_client.service_is_ready, 10.0, "/sim_cloth/set_parameters")
        future = self.param_client.call_async(SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()]))
        self.spin_until(future.done, 10.0, f"setting sim_cloth's {name}")
        assert future.result().results[0].successful, future.result().results[0].reason

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        for process in self.processes.values():
            if process.poll() is None:
                os.kill(process.pid, signal.SIGINT)
        for process in self.processes.values():
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.kill(process.pid, signal.SIGKILL)
                process.wait(timeout=10)


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    graph = None
    try:
        graph = Graph(tmp_path_factory.mktemp("ros_logs"))
        graph.wait_ready()
        yield graph
    finally:
        if graph is not None:
            graph.close()


def test_one_request_folds_the_corner_onto_the_centre(graph):
    assert f"{GRID}x{GRID} towel from seed 3" in graph.reset()
    before = graph.fresh_particles()
    assert before.shape == (GRID * GRID, 3)
    corner = 0   # ClothSim's vertex 0: material corner (0, 0)
    centre = before[:, :2].mean(axis=0)
    assert np.linalg.norm(before[corner, :2] - centre) == pytest.approx(0.15 * np.sqrt(2), abs=0.01)
    place = np.array([*centre, before[:, 2].max() + 0.008])   # one towel layer above its middle

    success, outcome, message = graph.request(before[corner], place)

    assert success, message
    assert outcome == "done"
    after = graph.fresh_particles()
    assert np.linalg.norm(after[corner] - place) < 0.03
    far = GRID * GRID - 1     # the opposite corner stays where it was
    assert np.linalg.norm(after[far] - before[far]) < 0.01


def test_a_place_outside_the_workspace_is_refused_and_nothing_moves(graph):
    grasp = graph.fresh_particles()[0]
    graph.spin_until(lambda: graph.joint_states, 10.0, "joint states")
    home = np.array(RobotConfig.load().motion.home_joints)
    graph.trajectories.clear()
    graph.joint_states.clear()

    success, outcome, message = graph.request(grasp, [1.2, 0.0, 0.05])

    assert not success
    assert outcome == "refused"
    assert "workspace" in message and "place" in message
    graph.spin_until(lambda: len(graph.joint_states) >= 20, 10.0, "joint states after the refusal")
    assert graph.trajectories == []   # nothing was sent to the controller
    moved = max(np.abs(np.array(js.position) - home).max() for js in graph.joint_states)
    assert moved < 1e-9


def test_stop_halts_a_motion_in_progress(graph):
    particles = graph.fresh_particles()
    home = np.array(RobotConfig.load().motion.home_joints)
    stamp = graph.send(particles[GRID * GRID - 1], particles[:, :2].mean(axis=0).tolist() + [0.02])
    # stop once the arm is on its way to the grasp
    moved = lambda: graph.joint_states and np.abs(np.array(graph.joint_states[-1].position) - home).max() > 0.05  # noqa: E731
    graph.spin_until(moved, RESULT_TIMEOUT_S, "the arm to move")
    assert "refused" in graph.reset(expect_success=False)   # no new towel under a moving arm
    future = graph.stop_client.call_async(Trigger.Request())
    graph.spin_until(future.done, 10.0, "/ur5_driver/stop")
    assert future.result().success

    success, outcome, message = graph.result(stamp)

    assert (success, outcome) == (False, "stopped")
    assert "emergency stop" in message
    # the hold decelerates the arm within 4 |v| / 10 rad/s^2 (at most 0.64 s from the transit
    # speeds), and joint states already on their way are taken first
    graph.spin_for(1.5)
    graph.joint_states.clear()
    graph.spin_until(lambda: len(graph.joint_states) >= 20, 10.0, "joint states after the stop")
    held = np.array([js.position for js in graph.joint_states])
    assert np.abs(held - held[0]).max() < 1e-9          # the arm holds where it stopped ...
    assert np.abs(held[0] - home).max() > 0.05          # ... short of the grasp, not at home


def test_an_empty_trajectory_is_refused_by_the_simulated_controller(graph):
    graph.raw_trajectories.publish(JointTrajectory(joint_names=[]))
    graph.spin_until(lambda: "Empty trajectory received." in graph.log("sim_cloth"), 10.0,
                     "sim_cloth to log the refusal")


def test_while_the_program_is_not_running_a_request_is_refused_and_nothing_moves(graph):
    graph.reset()
    grasp = graph.fresh_particles()[0]
    graph.set_sim("program_running", False)
    try:
        graph.spin_for(0.5)   # the latched state reaches the driver
        graph.trajectories.clear()
        success, outcome, message = graph.request(grasp, [0.45, 0.0, 0.02])
        assert (success, outcome) == (False, "refused")
        assert "External Control program is not running" in message
        assert graph.trajectories == []
    finally:
        graph.set_sim("program_running", True)


def test_at_half_speed_scaling_a_pick_and_place_takes_twice_as_long_and_succeeds(graph):
    graph.reset()
    before = graph.fresh_particles()
    place = np.array([*before[:, :2].mean(axis=0), before[:, 2].max() + 0.008])
    graph.set_sim("speed_scaling", 0.5)
    try:
        graph.trajectories.clear()
        graph.joint_states.clear()
        success, outcome, message = graph.request(before[0], place)
        assert success, message
    finally:
        graph.set_sim("speed_scaling", 1.0)
    planned = sum(Duration.from_msg(t.points[-1].time_from_start).nanoseconds * 1e-9 for t in graph.trajectories)
    assert len(graph.trajectories) == 3   # to grasp, carry, retreat: no stop, no fault
    # sim time from the first joint state that moved to the last: the motions at half speed, plus
    # the two gripper moves of gripper_motion_s (0.5 s) and the driver's polls between steps
    stamps = np.array([Time.from_msg(js.header.stamp).nanoseconds * 1e-9 for js in graph.joint_states])
    positions = np.array([js.position for js in graph.joint_states])
    moving = np.flatnonzero(np.abs(np.diff(positions, axis=0)).max(axis=1) > 1e-9)
    span = stamps[moving[-1] + 1] - stamps[moving[0]]
    assert 1.9 < (span - 2 * 0.5) / planned < 2.2
