"""The whole graph, every node in its own process, folding a 9x9 towel end to end; and node faults:
a planner or proposer killed (the fold times out naming it, nothing moves), the driver killed
mid-motion (the fold times out on its result), and /fold working again once the node is restarted;
an action outside the workspace (refused by the driver, reported by /fold, the arm never moves);
/fold_cancel during a motion (the driver stops the arm, /fold answers ``cancelled``).
(Camera frames that stop are test_iim_coordinator's: a kinect_ingest restarted after a SIGKILL here
sometimes got no depth frame from sim_cloth for 90 s under load, an open DDS issue.)

The six nodes run from bringup's command lines (``python -m defnet_ros.<node> --ros-args
--params-file config/nodes.yaml ...``) on a domain of this run's own; a client node here publishes
a 1-fold goal (corner_in: make_goal_state's height map of the nominal 9x9 towel) on
/defnet/goal_image and calls /fold, and reads the true particles on /sim/particles.

The model is tiny and random (test_fpm_planner.build_tiny_model) with a two-node roadmap: the start
towel (the same seed's first observation, made here with SimCell) and the goal. So the first plan
is one step whose sub-goal is the goal image, and with min_action_px 0 the first action is always
executed; where the random FAM puts it is arbitrary, so the fold is not expected to be good. What
the error bound checks is that the towel moved only by what the graph executed: per action, a
particle moves at most the action's length plus the driver's lift height (the grasped point goes
from pick to place; lifting it to lift_height_m, robot.yaml, can drag the rest of an inextensible
towel towards it by at most that much: a 2 mm action on a corner was seen to shift the whole 9x9
towel by ~35 mm), plus 20 mm for layering and settling; so by the triangle inequality the final
error to the goal is at most the start's error plus that much. A loose bound, on purpose: a
trained model's folding accuracy is the benchmarks' business (BENCHMARKS.md), not this test's.
"""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from defnet_core.config import load_yaml, resolve_config_path
from defnet_core.metrics import mean_particle_distance_mm
from defnet_core.robot import RobotConfig
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.bringup import ProcessGroup, node_commands
from defnet_ros.conversions import numpy_to_image, points_to_pose_array, pose_array_to_points
from defnet_ros.graph_messages import (ACTION_TOPIC, BASE_FRAME, FOLD_CANCEL_SERVICE, FOLD_SERVICE, GOAL_QOS,
                                       GOAL_TOPIC, OBSERVATION_TOPIC, PLAN_INFO_TOPIC, RELIABLE, STATUS_TOPIC,
                                       SUBGOAL_TOPIC)
from defnet_ros.testing import build_tiny_model
from defnet_ros.ur5_driver import LATCHED, REQUEST_TOPIC, RESULT_TOPIC
from sim_bridge.cell import SimCell
from sim_bridge.cloth import SimConfig
from sim_bridge.goals import GoalLibrary
from sim_bridge.oracle import make_goal_state
from sim_bridge.ros_node import PARTICLES_TOPIC, cloud_to_particles

REPO = Path(__file__).resolve().parents[2]
GRID = 9
SEED = 3
GOAL = "corner_in"
MAX_STEPS = 2
STARTUP_TIMEOUT_S = 90.0   # wall: six Python processes importing torch, MuJoCo, Pinocchio, rclpy on shared cores
FOLD_TIMEOUT_S = 120.0     # wall: two pick-and-places on the 9x9 towel and their plans
PLAN_TIMEOUT_S = 5.0       # node clock (sim time, wall speed while idle): the fault tests wait this long
MOTION_TIMEOUT_S = 15.0    # node clock: one pick-and-place is ~5 s of simulated arm motion
SLACK_M = 0.02             # layering and settling on top of the actions' own lengths


def sim_file(folder: Path) -> Path:
    """sim.yaml with a 9x9 towel whose vertices (37.5 mm apart) a grasp reaches from any cloth pixel."""
    config = load_yaml("sim.yaml")
    config["cloth"].update(vertices_x=GRID, vertices_y=GRID)
    config["gripper"]["grasp_radius_m"] = 0.03
    path = folder / "sim_9x9.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


class Graph:
    def __init__(self, tmp: Path):
        self.tmp = tmp
        sim_path = sim_file(tmp)
        sim_config = SimConfig.load(sim_path)
        self.goal_state = make_goal_state(GoalLibrary.load().get(GOAL), sim_config)
        cell = SimCell(sim_config, seed=SEED)
        try:
            start = cell.observe()
        finally:
            cell.close()
        self.model_dir = build_tiny_model(tmp / "model",
                                                          [start.height, self.goal_state.observation.height])
        self.workspace = WorkspaceConfig.load()

        self.domain_id = 100 + os.getpid() % 90
        # UDP only: with Fast DDS's shared-memory transport, a SIGKILLed subscriber of the 424 KB depth
        # images was seen to stop sim_cloth's depth stream for every later subscriber (the restarted
        # kinect_ingest got nothing for 90 s); over UDP a killed node costs nothing but itself.
        env = {**os.environ, "ROS_DOMAIN_ID": str(self.domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
               "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4",
               "PYTHONUNBUFFERED": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
               "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
        commands = node_commands(resolve_config_path("nodes.yaml"), self.model_dir, GRID, params=[
            f"sim_cloth:sim_file:={sim_path}", f"sim_cloth:seed:={SEED}", "sim_cloth:camera_rate_hz:=2.0",
            "sim_cloth:publish_color:=false", "ur5_driver:diagnostics_period_s:=0.2",
            f"iim_coordinator:max_steps:={MAX_STEPS}", "iim_coordinator:min_action_px:=0.0",
            f"iim_coordinator:plan_timeout_s:={PLAN_TIMEOUT_S}",
            f"iim_coordinator:motion_timeout_s:={MOTION_TIMEOUT_S}",
            "iim_coordinator:status_period_s:=0.2"])
        self.log = open(tmp / "graph.log", "w")
        self.group = ProcessGroup(commands, env=env, out=self.log, stop_timeout_s=10.0)
        self.group.start()

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # read when the context starts
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.node = rclpy.create_node("test_graph", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.particles: list[PointCloud2] = []
        self.requests: list[PoseArray] = []
        self.statuses: list[str] = []
        self.observations: list[Image] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.plan_infos: list[DiagnosticArray] = []
        self.actions: list[PoseArray] = []
        self.subgoals: list[Image] = []
        self.joint_states: list[JointState] = []
        self.node.create_subscription(Image, SUBGOAL_TOPIC, self.subgoals.append, RELIABLE)
        self.node.create_subscription(JointState, "/joint_states", self.joint_states.append, RELIABLE)
        self.action_pub = self.node.create_publisher(PoseArray, ACTION_TOPIC, RELIABLE)
        self.cancel_client = self.node.create_client(Trigger, FOLD_CANCEL_SERVICE)
        self.node.create_subscription(DiagnosticArray, PLAN_INFO_TOPIC, self.plan_infos.append, RELIABLE)
        self.node.create_subscription(PoseArray, ACTION_TOPIC, self.actions.append, RELIABLE)
        self.node.create_subscription(PointCloud2, PARTICLES_TOPIC, self.particles.append, LATCHED)
        self.node.create_subscription(PoseArray, REQUEST_TOPIC, self.requests.append, RELIABLE)
        self.node.create_subscription(String, STATUS_TOPIC, lambda m: self.statuses.append(m.data), GOAL_QOS)
        self.node.create_subscription(Image, OBSERVATION_TOPIC, self.observations.append, qos_profile_sensor_data)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, RELIABLE)
        self.goal_pub = self.node.create_publisher(Image, GOAL_TOPIC, GOAL_QOS)
        self.fold_client = self.node.create_client(Trigger, FOLD_SERVICE)
        self.reset_client = self.node.create_client(Trigger, "/sim_cloth/reset")

    def spin_until(self, condition, timeout_s: float, what: str, killed: str | None = None) -> None:
        """Spin until ``condition()``; fails on a timeout or on a node that exited (but ``killed``)."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            dead = next(((n, p.returncode) for n, p in self.group.processes.items()
                         if n != killed and p.poll() is not None), None)
            if dead is not None:
                raise AssertionError(f"{dead[0]} exited with {dead[1]} while waiting for {what}:\n{self.tail()}")
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}\n{self.tail()}")
            self.executor.spin_once(timeout_sec=0.05)

    def tail(self) -> str:
        self.log.flush()
        return (self.tmp / "graph.log").read_text()[-6000:]

    def ready(self) -> bool:
        driver_ok = any(s.name == "ur5_driver" and s.level == DiagnosticStatus.OK
                        for d in self.diagnostics for s in d.status)
        return (self.fold_client.service_is_ready() and self.node.count_publishers(PLAN_INFO_TOPIC) > 0
                and self.node.count_publishers(ACTION_TOPIC) > 0 and self.node.count_publishers(RESULT_TOPIC) > 0
                and bool(self.particles) and bool(self.observations) and bool(self.statuses) and driver_ok)

    def wait_settled(self) -> None:
        """Until two particle messages of different stamps are the same: the towel is at rest, so the
        simulator skips physics and its clock runs at wall speed (while the towel moves it runs as
        fast as the CPU allows, and node-clock timeouts pass in a fraction of their wall time)."""
        def settled():
            clouds = self.particles[-2:]
            return (len(clouds) == 2 and clouds[0].header.stamp != clouds[1].header.stamp
                    and bytes(clouds[0].data) == bytes(clouds[1].data))

        self.particles.clear()
        self.spin_until(settled, 60.0, "the towel to settle")

    def fresh_particles(self, killed: str | None = None) -> np.ndarray:
        self.particles.clear()
        self.spin_until(lambda: self.particles, 10.0, "a ground-truth particle message", killed)
        return cloud_to_particles(self.particles[-1])

    def fold(self, timeout_s: float = FOLD_TIMEOUT_S) -> Trigger.Response:
        future = self.fold_client.call_async(Trigger.Request())
        self.spin_until(future.done, timeout_s, "the answer of /fold")
        return future.result()

    def reset_towel(self) -> None:
        """/sim_cloth/reset to the start towel of SEED (retried while the arm still moves)."""
        deadline = time.monotonic() + FOLD_TIMEOUT_S
        while True:
            future = self.reset_client.call_async(Trigger.Request())
            self.spin_until(future.done, 30.0, "/sim_cloth/reset")
            if future.result().success:
                self.wait_settled()
                return
            assert time.monotonic() < deadline, future.result().message
            time.sleep(0.5)

    def kill(self, node: str) -> None:
        process = self.group.processes[node]
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=10)

    def restart(self, node: str) -> None:
        """Start ``node`` again and wait for a message from it (a killed node's endpoints stay in the
        ROS graph until their lease ends, so publisher counts do not say it is back)."""
        sign_of_life = {"fpm_planner": self.plan_infos, "fam_proposer": self.actions,
                        "ur5_driver": self.diagnostics}[node]
        self.group.start_node(node)
        sign_of_life.clear()
        self.spin_until(lambda: sign_of_life and self.ready(), STARTUP_TIMEOUT_S, f"{node} to come back")

    def fold_without(self, dead: str, future=None) -> Trigger.Response:
        """/fold (or the answer of ``future``) while ``dead`` is down (spin_until stops at a dead process)."""
        future = future or self.fold_client.call_async(Trigger.Request())
        deadline = time.monotonic() + FOLD_TIMEOUT_S
        while not future.done():
            others = {n: p.returncode for n, p in self.group.processes.items() if n != dead and p.poll() is not None}
            assert not others and time.monotonic() < deadline, f"waiting for /fold: {others}\n{self.tail()}"
            self.executor.spin_once(timeout_sec=0.05)
        return future.result()

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.group.shutdown()  # SIGINT by pid, SIGKILL after 10 s
        self.log.close()


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    graph = None
    try:
        graph = Graph(tmp_path_factory.mktemp("graph"))
        graph.spin_until(graph.ready, STARTUP_TIMEOUT_S, "the six nodes to come up")
        graph.wait_settled()
        goal = numpy_to_image(graph.goal_state.observation.height, "32FC1")
        goal.header.stamp = graph.node.get_clock().now().to_msg()
        graph.goal_pub.publish(goal)
        graph.spin_until(lambda: graph.statuses and graph.statuses[-1].endswith("[goal set]"), 10.0,
                         "the coordinator to take the goal")
        yield graph
    finally:
        if graph is not None:
            graph.close()


def test_fold_runs_the_iim_loop_and_moves_the_towel_only_by_the_actions(graph):
    goal_particles = graph.workspace.table_to_base(graph.goal_state.particles)  # the sim publishes base_link
    before = graph.fresh_particles()

    answer = graph.fold()

    match = re.fullmatch(r"(\d+) step\(s\), final IoU (\d\.\d{3}) to the goal, stopped: (\w+) \(.*\)", answer.message)
    assert match, answer.message
    steps, iou, reason = int(match[1]), float(match[2]), match[3]
    assert answer.success, answer.message
    # the start is the roadmap's start node, one step from the goal node: the first action is taken
    assert 1 <= steps <= MAX_STEPS and reason in ("plan_empty", "max_steps")
    assert steps == len(graph.requests) and 0.0 <= iou <= 1.0
    after = graph.fresh_particles()
    moved_m = np.linalg.norm(after - before, axis=1)
    # the arm moved the towel: the random tiny model's actions are a few millimetres long, and a
    # short fold lifts the towel only half its length, so the towel moves by millimetres too
    assert moved_m.max() > 0.001
    lift_m = RobotConfig.load().motion.lift_height_m
    reach_m = sum(np.linalg.norm(np.diff(pose_array_to_points(r)[:, :2], axis=0)) + lift_m for r in graph.requests)
    assert moved_m.mean() <= reach_m + SLACK_M
    error_before = mean_particle_distance_mm(before, goal_particles)
    error_after = mean_particle_distance_mm(after, goal_particles)
    print(f"/fold: {answer.message}; particle error to the goal {error_before:.1f} -> {error_after:.1f} mm; "
          f"mean particle displacement {moved_m.mean() * 1000:.1f} mm, bound {(reach_m + SLACK_M) * 1000:.0f} mm")
    assert error_after <= error_before + (reach_m + SLACK_M) * 1000


@pytest.mark.parametrize("node, why", [
    ("fpm_planner", "fresh observations but no plan info for this goal arrived: is fpm_planner running?"),
    ("fam_proposer", "plans but no action arrived: is fam_proposer running?"),
])
def test_a_killed_node_makes_fold_time_out_naming_it_and_fold_works_once_it_is_back(graph, node, why):
    graph.reset_towel()  # the start towel: the first plan has a step, so the proposer is needed too
    graph.kill(node)
    graph.requests.clear()

    answer = graph.fold_without(node)

    assert not answer.success
    assert answer.message.startswith("0 step(s)")
    assert "stopped: timeout (no plan for a fresh observation within" in answer.message and answer.message.endswith(
        why + ")")
    assert graph.requests == []  # nothing moved

    graph.restart(node)
    answer = graph.fold()
    assert answer.success, answer.message


def test_a_driver_killed_mid_motion_fails_the_fold_and_fold_works_once_it_is_back(graph):
    graph.reset_towel()
    graph.requests.clear()
    future = graph.fold_client.call_async(Trigger.Request())
    graph.spin_until(lambda: graph.requests, FOLD_TIMEOUT_S, "the first pick-and-place request")
    graph.kill("ur5_driver")

    answer = graph.fold_without("ur5_driver", future)

    assert not answer.success
    assert answer.message.startswith("0 step(s)")
    assert f"stopped: timeout (no result from ur5_driver within {MOTION_TIMEOUT_S:g} s (node clock))" in answer.message

    graph.restart("ur5_driver")
    answer = graph.fold()
    assert answer.success, answer.message


def test_an_action_outside_the_workspace_is_refused_by_the_driver_reported_and_nothing_moves(graph):
    graph.reset_towel()
    before = graph.fresh_particles()
    graph.kill("fam_proposer")  # this test proposes instead: a grasp on the towel, a place 1.2 m out
    graph.requests.clear()
    graph.subgoals.clear()
    graph.joint_states.clear()
    future = graph.fold_client.call_async(Trigger.Request())
    answered = 0
    while not future.done():  # answer every sub-goal (the coordinator takes the first fresh one)
        graph.spin_until(lambda: len(graph.subgoals) > answered or future.done(), FOLD_TIMEOUT_S,
                         "a sub-goal to answer", killed="fam_proposer")
        for subgoal in graph.subgoals[answered:]:
            graph.action_pub.publish(points_to_pose_array(np.array([before[0], [1.2, 0.0, 0.05]]),
                                                          type(subgoal.header)(stamp=subgoal.header.stamp,
                                                                               frame_id=BASE_FRAME)))
        answered = len(graph.subgoals)
    answer = future.result()

    assert not answer.success
    assert answer.message.startswith("0 step(s)") and "stopped: driver_refused (ur5_driver:" in answer.message
    assert "workspace" in answer.message, answer.message
    assert len(graph.requests) == 1  # the coordinator passed it on; the driver refused it
    home = np.array(RobotConfig.load().motion.home_joints)
    assert graph.joint_states and max(np.abs(np.array(j.position) - home).max() for j in graph.joint_states) < 1e-9
    np.testing.assert_array_equal(graph.fresh_particles("fam_proposer"), before)

    graph.restart("fam_proposer")


def test_fold_cancel_during_a_motion_stops_the_arm_and_the_fold_answers_cancelled(graph):
    graph.reset_towel()
    graph.requests.clear()
    future = graph.fold_client.call_async(Trigger.Request())
    graph.spin_until(lambda: graph.requests, FOLD_TIMEOUT_S, "the first pick-and-place request")
    home = np.array(RobotConfig.load().motion.home_joints)
    graph.joint_states.clear()
    moving = lambda: graph.joint_states and np.abs(np.array(graph.joint_states[-1].position) - home).max() > 0.02  # noqa: E731
    graph.spin_until(moving, MOTION_TIMEOUT_S, "the arm to move")
    cancel = graph.cancel_client.call_async(Trigger.Request())
    graph.spin_until(cancel.done, 10.0, "/fold_cancel")
    assert cancel.result().success and cancel.result().message == "cancelling: the arm is being stopped"

    graph.spin_until(future.done, FOLD_TIMEOUT_S, "the answer of the cancelled /fold")
    answer = future.result()

    assert not answer.success
    assert answer.message.startswith("0 step(s)")
    assert f"stopped: cancelled (cancelled on {FOLD_CANCEL_SERVICE} during action 1:" in answer.message
    assert "emergency stop" in answer.message
    later = time.monotonic() + 0.5  # joint states already on their way when the arm stopped are taken first
    graph.spin_until(lambda: time.monotonic() > later, 5.0, "half a second")
    graph.joint_states.clear()
    graph.spin_until(lambda: len(graph.joint_states) >= 10, 10.0, "joint states after the stop")
    held = np.array([j.position for j in graph.joint_states])
    assert np.abs(held - held[0]).max() < 1e-9 and np.abs(held[0] - home).max() > 0.02  # held where it stopped
    again = graph.cancel_client.call_async(Trigger.Request())
    graph.spin_until(again.done, 10.0, "/fold_cancel when idle")
    assert (again.result().success, again.result().message) == (False, "no fold is running")
