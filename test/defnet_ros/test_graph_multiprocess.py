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
import yaml
from rcl_interfaces.srv import ListParameters
from std_srvs.srv import Trigger

from defnet_core.config import load_yaml
from defnet_core.metrics import mean_particle_distance_mm
from defnet_core.robot import RobotConfig
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.conversions import points_to_pose_array, pose_array_to_points
from defnet_ros.graph_messages import BASE_FRAME, FOLD_CANCEL_SERVICE
from defnet_ros.sim_graph import GraphError, SimGraph
from defnet_ros.testing import build_tiny_model
from defnet_ros.ur5_driver import REQUEST_TOPIC
from sim_bridge.cell import SimCell
from sim_bridge.cloth import SimConfig
from sim_bridge.goals import GoalLibrary
from sim_bridge.oracle import make_goal_state

GRID = 9
SEED = 3
GOAL = "corner_in"
MAX_STEPS = 2
STARTUP_TIMEOUT_S = 90.0   # wall: six Python processes importing torch, MuJoCo, Pinocchio, rclpy on shared cores
FOLD_TIMEOUT_S = 120.0     # wall: two pick-and-places on the 9x9 towel and their plans
PLAN_TIMEOUT_S = 10.0      # node clock (sim time, wall speed while idle): the fault tests wait this long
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


def robot_file(folder: Path) -> Path:
    """robot.yaml whose driver waits 3 s (node clock) for a joint state mid-motion, not 0.5 s: on two
    shared cores, a node restarted just before a fold was seen to starve the driver's joint-state
    callbacks for 1.7 s (a motion fault). The watchdog itself is test_ur5_driver's; here it is the
    killed and restarted nodes that are under test."""
    config = load_yaml("robot.yaml")
    config["topic_backend"]["joint_state_timeout_s"] = 3.0
    path = folder / "robot_patient.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


class Graph(SimGraph):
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
        self.model_dir = build_tiny_model(tmp / "model", [start.height, self.goal_state.observation.height])
        self.workspace = WorkspaceConfig.load()
        super().__init__(self.model_dir, tmp / "graph.log", GRID, params=[
            f"sim_cloth:sim_file:={sim_path}", f"ur5_driver:robot_file:={robot_file(tmp)}",
            f"sim_cloth:seed:={SEED}", "sim_cloth:camera_rate_hz:=2.0",
            "sim_cloth:publish_color:=false", "ur5_driver:diagnostics_period_s:=0.2",
            f"iim_coordinator:max_steps:={MAX_STEPS}", "iim_coordinator:min_action_px:=0.0",
            f"iim_coordinator:plan_timeout_s:={PLAN_TIMEOUT_S}",
            f"iim_coordinator:motion_timeout_s:={MOTION_TIMEOUT_S}",
            "iim_coordinator:status_period_s:=0.2",
            # a random network's flow averages out over the mirror flips (models/flownet.py): these
            # tests are about the graph, so the FAM reads the network's own flow
            "fam_proposer:flip_average:=false"])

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
        """Start ``node`` again and wait for an answer from it (a killed node's endpoints stay in the
        ROS graph until their lease ends, so publisher counts do not say it is back): the driver's
        diagnostics, or, from the planner and the proposer, which are silent between folds, an answer
        to a parameter service call (only a live node answers)."""
        self.group.start_node(node)
        if node == "ur5_driver":
            self.diagnostics.clear()
            self.spin_until(lambda: self.diagnostics and self.ready(), STARTUP_TIMEOUT_S, f"{node} to come back")
        else:
            client = self.node.create_client(ListParameters, f"/{node}/list_parameters")
            deadline = time.monotonic() + STARTUP_TIMEOUT_S
            while True:  # a call the killed node's lingering endpoint took is never answered: ask again
                self.spin_until(client.service_is_ready, STARTUP_TIMEOUT_S, f"{node}'s parameter service")
                future = client.call_async(ListParameters.Request())
                try:
                    self.spin_until(future.done, 2.0, f"{node}'s answer", killed=None)
                    break
                except GraphError:
                    assert time.monotonic() < deadline, f"{node} did not come back\n{self.tail()}"
            self.node.destroy_client(client)
            self.spin_until(self.ready, STARTUP_TIMEOUT_S, f"{node} to come back")
        if node == "ur5_driver":
            # the killed driver's request subscription stays in the graph until its lease ends, and a
            # request published to it is lost: the driver is back once only the new one is there
            self.spin_until(lambda: sum(i.node_name == "ur5_driver" for i in
                                        self.node.get_subscriptions_info_by_topic(REQUEST_TOPIC)) == 1,
                            STARTUP_TIMEOUT_S, "the killed driver's endpoint to leave the graph")

    def fold_without(self, dead: str, future=None) -> Trigger.Response:
        """/fold (or the answer of ``future``) while ``dead`` is down (spin_until stops at a dead process)."""
        future = future or self.fold_client.call_async(Trigger.Request())
        deadline = time.monotonic() + FOLD_TIMEOUT_S
        while not future.done():
            others = {n: p.returncode for n, p in self.group.processes.items() if n != dead and p.poll() is not None}
            assert not others and time.monotonic() < deadline, f"waiting for /fold: {others}\n{self.tail()}"
            self.executor.spin_once(timeout_sec=0.05)
        return future.result()


def ran_to_its_end(answer: Trigger.Response) -> bool:
    """The fold ended on one of the IIM's own stops (success only on plan_empty)."""
    reason = re.search(r"stopped: (\w+) \(", answer.message)
    assert reason and reason[1] in ("plan_empty", "action_too_short", "max_steps", "action_budget"), answer.message
    return answer.success == (reason[1] == "plan_empty")


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    graph = None
    try:
        graph = Graph(tmp_path_factory.mktemp("graph"))
        graph.wait_ready(STARTUP_TIMEOUT_S)
        graph.wait_settled()
        graph.set_goal(graph.goal_state.observation.height)
        yield graph
    finally:
        if graph is not None:
            graph.close()


def test_fold_runs_the_iim_loop_and_moves_the_towel_only_by_the_actions(graph):
    goal_particles = graph.workspace.table_to_base(graph.goal_state.particles)  # the sim publishes base_link
    before = graph.fresh_particles()

    answer = graph.fold(FOLD_TIMEOUT_S)

    match = re.fullmatch(r"(\d+) step\(s\), final IoU (\d\.\d{3}) to the goal, stopped: (\w+) \(.*\)", answer.message)
    assert match, answer.message
    steps, iou, reason = int(match[1]), float(match[2]), match[3]
    assert answer.success == (reason == "plan_empty"), answer.message  # success: the goal's node reached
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
    assert ran_to_its_end(graph.fold(FOLD_TIMEOUT_S))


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
    assert ran_to_its_end(graph.fold(FOLD_TIMEOUT_S))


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
    # the towel untouched: the fold's start opens the gripper, and the simulator steps its physics
    # while the jaws move, so the towel at rest settles by some micrometres, nothing like a grasp
    np.testing.assert_allclose(graph.fresh_particles("fam_proposer"), before, rtol=0, atol=1e-4)

    graph.restart("fam_proposer")


def test_fold_cancel_during_a_motion_stops_the_arm_and_the_next_fold_starts_open_and_home(graph):
    """/fold_cancel while the towel is held: the arm stops where it is, the gripper still closed; the
    next /fold first opens the gripper and moves the arm home (through ur5_driver), then acts."""
    graph.reset_towel()
    graph.requests.clear()
    future = graph.fold_client.call_async(Trigger.Request())
    graph.spin_until(lambda: graph.requests, FOLD_TIMEOUT_S, "the first pick-and-place request")
    home = np.array(RobotConfig.load().motion.home_joints)
    graph.gripper_commands.clear()
    graph.spin_until(lambda: graph.gripper_commands == [True], MOTION_TIMEOUT_S, "the gripper to close on the towel")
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
    assert graph.gripper_commands == [True]  # the towel is still held

    graph.requests.clear()
    graph.homes.clear()
    fold = graph.fold_client.call_async(Trigger.Request())
    graph.spin_until(lambda: graph.requests or fold.done(), FOLD_TIMEOUT_S, "the next fold's first request")
    assert graph.requests, fold.result().message
    assert len(graph.homes) == 1 and graph.gripper_commands == [True, False]  # opened before the first action
    assert np.abs(np.array(graph.joint_states[-1].position) - home).max() < 1e-3  # and the arm went home
    graph.spin_until(fold.done, FOLD_TIMEOUT_S, "the answer of the next /fold")
