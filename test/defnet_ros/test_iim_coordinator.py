"""iim_coordinator in-process against a scripted cell: a peer node plays camera, planner, proposer
and driver with the real message formats, so each IIM stop, each refusal and each fault is made
to happen on purpose.

The coordinator runs on a MultiThreadedExecutor, as in its main(); the test thread only waits on
futures. Observations are the synthetic towels of defnet_core.bench_policy: flat, and folded (one
corner onto the band next to it: its cloth is a subset of the flat towel's, so its IoU with the
flat towel is the ratio of their cloth pixel counts).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger

from defnet_core.bench_policy import synthetic_observations
from defnet_core.perception import HeightMapper, KinectConfig
from defnet_core.robot.pick_place import ExecutionResult, Outcome
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.conversions import image_to_numpy, numpy_to_image, points_to_pose_array
from defnet_ros.graph_messages import (ACTION_TOPIC, DEBUG_IMAGE_TOPIC, FOLD_CANCEL_SERVICE, FOLD_SERVICE,
                                       FOLD_GOAL_TOPIC, FOLD_STEP_TOPIC, GOAL_QOS,
                                       GOAL_TOPIC, OBSERVATION_TOPIC, PLAN_INFO_TOPIC, RELIABLE, STATUS_TOPIC,
                                       STEP_TIMING_TOPIC, SUBGOAL_TOPIC, GoalDecoder, PlanInfo, stamp_ns)
from defnet_ros.fpm_planner import FpmPlanner
from defnet_ros.iim_coordinator import IimCoordinator, StepTiming, shutdown_executor
from defnet_ros.sim_graph import goal_set_id
from defnet_ros.ur5_driver import HOME_TOPIC, REQUEST_TOPIC, RESULT_TOPIC, STOP_SERVICE, result_message

FLAT, FOLDED = (o.height for o in synthetic_observations(WorkspaceConfig.load().image_size_px))
GOAL_SEC = 1
FOLD_TIMEOUT_S = 30.0
REPO = Path(__file__).resolve().parents[2]


class ScriptedCell:
    """Camera (an observation every 50 ms), planner, proposer and driver in one peer node.

    ``outcomes[i]``: the plan outcome while i actions have been executed (the last one repeats);
    ``action_m``: the action's length; ``driver``: "done", "refuse" or "hang" (no result until
    /ur5_driver/stop, then "stopped"); ``camera_up`` / ``planner_up`` / ``proposer_up`` False: that
    one is silent; ``planner_hears_fold_steps`` False: the planner's plan info names no fold step;
    ``answer_subgoals``: the proposer answers the sub-goals of a real fpm_planner. The scripted
    planner plans only while a fold runs, for the goal id of the latest /defnet/fold_goal."""

    def __init__(self, node):
        self.node = node
        self.observation = FLAT
        self.outcomes = ["planned"]
        self.steps_remaining = [1]  # of a "planned" outcome, by executed actions as ``outcomes``
        self.action_m = 0.1
        self.driver = "done"
        self.camera_up = True
        self.planner_up = True
        self.proposer_up = True
        self.proposer_skips = 0  # the proposer misses this many planned frames, then answers
        self.planner_hears_fold_steps = True
        self.answer_subgoals = False
        self.fold_steps: list[int] = []  # the coordinator's /defnet/fold_step stamps during folds, in order
        self.fold_ends = 0  # its fold steps that say no fold runs
        self.fold_goals: list[Image] = []  # the coordinator's /defnet/fold_goal messages
        self.folding = False  # the latest fold step names a fold
        self.plan_infos: list[DiagnosticArray] = []  # every plan info on the graph (scripted or real)
        self.requests: list[PoseArray] = []
        self.homes: list[Header] = []  # the coordinator's /ur5_driver/home requests
        self.home_driver = "done"  # or "refuse"
        self.log: list[str] = []  # "home" and "action", in the order the driver got them
        self.stops = 0
        self._hanging = None
        self.obs_pub = node.create_publisher(Image, OBSERVATION_TOPIC, qos_profile_sensor_data)
        self.info_pub = node.create_publisher(DiagnosticArray, PLAN_INFO_TOPIC, RELIABLE)
        self.subgoal_pub = node.create_publisher(Image, SUBGOAL_TOPIC, RELIABLE)
        self.action_pub = node.create_publisher(PoseArray, ACTION_TOPIC, RELIABLE)
        self.result_pub = node.create_publisher(DiagnosticArray, RESULT_TOPIC, RELIABLE)
        self.goal_pub = node.create_publisher(Image, GOAL_TOPIC, GOAL_QOS)
        self.request_sub = node.create_subscription(PoseArray, REQUEST_TOPIC, self.on_request, RELIABLE)
        node.create_subscription(Header, HOME_TOPIC, self.on_home, RELIABLE)
        node.create_subscription(Header, FOLD_STEP_TOPIC, self.on_fold_step, GOAL_QOS)
        node.create_subscription(Image, FOLD_GOAL_TOPIC, self.fold_goals.append, GOAL_QOS)
        node.create_subscription(Image, SUBGOAL_TOPIC, self.on_subgoal, RELIABLE)
        node.create_subscription(DiagnosticArray, PLAN_INFO_TOPIC, self.plan_infos.append, RELIABLE)
        node.create_service(Trigger, STOP_SERVICE, self.on_stop)
        self.statuses: list[str] = []
        self.debug_images: list[Image] = []
        self.timings: list[StepTiming] = []
        node.create_subscription(DiagnosticArray, STEP_TIMING_TOPIC,
                                 lambda m: self.timings.append(StepTiming.from_msg(m)), RELIABLE)
        node.create_subscription(String, STATUS_TOPIC, lambda m: self.statuses.append(m.data), GOAL_QOS)
        node.create_subscription(Image, DEBUG_IMAGE_TOPIC, self.debug_images.append, qos_profile_sensor_data)
        node.create_timer(0.05, self.publish_observation)

    def on_fold_step(self, msg: Header) -> None:
        if msg.frame_id:
            self.fold_steps.append(stamp_ns(msg.stamp))
        else:
            self.fold_ends += 1
        self.folding = bool(msg.frame_id)

    def publish_goal(self, msg: Image) -> None:
        msg.header.stamp.sec = GOAL_SEC
        self.goal_pub.publish(msg)

    def on_subgoal(self, msg: Image) -> None:
        if self.answer_subgoals and self.proposer_up:
            self.publish_action(msg.header)

    def publish_action(self, header: Header) -> None:
        grasp = np.array([0.40, 0.0, 0.0])
        self.action_pub.publish(points_to_pose_array([grasp, grasp + [self.action_m, 0.0, 0.0]],
                                                     Header(stamp=header.stamp, frame_id="base_link")))

    def publish_observation(self) -> None:
        if not self.camera_up:
            return
        header = Header(stamp=self.node.get_clock().now().to_msg(), frame_id="defnet_table")
        self.obs_pub.publish(numpy_to_image(self.observation, "32FC1", header))
        if self.planner_up and self.folding:
            self.plan(header)

    def plan(self, header: Header) -> None:
        outcome = self.outcomes[min(len(self.requests), len(self.outcomes) - 1)]
        steps = self.steps_remaining[min(len(self.requests), len(self.steps_remaining) - 1)]
        fold_step = self.fold_steps[-1] if self.fold_steps and self.planner_hears_fold_steps else 0
        goal_id = int(self.fold_goals[-1].header.frame_id) if self.fold_goals else 0
        info = PlanInfo(outcome, f"scripted {outcome}", steps_remaining=steps if outcome == "planned" else 0,
                        goal_id=goal_id, fold_step_stamp_ns=fold_step)
        if outcome == "planned":
            self.subgoal_pub.publish(numpy_to_image(FOLDED, "32FC1", header))
        if outcome == "planned" and self.proposer_skips:
            self.proposer_skips -= 1
        elif outcome == "planned" and self.proposer_up:
            self.publish_action(header)
        self.info_pub.publish(info.to_msg(header))

    def on_home(self, msg: Header) -> None:
        self.homes.append(msg)
        self.log.append("home")
        outcome = Outcome.DONE if self.home_driver == "done" else Outcome.REFUSED
        self.result_pub.publish(result_message(msg.stamp, "home", ExecutionResult(outcome, f"scripted {outcome.value}",
                                                                                  0)))

    def on_request(self, msg: PoseArray) -> None:
        self.requests.append(msg)
        self.log.append("action")
        if self.driver == "hang":
            self._hanging = msg
            return
        outcome = Outcome.DONE if self.driver == "done" else Outcome.REFUSED
        self.result_pub.publish(result_message(msg.header.stamp, msg.header.frame_id,
                                               ExecutionResult(outcome, f"scripted {outcome.value}", 0)))

    def on_stop(self, request, response):
        self.stops += 1
        if self._hanging is not None:
            msg, self._hanging = self._hanging, None
            self.result_pub.publish(result_message(msg.header.stamp, msg.header.frame_id, ExecutionResult(
                Outcome.STOPPED, "emergency stop: stop requested", 1)))
        response.success = True
        return response


class Rig:
    """The coordinator beside a ScriptedCell; with ``planner_model`` the real fpm_planner on that model
    folder too (the cell's scripted planner then rests and its proposer answers the real sub-goals)."""

    def __init__(self, peer_name="ur5_driver", planner_model=None, **parameters):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        overrides = [Parameter(k, value=v) for k, v in {"settle_s": 0.0, "plan_timeout_s": 5.0,
                                                        "motion_timeout_s": 5.0,
                                                        "status_period_s": 0.1, **parameters}.items()]
        self.coordinator = IimCoordinator(context=self.context, parameter_overrides=overrides)
        # the peer plays the driver too, and the coordinator sends requests only to a node of that name
        self.peer = rclpy.create_node(peer_name, context=self.context)
        self.cell = ScriptedCell(self.peer)
        self.fold_client = self.peer.create_client(Trigger, FOLD_SERVICE)
        self.cancel_client = self.peer.create_client(Trigger, FOLD_CANCEL_SERVICE)
        self.executor = MultiThreadedExecutor(num_threads=6, context=self.context)
        self.executor.add_node(self.coordinator)
        self.executor.add_node(self.peer)
        self.planner = None
        if planner_model is not None:
            self.planner = FpmPlanner(context=self.context, parameter_overrides=[
                Parameter("model_dir", value=str(planner_model))])
            self.executor.add_node(self.planner)
            self.cell.planner_up, self.cell.answer_subgoals = False, True
        self.stop = threading.Event()
        self.between_spins: list = []  # changes to the graph made in the spin thread (spin)
        self.thread = threading.Thread(target=self.spin, daemon=True)
        self.thread.start()
        self.wait(lambda: self.fold_client.service_is_ready() and self.cancel_client.service_is_ready(), "services")

    def spin(self) -> None:
        # not executor.spin(): its shutdown destroys the guard condition while spin is still waiting on
        # it (rclpy Jazzy: AttributeError in the spin thread); close() ends this loop before shutdown.
        # An entity destroyed while the executor waits on it ends the wait with InvalidHandle: such
        # changes go in ``between_spins``, run here between two waits.
        while not self.stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)
            while self.between_spins:
                self.between_spins.pop(0)()

    def wait(self, condition, what: str, timeout_s: float = 10.0):
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            time.sleep(0.01)

    def set_goal(self, msg: Image) -> None:
        self.cell.publish_goal(msg)
        self.wait(lambda: self.coordinator.goal is not None or self.coordinator.goal_error.startswith("goal image"),
                  "the coordinator to take the goal")

    def call(self, client, timeout_s: float = FOLD_TIMEOUT_S) -> Trigger.Response:
        future = client.call_async(Trigger.Request())
        self.wait(future.done, "the service's answer", timeout_s)
        return future.result()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        shutdown_executor(self.executor)
        self.coordinator.destroy_node()
        self.peer.destroy_node()
        if self.planner is not None:
            self.planner.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def make_rig():
    rigs = []

    def make(**parameters) -> Rig:
        rigs.append(Rig(**parameters))
        return rigs[-1]

    yield make
    for rig in rigs:
        rig.close()


def goal_image() -> Image:
    return numpy_to_image(FOLDED, "32FC1")


def flat_vs_folded_iou() -> float:
    threshold = KinectConfig.load().mask_threshold_m
    return np.count_nonzero(FOLDED > threshold) / np.count_nonzero(FLAT > threshold)


# --- refusals: nothing moves -------------------------------------------------------------------------
def test_fold_without_a_goal_is_refused(make_rig):
    rig = make_rig()
    answer = rig.call(rig.fold_client)
    assert not answer.success
    assert answer.message == f"refused: no goal received on {GOAL_TOPIC}"
    assert rig.cell.requests == []


@pytest.mark.parametrize("goal, reason", [
    (numpy_to_image(FOLDED[:100, :100].copy(), "32FC1"), "100x100"),
    (numpy_to_image((FOLDED * 1000).astype(np.uint16), "16UC1"), "encoding '16UC1'"),
    (numpy_to_image(np.where(FOLDED > 0, np.float32(np.nan), FOLDED), "32FC1"), "NaN"),
    (numpy_to_image(np.zeros_like(FOLDED), "32FC1"), "empty"),
    (numpy_to_image(np.pad(FOLDED[40:, 40:], ((0, 40), (0, 40))), "32FC1"), "outside the workspace"),
])
def test_fold_with_a_bad_goal_is_refused_with_the_reason(make_rig, goal, reason):
    rig = make_rig()
    rig.set_goal(goal)
    answer = rig.call(rig.fold_client)
    assert not answer.success
    assert answer.message.startswith("refused: goal image") and reason in answer.message
    assert rig.cell.requests == []


# --- one owner of the goal -------------------------------------------------------------------------------
def test_goals_in_quick_succession_every_plan_names_the_goal_fold_used(make_rig, model_dir):
    """The coordinator alone reads /defnet/goal_image and hands each fold's goal to the real planner
    with a goal id: of goals published back to back, /fold folds to the latest good one and every plan
    the planner made names it; a latest goal that is refused refuses /fold and reaches no planner."""
    rig = make_rig(planner_model=model_dir, max_steps=1)
    bad = numpy_to_image(FOLDED[:100, :100].copy(), "32FC1")
    for goal in (numpy_to_image(FLAT, "32FC1"), bad, goal_image()):  # no wait between them
        rig.cell.publish_goal(goal)
    rig.wait(lambda: rig.coordinator.goal is not None and np.array_equal(rig.coordinator.goal.height, FOLDED),
             "the coordinator to take the last goal")
    assert rig.cell.fold_goals == [] and rig.planner.frames_planned == 0  # nothing planned before /fold

    answer = rig.call(rig.fold_client)

    goal_id = rig.coordinator.goal.id
    assert answer.message.startswith("1 step(s)") and "stopped: max_steps" in answer.message
    assert [m.header.frame_id for m in rig.cell.fold_goals] == [str(goal_id)]
    np.testing.assert_array_equal(image_to_numpy(rig.cell.fold_goals[0]), FOLDED)
    infos = [PlanInfo.from_msg(m) for m in rig.cell.plan_infos]
    assert infos and {i.goal_id for i in infos} == {goal_id}
    assert infos[0].outcome == "planned" and infos[0].steps_remaining == 1  # flat -> folded: the roadmap's one step
    assert len(rig.cell.requests) == 1

    for goal in (numpy_to_image(FLAT, "32FC1"), goal_image(), bad):  # the latest is refused
        rig.cell.publish_goal(goal)
    rig.wait(lambda: rig.coordinator.goal is None, "the coordinator to refuse the last goal")
    refused = rig.call(rig.fold_client)
    assert not refused.success and refused.message.startswith("refused: goal image") and "100x100" in refused.message
    assert len(rig.cell.fold_goals) == 1 and len(rig.cell.requests) == 1  # no goal handed over, nothing moved


def test_a_kinect_depth_goal_is_made_into_a_height_map():
    """A 512x424 16UC1 depth image of a raised square (a synthetic towel seen by the configured
    Kinect): the coordinator's goal is HeightMapper's height map of it."""
    kinect, workspace = KinectConfig.load(), WorkspaceConfig.load()
    intrinsics, extrinsics = kinect.depth.intrinsics, kinect.mount.extrinsics
    # depth of the table plane (z = 0 in the table frame) along every pixel's ray, and 10 mm nearer
    # the camera where the ray meets the table inside the middle 0.2 m square
    u, v = np.meshgrid(np.arange(intrinsics.width), np.arange(intrinsics.height))  # pixel centres (cx convention)
    rays = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones_like(u)], -1)
    rays_table = rays @ (workspace.table_rotation_in_base.T @ extrinsics.rotation).T
    origin = workspace.base_to_table(extrinsics.position)
    depth_m = -origin[2] / rays_table[..., 2]
    hit = origin[:2] + rays_table[..., :2] * depth_m[..., None]
    towel = np.all(np.abs(hit) < 0.1, axis=-1)
    depth_m = np.where(towel, (0.010 - origin[2]) / rays_table[..., 2], depth_m)
    depth = np.round(depth_m * 1000).astype(np.uint16)
    expected = HeightMapper.from_config(kinect, workspace)(depth).height
    assert 0.008 < expected.max() < 0.012

    goal = GoalDecoder(workspace, kinect)(numpy_to_image(depth, "16UC1"))

    np.testing.assert_array_equal(goal, expected)


# --- the IIM's stops -----------------------------------------------------------------------------------
def test_the_fold_runs_until_the_plan_is_empty(make_rig):
    rig = make_rig()
    rig.cell.outcomes = ["planned", "planned", "plan_empty"]
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert answer.success, answer.message
    assert answer.message.startswith(f"2 step(s), final IoU {flat_vs_folded_iou():.3f} to the goal, "
                                     f"stopped: plan_empty")
    assert rig.cell.log == ["home", "action", "action"]  # the fold starts with the gripper open, the arm home
    first, second = rig.cell.requests
    # the first observation is one taken after the arm was home
    assert stamp_ns(first.header.stamp) > stamp_ns(rig.cell.homes[0].stamp)
    assert first.header.frame_id == "base_link" and len(first.poses) == 2
    assert stamp_ns(second.header.stamp) > stamp_ns(first.header.stamp)  # a fresh observation each step
    assert rig.cell.stops == 0
    # the fold's steps: zero at its start, then before each action the stamp of its observation
    assert rig.cell.fold_steps == [0, stamp_ns(first.header.stamp), stamp_ns(second.header.stamp)]
    rig.wait(lambda: rig.cell.debug_images and rig.cell.statuses[-1].startswith("idle; last fold: 2 step(s)"),
             "the debug image and the final status")
    assert rig.cell.debug_images[0].encoding == "bgr8" and rig.cell.debug_images[0].width == 600
    assert any(s.startswith("folding: step 2/8") for s in rig.cell.statuses)
    # one timing per executed step; the parts are non-negative and add up to at most the step
    rig.wait(lambda: len(rig.cell.timings) == 2, "the step timings")
    assert [t.step for t in rig.cell.timings] == [1, 2]
    for t in rig.cell.timings:
        assert min(t.observation_s, t.planning_s, t.motion_s) >= 0.0
        assert t.observation_s + t.planning_s + t.motion_s <= t.step_s + 1e-6
        # the scripted planner and proposer answer a frame at once, and frames come every 50 ms
        assert t.planning_s < t.step_s and t.observation_s <= t.step_s


def test_a_step_timing_counts_frames_the_planner_skipped_as_planning():
    """Arm home at 10.1 s (wall); frame 1 (stamp 1 s) is stale (settled from 4 s on), frames 5, 6, 7
    fresh, arriving at 10.2, 10.4, 10.6 s; the planner was busy and answered frame 7, whose action came
    at 10.9 s; the arm moved from 10.95 s to 14.0 s."""
    arrivals = {1 * 10**9: 10.0, 5 * 10**9: 10.2, 6 * 10**9: 10.4, 7 * 10**9: 10.6}

    timing = StepTiming.measured(1, 10.1, 4 * 10**9, 7 * 10**9, arrivals, 10.9, 10.95, 14.0)

    assert timing.step == 1
    assert timing.observation_s == pytest.approx(0.1)  # to the first fresh frame: the camera's part
    assert timing.planning_s == pytest.approx(0.7)     # from it to frame 7's action: the planner's stall
    assert (timing.motion_s, timing.step_s) == (pytest.approx(3.05), pytest.approx(3.9))


def test_the_fold_stops_when_the_replan_does_not_fit_in_its_action_budget(make_rig):
    rig = make_rig()  # extra_actions 1: a plan after the first plan's 1 step is followed if it has 1 step
    rig.cell.steps_remaining = [1, 1, 2]  # one step to go; after the action still one (a retry); then two
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success, answer.message  # the fold ran to its end, but the goal was not reached
    assert "2 step(s), final IoU" in answer.message
    assert answer.message.endswith("stopped: action_budget (the plan's 2 step(s) do not fit in the 0 action(s) left "
                                   "of the budget (the first plan's 1 step(s) + 1 extra; 2 executed))")
    assert len(rig.cell.requests) == 2


def test_the_fold_stops_after_max_steps_and_on_the_goal_state_iou_is_one(make_rig):
    rig = make_rig(max_steps=2)
    rig.cell.observation = FOLDED
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    # an IoU of one is no success: only the planner's empty plan says the goal's node was reached
    assert not answer.success
    assert answer.message == "2 step(s), final IoU 1.000 to the goal, stopped: max_steps (2 action(s) executed)"


def test_an_action_below_the_threshold_ends_the_fold_before_it_moves(make_rig):
    rig = make_rig(min_action_px=10.0)
    rig.cell.action_m = 0.02  # 8 px at 2.5 mm/px
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success
    assert answer.message.startswith("0 step(s)") and "action_too_short (8.0 px < 10.0 px)" in answer.message
    assert rig.cell.requests == []


def test_a_plan_without_a_roadmap_path_ends_the_fold_as_a_failure(make_rig):
    rig = make_rig()
    rig.cell.outcomes = ["planned", "no_path"]
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success  # no_path is no stop of the IIM's own: the fold did not run to its end
    assert answer.message.startswith("1 step(s)") and answer.message.endswith(
        "stopped: no_path (fpm_planner: scripted no_path)")
    assert len(rig.cell.requests) == 1


# --- faults ---------------------------------------------------------------------------------------------
def test_a_fold_while_one_runs_is_refused_and_cancel_stops_the_arm(make_rig):
    rig = make_rig()
    rig.cell.driver = "hang"
    rig.set_goal(goal_image())
    first = rig.fold_client.call_async(Trigger.Request())
    rig.wait(lambda: rig.cell.requests, "the first request")

    second = rig.call(rig.fold_client, timeout_s=5.0)
    assert (second.success, second.message) == (False, "refused: a fold is already running")
    cancel = rig.call(rig.cancel_client, timeout_s=5.0)
    assert cancel.success and "stopped" in cancel.message
    rig.wait(first.done, "the first fold's answer")

    answer = first.result()
    assert not answer.success
    assert "stopped: cancelled" in answer.message and answer.message.startswith("0 step(s)")
    assert rig.cell.stops == 1 and len(rig.cell.requests) == 1
    assert not rig.call(rig.cancel_client).success  # nothing left to cancel


def test_cancel_between_actions_ends_the_wait_without_stopping_the_arm(make_rig):
    rig = make_rig(plan_timeout_s=60.0)
    rig.cell.planner_up = False  # the fold waits for a plan
    rig.set_goal(goal_image())
    first = rig.fold_client.call_async(Trigger.Request())
    rig.wait(lambda: any("waiting for a plan" in s for s in rig.cell.statuses), "the fold to wait for a plan")

    cancel = rig.call(rig.cancel_client, timeout_s=5.0)
    rig.wait(first.done, "the fold's answer", timeout_s=5.0)

    assert cancel.success and cancel.message == "cancelling before the next action"
    assert not first.result().success
    assert "stopped: cancelled (cancelled on /fold_cancel while waiting for plan for a fresh observation)" \
        in first.result().message
    assert rig.cell.stops == 0 and rig.cell.requests == []


def test_a_silent_planner_times_out_and_the_next_fold_works_once_it_is_back(make_rig):
    rig = make_rig(plan_timeout_s=0.5)
    rig.cell.planner_up = False
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)
    assert not answer.success
    assert "stopped: timeout (no plan for a fresh observation within 0.5 s (node clock); fresh observations but " \
        "no plan info for this goal arrived: is fpm_planner running?)" in answer.message
    assert rig.cell.requests == []

    rig.cell.planner_up = True
    rig.cell.outcomes = ["plan_empty"]
    assert rig.call(rig.fold_client).success


def test_plans_that_name_no_fold_step_after_an_action_time_out_naming_the_topic(make_rig):
    """A planner deaf to /defnet/fold_step plans every step as a fold's first: the first action goes,
    the next step's plans are not replans after it, and the fold says so."""
    rig = make_rig(plan_timeout_s=0.5)
    rig.cell.outcomes = ["planned", "planned", "plan_empty"]
    rig.cell.planner_hears_fold_steps = False
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success and len(rig.cell.requests) == 1
    step = stamp_ns(rig.cell.requests[0].header.stamp)
    assert answer.message.endswith(f"plan info for another fold step than this fold's ({step} ns) only: does "
                                   "fpm_planner receive /defnet/fold_step?)")
    rig.cell.planner_hears_fold_steps = True  # the next fold starts at fold step 0 again, and runs
    rig.cell.outcomes = ["plan_empty"]
    assert rig.call(rig.fold_client).success and rig.cell.fold_steps[-1] == 0


def test_camera_frames_that_stop_time_out_naming_the_camera(make_rig):
    rig = make_rig(plan_timeout_s=0.5)
    rig.cell.camera_up = False
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success
    assert answer.message.endswith("no fresh observation on /defnet/observation: camera or kinect_ingest down?)")
    assert rig.cell.requests == []


def test_a_silent_proposer_times_out_naming_it(make_rig):
    rig = make_rig(plan_timeout_s=0.5)
    rig.cell.proposer_up = False
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success
    assert answer.message.endswith("plans but no action arrived: is fam_proposer running?)")
    assert rig.cell.requests == []


def test_an_observation_that_the_proposer_missed_is_skipped(make_rig):
    """Best-effort frames can reach the planner and not the proposer: the next frame is used."""
    rig = make_rig()
    rig.cell.outcomes = ["planned", "plan_empty"]
    rig.cell.proposer_skips = 3
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert answer.success and answer.message.startswith("1 step(s)")


def test_requests_wait_for_the_driver_itself_not_any_subscriber(make_rig):
    rig = make_rig(peer_name="request_logger")  # subscribes to the requests, but is not ur5_driver
    # the scripted driver of an earlier test in this process may linger in the graph a moment
    rig.wait(lambda: not rig.coordinator.driver_subscribed(), "an earlier test's driver to leave the graph")
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success and rig.cell.log == []  # not even the move home was sent
    assert "stopped: timeout (no ur5_driver subscribed to /ur5_driver/home within 5 s" in answer.message


def test_a_driver_that_refuses_ends_the_fold_with_its_reason(make_rig):
    rig = make_rig()
    rig.cell.driver = "refuse"
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success
    assert "stopped: driver_refused (ur5_driver: action 1: scripted refused)" in answer.message


def test_a_fold_whose_move_home_is_refused_ends_before_any_action(make_rig):
    rig = make_rig()
    rig.cell.home_driver = "refuse"
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success and answer.message.startswith("0 step(s)")
    assert "stopped: driver_refused (ur5_driver: the move home: scripted refused)" in answer.message
    assert rig.cell.log == ["home"]


def test_a_driver_that_never_answers_is_stopped_after_the_motion_timeout(make_rig):
    rig = make_rig(motion_timeout_s=1.0)
    rig.cell.driver = "hang"
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success
    assert "stopped: timeout (no result from ur5_driver within 1 s (node clock))" in answer.message
    assert rig.cell.stops == 1


def test_a_sim_clock_that_stops_ends_the_fold_naming_clock(make_rig):
    """use_sim_time: the test's /clock runs (10 ms per 10 ms of wall time), the fold waits for a
    plan, then /clock stops: the fold ends on the frozen clock, long before any timeout."""
    rig = make_rig(use_sim_time=True, clock_timeout_s=1.0, plan_timeout_s=3600.0)
    clock_pub = rig.peer.create_publisher(Clock, "/clock", 10)
    sim_ns = [10**9]
    ticking = threading.Event()
    ticking.set()

    def tick():
        if ticking.is_set():
            sim_ns[0] += 10**7
            clock_pub.publish(Clock(clock=Time(nanoseconds=sim_ns[0]).to_msg()))

    rig.peer.create_timer(0.01, tick, clock=rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME))
    rig.wait(lambda: rig.coordinator.now_ns() > 10**9, "the coordinator on the test's /clock")
    rig.cell.planner_up = False
    rig.set_goal(goal_image())
    fold = rig.fold_client.call_async(Trigger.Request())
    rig.wait(lambda: any("waiting for a plan" in s for s in rig.cell.statuses), "the fold to wait for a plan")
    ticking.clear()
    stopped_at = sim_ns[0]

    rig.wait(fold.done, "the fold's answer")

    answer = fold.result()
    assert not answer.success
    assert "stopped: clock_frozen (/clock has not advanced for 1 s of wall time (node clock at " \
        f"{stopped_at * 1e-9:.3f} s) while waiting for plan for a fresh observation" in answer.message


def test_no_sim_clock_at_all_ends_the_fold_naming_clock(make_rig):
    """use_sim_time with no /clock: the node clock stays at 0."""
    rig = make_rig(use_sim_time=True, clock_timeout_s=1.0)
    rig.cell.planner_up = False
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success
    assert "clock_frozen (/clock has not advanced for 1 s of wall time (node clock at 0.000 s: none received)" \
        in answer.message


def test_a_driver_that_leaves_the_graph_mid_motion_ends_the_fold_at_once(make_rig):
    rig = make_rig(motion_timeout_s=3600.0)
    rig.cell.driver = "hang"
    rig.set_goal(goal_image())
    fold = rig.fold_client.call_async(Trigger.Request())
    rig.wait(lambda: rig.cell.requests, "the request")

    rig.between_spins.append(lambda: rig.peer.destroy_subscription(rig.cell.request_sub))  # as the driver's exit does
    rig.wait(fold.done, "the fold's answer")

    answer = fold.result()
    assert not answer.success and answer.message.startswith("0 step(s)")
    assert "stopped: driver_lost (ur5_driver left the graph during action 1 (its subscription to " \
        "/ur5_driver/pick_place is gone))" in answer.message


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_mid_fold_is_answered_before_the_coordinator_exits(signum):
    """The coordinator in a process of its own (as bringup runs it), the cell in this one: SIGINT /
    SIGTERM while the arm moves stops the arm and answers /fold ``shutdown`` before the process ends."""
    context = rclpy.Context()
    rclpy.init(context=context)
    peer = rclpy.create_node("ur5_driver", context=context)
    cell = ScriptedCell(peer)
    cell.driver = "hang"
    fold_client = peer.create_client(Trigger, FOLD_SERVICE)
    executor = MultiThreadedExecutor(num_threads=4, context=context)
    executor.add_node(peer)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    process = subprocess.Popen([sys.executable, "-m", "defnet_ros.iim_coordinator", "--ros-args", "-p", "settle_s:=0.0",
                                "-p", "publish_debug_image:=false"], env=env)

    def spin_until(condition, what, timeout_s=60.0):
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline and process.poll() is None, f"waiting for {what}"
            executor.spin_once(timeout_sec=0.02)

    try:
        spin_until(fold_client.service_is_ready, "/fold")
        cell.publish_goal(goal_image())
        spin_until(lambda: cell.statuses and goal_set_id(cell.statuses[-1]) is not None, "the goal")
        fold = fold_client.call_async(Trigger.Request())
        spin_until(lambda: cell.requests, "the request")

        process.send_signal(signum)
        spin_until(fold.done, "the fold's answer")

        assert not fold.result().success
        assert fold.result().message.startswith("0 step(s)") and fold.result().message.endswith(
            f"stopped: shutdown (iim_coordinator shutting down ({signal.Signals(signum).name}) while waiting for "
            "result from ur5_driver)")
        assert process.wait(timeout=30) == 0
        spin_until(lambda: cell.stops == 1, "the arm stopped")
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        shutdown_executor(executor)
        peer.destroy_node()
        rclpy.try_shutdown(context=context)


def test_a_parameter_set_applies_to_the_next_fold_and_a_read_only_one_is_refused(make_rig):
    rig = make_rig(max_steps=3)
    rig.set_goal(goal_image())

    max_steps, period = rig.coordinator.set_parameters([Parameter("max_steps", value=1),
                                                        Parameter("status_period_s", value=5.0)])

    assert max_steps.successful and not period.successful and "read-only" in period.reason
    answer = rig.call(rig.fold_client)
    assert answer.message.endswith("stopped: max_steps (1 action(s) executed)")
    assert rig.coordinator.get_parameter("status_period_s").value == 0.1


@pytest.mark.parametrize("name, value", [("max_steps", 0), ("min_action_px", -1.0), ("wall_guard_s", 0.0)])
def test_parameters_out_of_range_are_refused_naming_the_range(name, value):
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(rclpy.exceptions.InvalidParameterValueException, match=name):
            IimCoordinator(context=context, parameter_overrides=[Parameter(name, value=value)])
    finally:
        rclpy.try_shutdown(context=context)


def test_shutdown_executor_lets_the_callbacks_already_running_end_first():
    """Jazzy's executor.shutdown() alone returns while a pool thread still runs a callback, and
    destroys the guard condition that callback's task triggers (InvalidHandle, never retrieved)."""
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("slow_timer", context=context)
    started, ended = threading.Event(), threading.Event()

    def slow_callback():
        started.set()
        time.sleep(0.3)
        ended.set()

    node.create_timer(0.01, slow_callback)
    executor = MultiThreadedExecutor(num_threads=2, context=context)
    executor.add_node(node)
    try:
        while not started.is_set():
            executor.spin_once(timeout_sec=0.05)

        shutdown_executor(executor)

        assert ended.is_set()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
