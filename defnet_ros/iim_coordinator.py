"""iim_coordinator: the IIM loop (paper, Sec. "Iterative interactive module") over the node graph.

A thin node that drives :class:`defnet_core.iim.IIMRun`, the same rules :func:`defnet_core.iim.run_iim`
runs over the simulator in ``defnet eval``, with what arrives over the graph. It alone reads the
user's goal (``/defnet/goal_image``), checks it once and gives each goal it accepts a goal id of its
own; a fold hands its goal to fpm_planner with that id (``/defnet/fold_goal``) and acts only on
plans naming it. A fold starts from a known state: ur5_driver opens the gripper and moves the arm
home (``/ur5_driver/home``, through the driver's safety checks). Then each step takes a
fresh observation (one stamped after the arm is back home and the towel had ``settle_s`` to
settle), the planner's answer for it (plan info + sub-goal) and the proposer's action for it, all
matched by the observation's stamp, feeds the plan info and the action to the IIMRun, sends the
action to ur5_driver and waits for its result. The IIMRun's stops end the fold (the plan is empty,
the action is shorter than ``min_action_px``, ``max_steps`` actions, the action budget of the first
plan's steps plus ``extra_actions``: the fold ran to its end; no path on the roadmap); so does
something failing on the graph. Only the empty plan (the IIM judged the goal reached) answers
success; every other stop answers false with the reason.
Interfaces (QoS in brackets):

- ``/fold`` std_srvs/Trigger: runs one fold to the latest goal and answers when it ends: ``success``
  (true only for ``plan_empty``) and ``message`` "<n> step(s), final IoU <iou> to the goal, stopped:
  <reason> (<detail>)". Refused at once (success false, nothing moves) while a fold runs, without a
  goal, or when the latest goal image is not a goal (encoding, size, NaN, no cloth, outside the
  workspace). Also answered when the driver leaves the graph mid-motion (``driver_lost``), when
  ``/clock`` stands still for ``clock_timeout_s`` of wall time with use_sim_time (``clock_frozen``),
  and on SIGINT / SIGTERM before the node exits (``shutdown``, the arm told to stop).
- ``/fold_cancel`` std_srvs/Trigger: stops the fold between actions; during a motion it also calls
  ``/ur5_driver/stop`` at once. The fold answers false, reason ``cancelled``.
- in: ``/defnet/goal_image`` [reliable, transient local, 1] (see GoalDecoder; this node is its only
  subscriber), ``/defnet/observation``
  [sensor data], ``/defnet/plan_info`` and ``/defnet/subgoal`` (fpm_planner), ``/defnet/action``
  (fam_proposer), ``/ur5_driver/result`` [reliable, 10].
- out: ``/defnet/fold_goal`` sensor_msgs/Image 32FC1 [reliable, transient local, 1]: the fold's goal
  height map, ``header.frame_id`` its goal id, as each fold begins (graph_messages, "Fold goals").
  ``/defnet/fold_step`` std_msgs/Header [reliable, transient local, 1], ``frame_id`` the fold's goal
  id: stamp zero when a fold begins, then before each action the stamp of the observation it was
  planned from, and an empty ``frame_id`` when the fold ends (the planner rests); only plan info
  naming the latest step and the goal id is acted on, so every step's plan is the planner's replan
  after the last action (graph_messages, "Fold steps"). ``/ur5_driver/home`` std_msgs/Header
  [reliable, 10] (a new non-zero stamp each fold) and ``/ur5_driver/pick_place``
  geometry_msgs/PoseArray [reliable, 10] (stamp = the observation's), each answered on
  ``/ur5_driver/result`` by stamp,
  ``/defnet/status`` std_msgs/String [reliable, transient local, 1]: one human-readable line on every
  change (a goal taken or refused included) and every ``status_period_s`` of wall time, ending
  ``[goal <id> set]``, ``[goal <id> refused: <why>]`` (every goal message gets an id) or
  ``[goal: no goal received ...]``; ``/defnet/debug_image`` bgr8 [sensor data]:
  current (with the action's arrow) | sub-goal | goal, at every step and at the end;
  ``/defnet/step_timing`` diagnostic_msgs/DiagnosticArray [reliable, 10] after every executed step,
  wall seconds measured here (StepTiming): ``observation_s`` from the arm home to the first fresh
  frame's arrival (settling and the camera), ``planning_s`` from then to the arrival of the action
  for the frame the step used (the planner, frames it skipped while busy included, the proposer and
  their messages), ``motion_s`` from the request to the driver's result
  (the arm, and in simulation the cloth), ``step_s`` their sum with the coordinator's own time.

Threads: a MultiThreadedExecutor; ``/fold`` runs in a reentrant callback group (so a second call is
answered while the first runs), the inputs, ``/fold_cancel``, the driver's stop client and the status
timer each in a group of their own, so the fold's waits never block what they wait for. Every wait
has a timeout in the node's clock (simulated time with ``use_sim_time``), a watch on that clock
(``clock_timeout_s``) and a wall-clock guard (``wall_guard_s``), so that a frozen /clock cannot hang
a fold. SIGINT / SIGTERM are handled by main(): a fold in progress ends and is answered, then the
node goes down.

Parameters (config/nodes.yaml, section ``iim_coordinator``): the IIM's settings and the timeouts are
applied when set (``ros2 param set``; a fold reads them as it starts); ``status_period_s`` and the
config files are read-only.
"""

from __future__ import annotations

import signal
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from rclpy.time import Time
from sensor_msgs.msg import Image
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger

from defnet_core.iim import IIMRun, PlanSummary
from defnet_core.metrics import mask_iou
from defnet_core.perception import KinectConfig
from defnet_core.policy import Action, PolicyConfig
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.conversions import (ImageFormatError, image_to_numpy, numpy_to_image, points_to_pose_array,
                                    pose_array_to_points)
from defnet_ros.graph_messages import (ACTION_TOPIC, BASE_FRAME, DEBUG_IMAGE_TOPIC, FOLD_CANCEL_SERVICE,
                                       FOLD_GOAL_TOPIC, FOLD_SERVICE, FOLD_STEP_TOPIC, GOAL_QOS, GOAL_TOPIC,
                                       OBSERVATION_TOPIC, PLAN_INFO_TOPIC,
                                       RELIABLE, STATUS_TOPIC, STEP_TIMING_TOPIC, SUBGOAL_TOPIC, GoalDecoder,
                                       GoalImageError, PlanInfo, bounded_put, panels_image, split_subgoals, stamp_ns)
from defnet_ros.params import apply_when_set, declare, set_attribute
from defnet_ros.ur5_driver import DRIVER_NODE, HOME_TOPIC, REQUEST_TOPIC, RESULT_TOPIC, STOP_SERVICE, parse_result

BUFFER_SIZE = 20  # messages of each input kept by stamp: a few seconds of camera frames
# wall seconds main() lets a fold in progress take to answer after SIGINT / SIGTERM (bringup kills
# a node 10 s after its SIGINT)
SHUTDOWN_ANSWER_S = 5.0


class FoldAborted(Exception):
    """Ends a fold early: ``reason`` (a word) and ``detail`` (what happened)."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason, self.detail = reason, detail


@dataclass
class FoldReport:
    steps: int
    reason: str
    detail: str
    iou: float | None

    @property
    def success(self) -> bool:
        """The IIM judged the goal reached: the plan from the last observation is empty (the towel is
        at the goal's roadmap node). Every other stop, the IIM's own included, is no success."""
        return self.reason == "plan_empty"

    @property
    def message(self) -> str:
        iou = f"{self.iou:.3f}" if self.iou is not None else "n/a (no observation)"
        return f"{self.steps} step(s), final IoU {iou} to the goal, stopped: {self.reason} ({self.detail})"


@dataclass
class StepTiming:
    """Wall seconds of one executed IIM step, measured at the coordinator (see the module docstring)."""

    step: int
    observation_s: float
    planning_s: float
    motion_s: float
    step_s: float

    def to_msg(self, header: Header) -> DiagnosticArray:
        values = [KeyValue(key=k, value=f"{getattr(self, k):.6f}") for k in ("observation_s", "planning_s",
                                                                             "motion_s", "step_s")]
        status = DiagnosticStatus(name="iim_coordinator", message=f"step {self.step}", hardware_id=str(self.step),
                                  values=values)
        return DiagnosticArray(header=header, status=[status])

    @classmethod
    def measured(cls, step: int, ready_wall: float, fresh_ns: int, stamp: int, observation_arrivals: dict,
                 action_arrival: float | None, motion_start: float, done: float) -> "StepTiming":
        """The step's timing from wall arrival times: the arm home at ``ready_wall``; the first fresh
        frame (stamped after ``fresh_ns``) arrived at the earliest of ``observation_arrivals`` (stamp
        -> wall time) past it, which ends ``observation_s`` (the camera's part); ``planning_s`` runs
        from there to the arrival of the action of the frame the step used (``stamp``): frames the
        planner skipped while it was busy count as planning, not as waiting for the camera."""
        fresh = [arrival for s, arrival in observation_arrivals.items() if s > fresh_ns]
        first = min(fresh, default=observation_arrivals.get(stamp, ready_wall))
        proposed = action_arrival if action_arrival is not None else first
        return cls(step, max(0.0, first - ready_wall), max(0.0, proposed - first), done - motion_start,
                   done - ready_wall)

    @classmethod
    def from_msg(cls, msg: DiagnosticArray) -> "StepTiming":
        status = msg.status[0]
        values = {kv.key: float(kv.value) for kv in status.values}
        return cls(int(status.hardware_id), values["observation_s"], values["planning_s"], values["motion_s"],
                   values["step_s"])


@dataclass
class Goal:
    height: np.ndarray
    mask: np.ndarray
    id: int  # the coordinator's goal id: what the planner's plan info names (graph_messages, "Fold goals")


class IimCoordinator(Node):
    def __init__(self, **node_kwargs):
        super().__init__("iim_coordinator", **node_kwargs)
        self.max_steps = declare(self, "max_steps", 8, "IIM: most pick-and-places per fold", 1, 100)
        self.extra_actions = declare(self, "extra_actions", PolicyConfig.extra_actions,
                                     "IIM: a fold takes at most its first plan's steps + this many actions; past the "
                                     "first plan's steps it follows a replan only if it fits", 0, 100)
        self.min_action_px = declare(self, "min_action_px", 10.0,
                                     "IIM: an action shorter than this (observation px) ends the fold", 0.0, 1000.0)
        self.settle_s = declare(self, "settle_s", 0.5,
                                "an observation is fresh when stamped this long after the arm is home (node clock)",
                                0.0, 60.0)
        self.plan_timeout_s = declare(self, "plan_timeout_s", 20.0,
                                      "wait for a fresh observation's plan info and action (node clock)", 0.1, 3600.0)
        self.motion_timeout_s = declare(self, "motion_timeout_s", 120.0,
                                        "wait for the driver's result of one pick-and-place (node clock)", 1.0, 3600.0)
        self.wall_guard_s = declare(self, "wall_guard_s", 600.0,
                                    "no single wait lasts longer than this in wall time (guards a frozen /clock)",
                                    1.0, 86400.0)
        self.clock_timeout_s = declare(self, "clock_timeout_s", 5.0,
                                       "with use_sim_time: a fold ends when /clock has not advanced for this long "
                                       "in wall time (the simulator stopped)", 0.1, 3600.0)
        status_period_s = declare(self, "status_period_s", 1.0, "/defnet/status period in wall time", 0.05, 60.0,
                                  read_only=True)
        self.publish_debug_image = declare(self, "publish_debug_image", True, "publish /defnet/debug_image")
        workspace = WorkspaceConfig.load(declare(self, "workspace_file", "workspace.yaml",
                                                 "workspace YAML (table pose, ROI)", read_only=True))
        kinect = KinectConfig.load(declare(self, "camera_file", "camera.yaml",
                                           "camera YAML (Kinect goals, cloth threshold)", read_only=True))
        self.workspace = workspace
        self.goal_decoder = GoalDecoder(workspace, kinect)

        # inputs, by stamp (ns), guarded by _inputs; the fold thread waits on it
        self._inputs = threading.Condition()
        self.observations: OrderedDict[int, np.ndarray] = OrderedDict()
        self.plan_infos: OrderedDict[int, PlanInfo] = OrderedDict()
        self.subgoals: OrderedDict[int, np.ndarray] = OrderedDict()
        self.actions: OrderedDict[int, np.ndarray] = OrderedDict()
        self.results: OrderedDict[int, tuple[bool, str, str]] = OrderedDict()
        # wall arrival times (time.monotonic) of the observations and actions, by stamp: StepTiming
        self.observation_arrivals: OrderedDict[int, float] = OrderedDict()
        self.action_arrivals: OrderedDict[int, float] = OrderedDict()
        self.goal: Goal | None = None
        self.goal_error = f"no goal received on {GOAL_TOPIC}"
        # goal ids: one more for every goal accepted, from the start-up's wall-clock microseconds, so
        # that a restarted coordinator never names a goal the planner still holds from before
        self._last_goal_id = time.time_ns() // 1000
        self.goal_message_id: int | None = None  # the latest goal message's id, taken or refused

        self._state = threading.Lock()  # guards _running, _motion_stamp, _status
        self._running = False
        self._motion_stamp: int | None = None
        self._cancel = threading.Event()
        self._shutdown: str | None = None  # why the node is shutting down (SIGINT, SIGTERM); a fold then ends
        self._status = "idle"

        inputs = MutuallyExclusiveCallbackGroup()
        self.create_subscription(Image, GOAL_TOPIC, self.on_goal, GOAL_QOS, callback_group=inputs)
        self.create_subscription(Image, OBSERVATION_TOPIC, self.on_observation, qos_profile_sensor_data,
                                 callback_group=inputs)
        self.create_subscription(DiagnosticArray, PLAN_INFO_TOPIC, self.on_plan_info, RELIABLE, callback_group=inputs)
        self.create_subscription(Image, SUBGOAL_TOPIC, self.on_subgoal, RELIABLE, callback_group=inputs)
        self.create_subscription(PoseArray, ACTION_TOPIC, self.on_action, RELIABLE, callback_group=inputs)
        self.create_subscription(DiagnosticArray, RESULT_TOPIC, self.on_result, RELIABLE, callback_group=inputs)
        self.request_pub = self.create_publisher(PoseArray, REQUEST_TOPIC, RELIABLE)
        self.home_pub = self.create_publisher(Header, HOME_TOPIC, RELIABLE)
        self._home_stamp = 0  # the latest home request's stamp (ns): each one's is new and non-zero
        self.fold_step_pub = self.create_publisher(Header, FOLD_STEP_TOPIC, GOAL_QOS)
        self.fold_goal_pub = self.create_publisher(Image, FOLD_GOAL_TOPIC, GOAL_QOS)
        self.status_pub = self.create_publisher(String, STATUS_TOPIC, GOAL_QOS)
        self.debug_pub = self.create_publisher(Image, DEBUG_IMAGE_TOPIC, qos_profile_sensor_data)
        self.timing_pub = self.create_publisher(DiagnosticArray, STEP_TIMING_TOPIC, RELIABLE)
        self.stop_client = self.create_client(Trigger, STOP_SERVICE, callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(Trigger, FOLD_SERVICE, self.on_fold, callback_group=ReentrantCallbackGroup())
        self.create_service(Trigger, FOLD_CANCEL_SERVICE, self.on_cancel,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(status_period_s, self.publish_status, callback_group=MutuallyExclusiveCallbackGroup(),
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        # applied when set: each fold reads them as it starts, each wait as it begins
        apply_when_set(self, {name: set_attribute(self, name) for name in (
            "max_steps", "extra_actions", "min_action_px", "settle_s", "plan_timeout_s", "motion_timeout_s",
            "wall_guard_s", "clock_timeout_s", "publish_debug_image")})
        self.set_status("idle")
        self.get_logger().info(f"ready: {FOLD_SERVICE} and {FOLD_CANCEL_SERVICE}")

    # --- inputs ------------------------------------------------------------------------------------
    def _put(self, buffer: OrderedDict, stamp, value, arrivals: OrderedDict | None = None) -> None:
        with self._inputs:
            bounded_put(buffer, stamp_ns(stamp), value, BUFFER_SIZE)
            if arrivals is not None:
                bounded_put(arrivals, stamp_ns(stamp), time.monotonic(), BUFFER_SIZE)
            self._inputs.notify_all()

    def on_goal(self, msg: Image) -> None:
        """Every goal message gets the next goal id, a refused one too (the status names it, so that a
        publisher can tell its goal's answer from an earlier one's)."""
        with self._inputs:
            self._last_goal_id += 1
            self.goal_message_id = self._last_goal_id
        try:
            height = self.goal_decoder(msg)
        except GoalImageError as exc:
            with self._inputs:
                self.goal, self.goal_error = None, str(exc)
            self.get_logger().warning(str(exc))
            self.publish_status()
            return
        with self._inputs:
            self.goal = Goal(height, self.goal_decoder.mask(height), self.goal_message_id)
            self.goal_error = ""
        self.get_logger().info(f"new goal {self.goal.id}: {int(self.goal.mask.sum())} cloth pixels")
        self.publish_status()

    def on_observation(self, msg: Image) -> None:
        try:
            self._put(self.observations, msg.header.stamp, image_to_numpy(msg, ("32FC1",)), self.observation_arrivals)
        except ImageFormatError as exc:
            self.get_logger().warning(f"observation dropped: {exc}", throttle_duration_sec=5.0)

    def on_plan_info(self, msg: DiagnosticArray) -> None:
        try:
            self._put(self.plan_infos, msg.header.stamp, PlanInfo.from_msg(msg))
        except ValueError as exc:
            self.get_logger().warning(f"plan info dropped: {exc}", throttle_duration_sec=5.0)

    def on_subgoal(self, msg: Image) -> None:
        try:
            self._put(self.subgoals, msg.header.stamp, split_subgoals(image_to_numpy(msg, ("32FC1",)))[0])
        except ImageFormatError as exc:
            self.get_logger().warning(f"sub-goal dropped: {exc}", throttle_duration_sec=5.0)

    def on_action(self, msg: PoseArray) -> None:
        self._put(self.actions, msg.header.stamp, pose_array_to_points(msg), self.action_arrivals)

    def on_result(self, msg: DiagnosticArray) -> None:
        try:
            self._put(self.results, msg.header.stamp, parse_result(msg))
        except ValueError as exc:
            self.get_logger().warning(f"driver result dropped: {exc}")

    # --- services ----------------------------------------------------------------------------------
    def on_fold(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._state:
            busy = self._running
            if not busy:
                self._running = True
                self._cancel.clear()  # under the lock: a cancel from now on is this fold's
        if busy:
            response.success, response.message = False, "refused: a fold is already running"
            return response
        try:
            with self._inputs:
                goal, goal_error = self.goal, self.goal_error
            if goal is None:
                response.success, response.message = False, f"refused: {goal_error}"
                return response
            report = self.fold(goal)
            response.success, response.message = report.success, report.message
            if report.success:  # (rclpy refuses one call site logging at two severities)
                self.get_logger().info(f"fold: {report.message}")
            else:
                self.get_logger().warning(f"fold: {report.message}")
            self.set_status(f"idle; last fold: {report.message}")
            return response
        finally:
            with self._state:
                self._running = False

    def on_cancel(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._state:
            running, motion = self._running, self._motion_stamp
        if not running:
            response.success, response.message = False, "no fold is running"
            return response
        self._cancel.set()
        with self._inputs:
            self._inputs.notify_all()
        if motion is not None:
            self.stop_arm("cancelled on " + FOLD_CANCEL_SERVICE)
        response.success = True
        response.message = "cancelling: the arm is being stopped" if motion is not None else \
            "cancelling before the next action"
        return response

    def begin_shutdown(self, why: str) -> None:
        """End the fold in progress (it answers ``shutdown`` and stops the arm if it moves); for main()
        on SIGINT / SIGTERM, before the node goes."""
        self._shutdown = why
        with self._inputs:
            self._inputs.notify_all()

    def fold_running(self) -> bool:
        with self._state:
            return self._running

    def stop_arm(self, why: str) -> None:
        """Ask the driver to halt now (not waited for: the result of the motion says it stopped)."""
        self.get_logger().warning(f"stopping the arm: {why}")
        if not self.context.ok():
            return
        if self.stop_client.service_is_ready():
            self.stop_client.call_async(Trigger.Request())
        else:
            self.get_logger().error(f"{STOP_SERVICE} is not available: the driver may be down")

    # --- the IIM loop --------------------------------------------------------------------------------
    def fold(self, goal: Goal) -> FoldReport:
        run = IIMRun(self.max_steps, self.min_action_px, self.extra_actions)
        current = None
        self.fold_goal_pub.publish(numpy_to_image(goal.height, "32FC1", Header(stamp=self.get_clock().now().to_msg(),
                                                                               frame_id=str(goal.id))))
        fold_step = self.publish_fold_step(0, goal)  # the stamp of the observation the last action came from; 0: none
        try:
            self.go_home()
            ready_ns, ready_wall = self.now_ns(), time.monotonic()
            while run.stop is None:
                step = run.actions_executed + 1
                self.set_status(f"folding: step {step}/{self.max_steps}: waiting for a plan")
                stamp, info, points = self.next_step(ready_ns, goal, fold_step)
                with self._inputs:
                    current = self.observations[stamp]
                if info.outcome == "no_path":
                    run.no_path(f"fpm_planner: {info.message}")
                    break
                if not info.ok:
                    raise FoldAborted(info.outcome, f"fpm_planner: {info.message}")
                if run.planned(PlanSummary(info.steps_remaining, info.start_node)):
                    break
                if len(points) != 2:
                    raise FoldAborted("no_action", "fam_proposer proposed no action (its log says why)")
                action = self.action_of(points)
                with self._inputs:
                    subgoal = self.subgoals.get(stamp)
                self.publish_debug(current, subgoal, goal, points)
                if run.proposed(action):
                    break
                if self._cancel.is_set():
                    raise FoldAborted("cancelled", f"cancelled on {FOLD_CANCEL_SERVICE} before action {step}")
                motion_start = time.monotonic()
                fold_step = self.publish_fold_step(stamp, goal)
                self.execute(stamp, points, step)
                ready_ns, now = self.now_ns(), time.monotonic()
                self.publish_timing(step, stamp, ready_ns, ready_wall, motion_start, now)
                ready_wall = now
                if run.executed(action):  # max_steps: the state it ended in is the next fresh frame
                    current = self.fresh_observation(ready_ns)
            reason, detail = run.stop.reason, run.stop.detail
        except FoldAborted as end:
            reason, detail = end.reason, end.detail
        finally:
            self.publish_fold_step(0, None)  # no fold runs: the planner rests
        if current is None:  # it ended before its first plan: the latest observation is the state
            with self._inputs:
                current = next(reversed(self.observations.values()), None)
        iou = mask_iou(self.goal_decoder.mask(current), goal.mask) if current is not None else None
        self.publish_debug(current, None, goal, None)
        return FoldReport(run.actions_executed, reason, detail, iou)

    def action_of(self, points: np.ndarray) -> Action:
        """The proposer's [grasp, place] (base_link) as an action in the observation's pixels."""
        pick_uv, place_uv = self.workspace.table_to_pixel(self.workspace.base_to_table(points)[:, :2])
        return Action.from_pixels(pick_uv, place_uv, self.workspace, self.min_action_px)

    def publish_fold_step(self, stamp: int, goal: Goal | None) -> int:
        """The fold step ``stamp`` of the fold to ``goal`` (None: no fold runs any more)."""
        if self.context.ok():
            self.fold_step_pub.publish(Header(stamp=Time(nanoseconds=stamp).to_msg(),
                                              frame_id=str(goal.id) if goal is not None else ""))
        return stamp

    def next_step(self, ready_ns: int, goal: Goal, fold_step: int) -> tuple[int, PlanInfo, np.ndarray | None]:
        """(stamp, plan info, action points or None) of the first observation stamped ``settle_s``
        after ``ready_ns`` that the planner answered for this goal after the fold step ``fold_step``
        and, when it planned a step, the proposer too. Any such frame will do: the planner skips
        frames while busy, and a best-effort frame may reach one node and not the other."""
        fresh_ns = ready_ns + int(self.settle_s * 1e9)

        def for_this_step(info: PlanInfo) -> bool:
            return (info.outcome != "no_goal" and info.goal_id == goal.id
                    and info.fold_step_stamp_ns == fold_step)

        def answered():
            for stamp, info in self.plan_infos.items():
                if stamp <= fresh_ns or stamp not in self.observations or not for_this_step(info):
                    continue
                if info.outcome != "planned":
                    return stamp, info, None
                if stamp in self.actions:
                    return stamp, info, self.actions[stamp]
            return None

        try:
            return self.wait_for(answered, self.plan_timeout_s, "plan for a fresh observation")
        except FoldAborted as exc:
            if exc.reason != "timeout":
                raise
            with self._inputs:
                fresh = [s for s in self.observations if s > fresh_ns]
                infos = [self.plan_infos[s] for s in fresh if s in self.plan_infos]
            ours = [i for i in infos if for_this_step(i)]
            why = ("plans but no action arrived: is fam_proposer running?" if any(i.outcome == "planned" for i in ours)
                   else f"plan info for another fold step than this fold's ({fold_step} ns) only: does fpm_planner "
                        f"receive {FOLD_STEP_TOPIC}?" if any(i.goal_id == goal.id for i in infos)
                   else f"plan info for other goals than this fold's (goal {goal.id}) only: does fpm_planner receive "
                        f"{FOLD_GOAL_TOPIC}?" if infos
                   else "fresh observations but no plan info for this goal arrived: is fpm_planner running?" if fresh
                   else f"no fresh observation on {OBSERVATION_TOPIC}: camera or kinect_ingest down?")
            raise FoldAborted("timeout", f"{exc.detail}; {why}") from None

    def fresh_observation(self, ready_ns: int) -> np.ndarray:
        fresh_ns = ready_ns + int(self.settle_s * 1e9)
        return self.wait_for(lambda: next((o for s, o in self.observations.items() if s > fresh_ns), None),
                             self.plan_timeout_s, "fresh observation", cancellable=False)

    def execute(self, stamp: int, points: np.ndarray, step: int) -> None:
        """Step ``step``'s (from 1) pick-and-place through the driver; FoldAborted unless it succeeded."""
        request = points_to_pose_array(points, Header(stamp=Time(nanoseconds=stamp).to_msg(), frame_id=BASE_FRAME))
        self.set_status(f"folding: step {step}/{self.max_steps}: the arm executes the action")
        self.drive(self.request_pub, REQUEST_TOPIC, request, stamp, f"action {step}")

    def go_home(self) -> None:
        """The fold's known start: ur5_driver opens the gripper and moves the arm home (its checks as
        for any motion); FoldAborted unless it did."""
        self._home_stamp = max(self.now_ns(), self._home_stamp + 1)
        self.set_status("folding: opening the gripper and moving the arm home")
        self.drive(self.home_pub, HOME_TOPIC, Header(stamp=Time(nanoseconds=self._home_stamp).to_msg()),
                   self._home_stamp, "the move home")

    def drive(self, publisher, topic: str, request, stamp: int, what: str) -> None:
        """Send ``request`` (stamp ``stamp``) to ur5_driver on ``topic`` and wait for its result;
        FoldAborted (the arm told to stop) unless it succeeded."""
        with self._state:
            self._motion_stamp = stamp
        try:
            # a reliable, volatile request reaches only a driver already matched: wait until the
            # driver's own subscription is in the graph and matched (just after start-up discovery may
            # still be under way; any other subscriber, a logger or a test, does not count)
            self.wait_for(lambda: True if self.driver_subscribed(publisher, topic) else None,
                          self.plan_timeout_s, f"ur5_driver subscribed to {topic}")
            publisher.publish(request)
            try:
                # the driver's subscription leaving the graph: the driver exited (a killed one's stays
                # until its DDS lease ends; the motion timeout covers that)
                found = self.wait_for(
                    lambda: self.results.get(stamp) or (None if self.driver_subscribed(publisher, topic) else ()),
                    self.motion_timeout_s, "result from ur5_driver", cancellable=False)
                if found == ():
                    raise FoldAborted("driver_lost", f"ur5_driver left the graph during {what} (its "
                                                     f"subscription to {topic} is gone)")
                success, outcome, message = found
            except FoldAborted as exc:
                self.stop_arm(exc.detail)
                raise
        finally:
            with self._state:
                self._motion_stamp = None
        if outcome == "stopped" and self._cancel.is_set():
            raise FoldAborted("cancelled", f"cancelled on {FOLD_CANCEL_SERVICE} during {what}: {message}")
        if not success:
            raise FoldAborted(f"driver_{outcome.replace(' ', '_')}", f"ur5_driver: {what}: {message}")

    def driver_subscribed(self, publisher=None, topic: str = REQUEST_TOPIC) -> bool:
        publisher = publisher or self.request_pub
        return publisher.get_subscription_count() > 0 and any(
            info.node_name == DRIVER_NODE for info in self.get_subscriptions_info_by_topic(topic))

    def wait_for(self, find, timeout_s: float, what: str, cancellable: bool = True):
        """``find()`` (called under the input lock) once it is not None; FoldAborted after ``timeout_s``
        of the node's clock, after ``wall_guard_s`` of wall time, with use_sim_time when /clock has not
        advanced for ``clock_timeout_s`` of wall time, on cancel (if ``cancellable``) or at shutdown."""
        start_clock, start_wall = self.now_ns(), time.monotonic()
        last_clock, clock_moved_wall = start_clock, start_wall
        sim_time = self.get_parameter("use_sim_time").value
        with self._inputs:
            while True:
                found = find()
                if found is not None:
                    return found
                if self._shutdown is not None or not self.context.ok():
                    raise FoldAborted("shutdown", f"iim_coordinator shutting down ({self._shutdown or 'context'}) "
                                                  f"while waiting for {what}")
                if cancellable and self._cancel.is_set():
                    raise FoldAborted("cancelled", f"cancelled on {FOLD_CANCEL_SERVICE} while waiting for {what}")
                clock, wall = self.now_ns(), time.monotonic()
                waited = (clock - start_clock) * 1e-9
                if waited >= timeout_s:
                    raise FoldAborted("timeout", f"no {what} within {timeout_s:g} s (node clock)")
                if clock != last_clock:
                    last_clock, clock_moved_wall = clock, wall
                elif sim_time and wall - clock_moved_wall >= self.clock_timeout_s:
                    raise FoldAborted("clock_frozen", (
                        f"/clock has not advanced for {self.clock_timeout_s:g} s of wall time (node clock at "
                        f"{clock * 1e-9:.3f} s{': none received' if clock == 0 else ''}) while waiting for {what}: "
                        "is the simulator (sim_cloth) running?"))
                if wall - start_wall >= self.wall_guard_s:
                    raise FoldAborted("timeout", f"no {what} within the wall-clock guard of {self.wall_guard_s:g} s; "
                                                 f"the node clock advanced {waited:.1f} s")
                self._inputs.wait(timeout=0.05)

    def now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    # --- status and pictures -------------------------------------------------------------------------
    def publish_timing(self, step: int, stamp: int, ready_ns: int, ready_wall: float, motion_start: float,
                       done: float) -> None:
        with self._inputs:
            timing = StepTiming.measured(step, ready_wall, ready_ns + int(self.settle_s * 1e9), stamp,
                                         dict(self.observation_arrivals), self.action_arrivals.get(stamp),
                                         motion_start, done)
        self.timing_pub.publish(timing.to_msg(Header(stamp=self.get_clock().now().to_msg())))
        self.get_logger().info(f"step {step}: {timing.step_s:.2f} s wall: fresh frame {timing.observation_s:.2f} s, "
                               f"plan + action {timing.planning_s:.3f} s, arm {timing.motion_s:.2f} s")

    def set_status(self, text: str) -> None:
        with self._state:
            self._status = text
        self.publish_status()

    def publish_status(self) -> None:
        if not self.context.ok():  # a fold ended by the shutdown has no one left to tell
            return
        with self._state:
            text = self._status
        with self._inputs:
            goal = (f"goal {self.goal.id} set" if self.goal is not None
                    else f"goal {self.goal_message_id} refused: {self.goal_error}" if self.goal_message_id is not None
                    else f"goal: {self.goal_error}")
        self.status_pub.publish(String(data=f"{text} [{goal}]"))

    def publish_debug(self, current, subgoal, goal: Goal, points) -> None:
        if not self.publish_debug_image or current is None or not self.context.ok():
            return
        arrow = None
        if points is not None:
            arrow = self.workspace.table_to_pixel(self.workspace.base_to_table(points)[:, :2]) + 0.5
        picture = panels_image([("current", current), ("sub-goal", subgoal), ("goal", goal.height)], arrow)
        self.debug_pub.publish(numpy_to_image(picture, "bgr8", Header(stamp=self.get_clock().now().to_msg())))


def shutdown_executor(executor: MultiThreadedExecutor) -> None:
    """Shut ``executor`` down once the callbacks it has already handed to its threads have ended.

    rclpy Jazzy's ``Executor.shutdown`` does not wait for them (its wait is skipped once its own
    shut-down flag is set) and destroys the guard condition that each of them triggers when it
    starts and ends: a callback still queued then fails with InvalidHandle inside a task nobody reads
    (printed at exit: "The following exception was never retrieved: cannot use Destroyable ...").
    Later rclpy waits for its thread pool itself (ros2/rclpy#1309); Jazzy's pool is only reachable
    by its private name. Call it after the spinning has stopped, so that nothing new is queued.
    """
    executor._executor.shutdown(wait=True)
    executor.shutdown()


def main(args=None):
    # SIGINT / SIGTERM are this node's own: a fold in progress is answered (``shutdown``) before the
    # context goes down, which rclpy's handlers would do at once, leaving its /fold caller unanswered
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = IimCoordinator()
    stop: list[str] = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda number, _: stop.append(signal.Signals(number).name))
    executor = MultiThreadedExecutor(num_threads=6)
    executor.add_node(node)
    try:
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        node.begin_shutdown(stop[0] if stop else "context shut down")
        deadline = time.monotonic() + SHUTDOWN_ANSWER_S
        while node.fold_running() and rclpy.ok() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        shutdown_executor(executor)  # waits for the /fold callback, its answer sent
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
