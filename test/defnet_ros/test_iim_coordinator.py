"""iim_coordinator in-process against a scripted cell: a peer node plays camera, planner, proposer
and driver with the real message formats, so each IIM stop, each refusal and each fault is made
to happen on purpose.

The coordinator runs on a MultiThreadedExecutor, as in its main(); the test thread only waits on
futures. Observations are the synthetic towels of defnet_core.bench_policy: flat, and folded (one
corner onto the band next to it: its cloth is a subset of the flat towel's, so its IoU with the
flat towel is the ratio of their cloth pixel counts).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger

from defnet_core.bench_policy import synthetic_observations
from defnet_core.perception import KinectConfig
from defnet_core.robot.pick_place import ExecutionResult, Outcome
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.conversions import numpy_to_image, points_to_pose_array
from defnet_ros.graph_messages import (ACTION_TOPIC, DEBUG_IMAGE_TOPIC, FOLD_CANCEL_SERVICE, FOLD_SERVICE,
                                       FOLD_STEP_TOPIC, GOAL_QOS,
                                       GOAL_TOPIC, OBSERVATION_TOPIC, PLAN_INFO_TOPIC, RELIABLE, STATUS_TOPIC,
                                       STEP_TIMING_TOPIC, SUBGOAL_TOPIC, PlanInfo, stamp_ns)
from defnet_ros.iim_coordinator import IimCoordinator, StepTiming, shutdown_executor
from defnet_ros.ur5_driver import REQUEST_TOPIC, RESULT_TOPIC, STOP_SERVICE, result_message

FLAT, FOLDED = (o.height for o in synthetic_observations(WorkspaceConfig.load().image_size_px))
GOAL_SEC = 1
FOLD_TIMEOUT_S = 30.0


class ScriptedCell:
    """Camera (an observation every 50 ms), planner, proposer and driver in one peer node.

    ``outcomes[i]``: the plan outcome while i actions have been executed (the last one repeats);
    ``action_m``: the action's length; ``driver``: "done", "refuse" or "hang" (no result until
    /ur5_driver/stop, then "stopped"); ``camera_up`` / ``planner_up`` / ``proposer_up`` False: that
    one is silent; ``planner_hears_fold_steps`` False: the planner's plan info names no fold step."""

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
        self.fold_steps: list[int] = []  # the coordinator's /defnet/fold_step stamps, in order
        self.requests: list[PoseArray] = []
        self.stops = 0
        self._hanging = None
        self.obs_pub = node.create_publisher(Image, OBSERVATION_TOPIC, qos_profile_sensor_data)
        self.info_pub = node.create_publisher(DiagnosticArray, PLAN_INFO_TOPIC, RELIABLE)
        self.subgoal_pub = node.create_publisher(Image, SUBGOAL_TOPIC, RELIABLE)
        self.action_pub = node.create_publisher(PoseArray, ACTION_TOPIC, RELIABLE)
        self.result_pub = node.create_publisher(DiagnosticArray, RESULT_TOPIC, RELIABLE)
        self.goal_pub = node.create_publisher(Image, GOAL_TOPIC, GOAL_QOS)
        node.create_subscription(PoseArray, REQUEST_TOPIC, self.on_request, RELIABLE)
        node.create_subscription(Header, FOLD_STEP_TOPIC, lambda m: self.fold_steps.append(stamp_ns(m.stamp)), GOAL_QOS)
        node.create_service(Trigger, STOP_SERVICE, self.on_stop)
        self.statuses: list[str] = []
        self.debug_images: list[Image] = []
        self.timings: list[StepTiming] = []
        node.create_subscription(DiagnosticArray, STEP_TIMING_TOPIC, lambda m: self.timings.append(StepTiming.from_msg(m)),
                                 RELIABLE)
        node.create_subscription(String, STATUS_TOPIC, lambda m: self.statuses.append(m.data), GOAL_QOS)
        node.create_subscription(Image, DEBUG_IMAGE_TOPIC, self.debug_images.append, qos_profile_sensor_data)
        node.create_timer(0.05, self.publish_observation)

    def publish_goal(self, msg: Image) -> None:
        msg.header.stamp.sec = GOAL_SEC
        self.goal_pub.publish(msg)

    def publish_observation(self) -> None:
        if not self.camera_up:
            return
        header = Header(stamp=self.node.get_clock().now().to_msg(), frame_id="defnet_table")
        self.obs_pub.publish(numpy_to_image(self.observation, "32FC1", header))
        if self.planner_up:
            self.plan(header)

    def plan(self, header: Header) -> None:
        outcome = self.outcomes[min(len(self.requests), len(self.outcomes) - 1)]
        steps = self.steps_remaining[min(len(self.requests), len(self.steps_remaining) - 1)]
        fold_step = self.fold_steps[-1] if self.fold_steps and self.planner_hears_fold_steps else 0
        info = PlanInfo(outcome, f"scripted {outcome}", steps_remaining=steps if outcome == "planned" else 0,
                        goal_stamp_ns=GOAL_SEC * 10**9, fold_step_stamp_ns=fold_step)
        if outcome == "planned":
            self.subgoal_pub.publish(numpy_to_image(FOLDED, "32FC1", header))
        if outcome == "planned" and self.proposer_skips:
            self.proposer_skips -= 1
        elif outcome == "planned" and self.proposer_up:
            grasp = np.array([0.40, 0.0, 0.0])
            self.action_pub.publish(points_to_pose_array([grasp, grasp + [self.action_m, 0.0, 0.0]],
                                                         Header(stamp=header.stamp, frame_id="base_link")))
        self.info_pub.publish(info.to_msg(header))

    def on_request(self, msg: PoseArray) -> None:
        self.requests.append(msg)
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
    def __init__(self, peer_name="ur5_driver", **parameters):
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
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.spin, daemon=True)
        self.thread.start()
        self.wait(lambda: self.fold_client.service_is_ready() and self.cancel_client.service_is_ready(), "services")

    def spin(self) -> None:
        # not executor.spin(): its shutdown destroys the guard condition while spin is still waiting on
        # it (rclpy Jazzy: AttributeError in the spin thread); close() ends this loop before shutdown
        while not self.stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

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


# --- the IIM's stops -----------------------------------------------------------------------------------
def test_the_fold_runs_until_the_plan_is_empty(make_rig):
    rig = make_rig()
    rig.cell.outcomes = ["planned", "planned", "plan_empty"]
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert answer.success, answer.message
    assert answer.message.startswith(f"2 step(s), final IoU {flat_vs_folded_iou():.3f} to the goal, "
                                     f"stopped: plan_empty")
    assert len(rig.cell.requests) == 2
    first, second = rig.cell.requests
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


def test_the_fold_stops_when_the_replan_does_not_fit_in_its_action_budget(make_rig):
    rig = make_rig()  # extra_actions 1: a plan after the first plan's 1 step is followed if it has 1 step
    rig.cell.steps_remaining = [1, 1, 2]  # one step to go; after the action still one (a retry); then two
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert answer.success, answer.message
    assert "2 step(s), final IoU" in answer.message
    assert answer.message.endswith("stopped: action_budget (the plan's 2 step(s) do not fit in the 0 action(s) left "
                                   "of the budget (the first plan's 1 step(s) + 1 extra; 2 executed))")
    assert len(rig.cell.requests) == 2


def test_the_fold_stops_after_max_steps_and_on_the_goal_state_iou_is_one(make_rig):
    rig = make_rig(max_steps=2)
    rig.cell.observation = FOLDED
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert answer.success
    assert answer.message == "2 step(s), final IoU 1.000 to the goal, stopped: max_steps (2 action(s) executed)"


def test_an_action_below_the_threshold_ends_the_fold_before_it_moves(make_rig):
    rig = make_rig(min_action_px=10.0)
    rig.cell.action_m = 0.02  # 8 px at 2.5 mm/px
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert answer.success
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
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success and rig.cell.requests == []
    assert "stopped: timeout (no ur5_driver subscribed to /ur5_driver/pick_place within 5 s" in answer.message


def test_a_driver_that_refuses_ends_the_fold_with_its_reason(make_rig):
    rig = make_rig()
    rig.cell.driver = "refuse"
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success
    assert "stopped: driver_refused (ur5_driver: scripted refused)" in answer.message


def test_a_driver_that_never_answers_is_stopped_after_the_motion_timeout(make_rig):
    rig = make_rig(motion_timeout_s=1.0)
    rig.cell.driver = "hang"
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success
    assert "stopped: timeout (no result from ur5_driver within 1 s (node clock))" in answer.message
    assert rig.cell.stops == 1


def test_a_frozen_sim_clock_cannot_hang_a_fold(make_rig):
    """use_sim_time with no /clock: the node clock stays at 0, the wall-clock guard ends the wait."""
    rig = make_rig(use_sim_time=True, wall_guard_s=1.0)
    rig.cell.planner_up = False
    rig.set_goal(goal_image())

    answer = rig.call(rig.fold_client)

    assert not answer.success
    assert "wall-clock guard of 1 s; the node clock advanced 0.0 s (is /clock frozen?)" in answer.message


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
