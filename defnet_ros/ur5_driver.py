"""ur5_driver: pick-and-place requests -> planned, checked UR5 + PGE-50 motions, one at a time.

A thin node over :mod:`defnet_core.robot`. Interfaces (QoS in brackets):

- ``/ur5_driver/pick_place`` geometry_msgs/PoseArray, in [reliable, 10]: exactly two poses,
  [grasp, place]: TCP positions in ``header.frame_id`` (``base_link``; ``table`` or
  ``defnet_table``, the table frame of workspace.yaml; or the Kinect's depth optical frame, through
  camera.yaml's mount). ``header.stamp`` identifies the request and must not be zero. Orientations
  are ignored: the grasp is top-down with the jaws across the fold (PickPlacePlanner).
- ``/ur5_driver/result`` diagnostic_msgs/DiagnosticArray, out [reliable, 10]: one per request;
  ``header.stamp`` = the request's stamp, ``header.frame_id`` its frame; one DiagnosticStatus named
  ``ur5_driver/pick_place``, level OK on success and ERROR otherwise, ``message`` says what
  happened (or why it was refused), values ``success`` (true/false), ``outcome``
  (done / refused / stopped / motion fault / gripper fault) and ``steps_completed``. A request
  that fails a check, or comes while another runs, is answered false and nothing moves.
- ``/ur5_driver/home`` std_msgs/Header, in [reliable, 10]: open the gripper and move the arm home
  (robot.yaml's home joints, out of the camera's view), checked like a pick-and-place; ``stamp``
  identifies the request (not zero), answered on ``/ur5_driver/result`` with that stamp and
  ``frame_id`` ``home`` (Ur5Driver.on_home). What a fold starts from.
- ``/ur5_driver/stop`` std_srvs/Trigger: halts the motion in progress (EmergencyStop + the back
  end's stop); its request is answered ``stopped``. The next accepted request clears the stop.
  Every stop (this service, a timeout, lost joint states, a fault, SIGINT / SIGTERM before the node
  goes down) is, on the topic back end, a one-point trajectory holding the measured joints at zero
  velocity (the joint trajectory controller refuses an empty one and would keep moving); on the
  RTDE back end servoStop.
- ``/ur5_driver/activate_gripper`` std_srvs/Trigger: gripper ``modbus``: connect and initialise
  the PGE-50-26 (its jaws move through their stroke: an operator's explicit step, never at start);
  requests are refused until it succeeds, and again after a gripper fault until it is repeated.
  Gripper ``topic``: nothing to do (answers success).
- ``/diagnostics`` diagnostic_msgs/DiagnosticArray, out [reliable, 10], every
  ``diagnostics_period_s`` of wall time: state, back ends, joint-state age, last result.
- Back end ``topic``: ``/scaled_joint_trajectory_controller/joint_trajectory`` out and
  ``/joint_states`` in (ur_robot_driver, or sim_cloth), ``/speed_scaling_state_broadcaster/speed_scaling``
  std_msgs/Float64 in [reliable, 10] (deadlines run at that speed) and
  ``/io_and_status_controller/robot_program_running`` std_msgs/Bool in [reliable, transient local,
  1] (false or never heard: requests refused, a running motion stopped); back end ``rtde``: ur_rtde
  servoJ (a protective stop refuses or ends a motion).
  Gripper ``topic``: ``/pge50/command`` std_msgs/Bool out, ``/pge50/state`` std_msgs/UInt8 in
  [reliable, transient local, 1]; gripper ``modbus``: the PGE-50-26 on robot.yaml's port, its grip
  state published on ``/pge50/state`` (out, same QoS) on every change the driver reads.

Every wait is on the node's clock, so ``use_sim_time`` runs it on the simulator's /clock. Motions
run in a worker thread: the executor keeps taking joint states, gripper states and the stop while
one executes.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass

import numpy as np
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray
from rclpy._rclpy_pybind11 import RCLError
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, Header, UInt8
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from defnet_core.perception import KinectConfig
from defnet_core.robot import (EmergencyStop, ExecutionError, ExecutionResult, GripperError, Outcome, Pge50Gripper,
                               PickPlaceExecutor, PickPlacePlanner, RobotConfig, RtdeServoBackend,
                               TopicGripper, TrajectoryTopicBackend)
from defnet_core.robot.errors import EmergencyStopped
from defnet_core.robot.trajectory import JointTrajectory as JointPath
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.kinect_ingest import OBSERVATION_FRAME
from defnet_ros.params import declare

DRIVER_NODE = "ur5_driver"
REQUEST_TOPIC = "/ur5_driver/pick_place"
RESULT_TOPIC = "/ur5_driver/result"
STOP_SERVICE = "/ur5_driver/stop"
HOME_TOPIC = "/ur5_driver/home"  # std_msgs/Header: open the gripper and move home (see on_home)
HOME_FRAME = "home"              # the frame_id of a home request's result
HOME_TOLERANCE_RAD = 1e-3        # joints this near home are home: no motion
TRAJECTORY_TOPIC = "/scaled_joint_trajectory_controller/joint_trajectory"
GRIPPER_COMMAND_TOPIC = "/pge50/command"
GRIPPER_STATE_TOPIC = "/pge50/state"
SPEED_SCALING_TOPIC = "/speed_scaling_state_broadcaster/speed_scaling"
PROGRAM_RUNNING_TOPIC = "/io_and_status_controller/robot_program_running"
ACTIVATE_GRIPPER_SERVICE = "/ur5_driver/activate_gripper"
RESULT_NAME = "ur5_driver/pick_place"
BACKENDS = ("topic", "rtde")
GRIPPERS = ("topic", "modbus")

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class RequestError(ValueError):
    """A pick-and-place request message that cannot be a request (refused before planning)."""


@dataclass(frozen=True)
class PickPlaceRequest:
    stamp: TimeMsg
    frame_id: str
    frame: str            # PickPlacePlanner's frame: base_link, table or camera
    grasp: np.ndarray     # (3,) in ``frame``
    place: np.ndarray


def request_frames(camera_frame_id: str) -> dict[str, str]:
    """header.frame_id -> the planner's frame."""
    return {"base_link": "base_link", "table": "table", OBSERVATION_FRAME: "table", camera_frame_id: "camera"}


def parse_request(msg: PoseArray, frames: dict[str, str]) -> PickPlaceRequest:
    """A PoseArray [grasp, place] -> PickPlaceRequest; RequestError says what is wrong."""
    if msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 0:
        raise RequestError("header.stamp identifies the request and its result; it must not be zero")
    if len(msg.poses) != 2:
        raise RequestError(f"a pick-and-place request is a PoseArray of 2 poses [grasp, place], got {len(msg.poses)}")
    if msg.header.frame_id not in frames:
        raise RequestError(f"unknown frame {msg.header.frame_id!r}; expected one of {sorted(frames)}")
    points = []
    for name, pose in zip(("grasp", "place"), msg.poses):
        point = np.array([pose.position.x, pose.position.y, pose.position.z], dtype=np.float64)
        if not np.all(np.isfinite(point)):
            raise RequestError(f"{name} position {point.tolist()} is not finite")
        points.append(point)
    return PickPlaceRequest(msg.header.stamp, msg.header.frame_id, frames[msg.header.frame_id], *points)


def result_message(stamp: TimeMsg, frame_id: str, result: ExecutionResult) -> DiagnosticArray:
    status = DiagnosticStatus(level=DiagnosticStatus.OK if result.success else DiagnosticStatus.ERROR,
                              name=RESULT_NAME, message=result.message, hardware_id="ur5",
                              values=[KeyValue(key="success", value=str(result.success).lower()),
                                      KeyValue(key="outcome", value=result.outcome.value),
                                      KeyValue(key="steps_completed", value=str(result.steps_completed))])
    return DiagnosticArray(header=Header(stamp=stamp, frame_id=frame_id), status=[status])


def parse_result(msg: DiagnosticArray) -> tuple[bool, str, str]:
    """A /ur5_driver/result message -> (success, outcome, message); its header.stamp is the request's."""
    statuses = [s for s in msg.status if s.name == RESULT_NAME]
    if len(statuses) != 1:
        raise ValueError(f"a result carries one DiagnosticStatus named {RESULT_NAME!r}, "
                         f"got {[s.name for s in msg.status]}")
    values = {kv.key: kv.value for kv in statuses[0].values}
    if values.get("success") not in ("true", "false") or "outcome" not in values:
        raise ValueError(f"a result needs values success (true/false) and outcome, got {values}")
    return values["success"] == "true", values["outcome"], statuses[0].message


def trajectory_message(joint_names, times, positions, velocities) -> JointTrajectory:
    """What TrajectoryTopicBackend publishes (a trajectory, or the one-point hold that stops the
    arm); header.stamp 0 = start now."""
    points = [JointTrajectoryPoint(positions=p.tolist(), velocities=v.tolist(),
                                   time_from_start=Duration(seconds=float(t)).to_msg())
              for t, p, v in zip(times, positions, velocities)]
    return JointTrajectory(joint_names=list(joint_names), points=points)


class Ur5Driver(Node):
    def __init__(self, **node_kwargs):
        super().__init__(DRIVER_NODE, **node_kwargs)
        backend = declare(self, "backend", "topic", f"motion back end, one of {BACKENDS}", read_only=True)
        gripper = declare(self, "gripper", "topic", f"gripper, one of {GRIPPERS}", read_only=True)
        robot_file = declare(self, "robot_file", "robot.yaml",
                             "robot YAML (kinematics, TCP offset, limits, motion, safety)", read_only=True)
        workspace_file = declare(self, "workspace_file", "workspace.yaml", "workspace YAML (table pose, ROI)", read_only=True)
        camera_file = declare(self, "camera_file", "camera.yaml", "camera YAML (the Kinect's mount in base_link)", read_only=True)
        gripper_timeout_s = declare(self, "gripper_timeout_s", 3.0,
                                    "topic gripper: open / close must settle within this (node clock)", 0.1, 60.0, read_only=True)
        diagnostics_period_s = declare(self, "diagnostics_period_s", 1.0, "/diagnostics period in wall time", 0.1, 60.0, read_only=True)
        if backend not in BACKENDS:
            raise ValueError(f"parameter backend must be one of {BACKENDS}, got {backend!r}")
        if gripper not in GRIPPERS:
            raise ValueError(f"parameter gripper must be one of {GRIPPERS}, got {gripper!r}")

        robot = RobotConfig.load(robot_file)
        kinect = KinectConfig.load(camera_file)
        self.T_base_camera = kinect.mount.extrinsics.T_base_camera
        self.frames = request_frames(kinect.depth.frame_id)
        self.planner = PickPlacePlanner(robot, WorkspaceConfig.load(workspace_file))
        self.backend_name, self.gripper_name = backend, gripper
        self.emergency_stop = EmergencyStop()

        self.result_pub = self.create_publisher(DiagnosticArray, RESULT_TOPIC, RELIABLE)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE)
        if backend == "topic":
            self.trajectory_pub = self.create_publisher(JointTrajectory, TRAJECTORY_TOPIC, RELIABLE)
            self.backend = TrajectoryTopicBackend(lambda *args: self.trajectory_pub.publish(trajectory_message(*args)),
                                                  robot.topic_backend, clock=self.now_s)
            self.create_subscription(JointState, "/joint_states", self.on_joint_state, RELIABLE)
            self.create_subscription(Float64, SPEED_SCALING_TOPIC,
                                     lambda msg: self.backend.on_speed_scaling(msg.data), RELIABLE)
            self.create_subscription(Bool, PROGRAM_RUNNING_TOPIC,
                                     lambda msg: self.backend.on_program_running(msg.data), LATCHED)
        else:
            self.backend = RtdeServoBackend(robot.rtde_backend, clock=self.now_s)
        if gripper == "topic":
            command_pub = self.create_publisher(Bool, GRIPPER_COMMAND_TOPIC, RELIABLE)
            self.gripper = TopicGripper(lambda close: command_pub.publish(Bool(data=close)), gripper_timeout_s,
                                        clock=self.now_s)
            self.create_subscription(UInt8, GRIPPER_STATE_TOPIC, lambda msg: self.gripper.on_state(msg.data), LATCHED)
        else:  # connected and initialised on ACTIVATE_GRIPPER_SERVICE, never here: that moves the jaws
            self.gripper = Pge50Gripper.for_port(robot.gripper)
            self.gripper_state_pub = self.create_publisher(UInt8, GRIPPER_STATE_TOPIC, LATCHED)
            self.gripper.state_listener = lambda state: self.gripper_state_pub.publish(UInt8(data=int(state)))
        self.pick_place = PickPlaceExecutor(self.planner, self.backend, self.gripper, self.emergency_stop)

        self._lock = threading.Lock()
        self._running: PickPlaceRequest | None = None
        self._worker: threading.Thread | None = None
        self._last_result = "none yet"
        self._joint_state_wall: float | None = None
        self.create_subscription(PoseArray, REQUEST_TOPIC, self.on_request, RELIABLE)
        self.create_subscription(Header, HOME_TOPIC, self.on_home, RELIABLE)
        self.create_service(Trigger, STOP_SERVICE, self.on_stop)
        self.create_service(Trigger, ACTIVATE_GRIPPER_SERVICE, self.on_activate_gripper)
        # on the wall clock: diagnostics matter most when /clock or the joint states have stopped
        self.create_timer(diagnostics_period_s, self.publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"ready: back end {backend}, gripper {gripper}, requests on {REQUEST_TOPIC}")

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # --- callbacks --------------------------------------------------------------------------------
    def on_joint_state(self, msg: JointState) -> None:
        self._joint_state_wall = time.monotonic()
        self.backend.on_joint_state(msg.name, msg.position, Time.from_msg(msg.header.stamp).nanoseconds * 1e-9,
                                    msg.velocity)

    def on_request(self, msg: PoseArray) -> None:
        try:
            request = parse_request(msg, self.frames)
        except RequestError as exc:
            self.answer(msg.header.stamp, msg.header.frame_id, ExecutionResult(Outcome.REFUSED, f"refused: {exc}", 0))
            return
        with self._lock:
            if self._running is not None:
                stamp = self._running.stamp
                self.answer(request.stamp, request.frame_id, ExecutionResult(
                    Outcome.REFUSED, f"refused: busy with the request stamped {stamp.sec}.{stamp.nanosec:09d}", 0))
                return
            try:
                plan = self.planner.plan(request.grasp, request.place, self.backend.current_joints(), request.frame,
                                         self.T_base_camera)
            except (ValueError, ExecutionError) as exc:  # SafetyError / IkError, or no joint state yet
                self.answer(request.stamp, request.frame_id, ExecutionResult(Outcome.REFUSED, str(exc), 0))
                return
            self.emergency_stop.reset()
            self._running = request
            self._worker = threading.Thread(target=self._execute, args=(request, plan), daemon=True,
                                            name="pick_place")
            self._worker.start()
        self.get_logger().info(f"executing pick-and-place {request.grasp.tolist()} -> {request.place.tolist()} "
                               f"in {request.frame_id}: {plan.robot_time_s:.1f} s of arm motion")

    def _execute(self, request: PickPlaceRequest, plan) -> None:
        result = self.pick_place.execute(plan)
        with self._lock:
            self._running = None
        self.answer(request.stamp, request.frame_id, result)

    def on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            running = self._running
            if running is not None:
                self.emergency_stop.trigger(f"stop requested on {STOP_SERVICE}")
        sent = self.backend.stop()
        response.success = True
        response.message = ("stopping the pick-and-place in progress" if running is not None
                            else "no motion in progress; the arm was told to hold") + f" ({sent})"
        return response

    def on_activate_gripper(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not isinstance(self.gripper, Pge50Gripper):
            response.success, response.message = True, f"the {self.gripper_name} gripper needs no initialisation"
            return response
        with self._lock:
            if self._running is not None:
                response.success, response.message = False, "refused: a pick-and-place is running"
                return response
            # held, so that no request starts while the jaws move through their stroke
            try:
                state = self.gripper.activate()
            except GripperError as exc:
                response.success, response.message = False, f"PGE-50 activation failed: {exc}"
                return response
        response.success = True
        response.message = f"PGE-50 initialised: grip state {state.name}, opening {self.gripper.position()}/1000"
        self.get_logger().info(response.message)
        return response

    def stop_for_shutdown(self, why: str) -> None:
        """The stop before the context goes down (SIGINT / SIGTERM): flag, then the back end's stop."""
        self.emergency_stop.trigger(f"the driver is shutting down ({why})")
        try:
            sent = self.backend.stop()
        except Exception as exc:  # noqa: BLE001 - shutting down: report, never mask the exit
            self.get_logger().error(f"{why}: stopping the arm failed: {exc}")
            return
        self.get_logger().warning(f"{why}: {sent}")

    # --- going home: a known state to start from ----------------------------------------------------
    def on_home(self, msg: Header) -> None:
        """A home request: open the gripper (what it holds is let go where it is), then move the arm to
        robot.yaml's home joints, first straight up by at most ``approach_height_m`` (not above home's
        TCP) where that line passes the checks, so a low arm does not sweep over the towel. The motion
        passes the same safety checks as a pick-and-place before anything moves; answered on
        /ur5_driver/result with the request's stamp and frame_id ``home``, like a pick-and-place."""
        stamp = msg.stamp
        if stamp.sec == 0 and stamp.nanosec == 0:
            self.answer(stamp, HOME_FRAME, ExecutionResult(
                Outcome.REFUSED, "refused: header.stamp identifies the home request and its result; it must not be "
                                 "zero", 0))
            return
        with self._lock:
            if self._running is not None:
                busy = self._running.stamp
                self.answer(stamp, HOME_FRAME, ExecutionResult(
                    Outcome.REFUSED, f"refused: busy with the request stamped {busy.sec}.{busy.nanosec:09d}", 0))
                return
            try:
                path = self.home_path(np.asarray(self.backend.current_joints(), dtype=np.float64))
                self.backend.check_ready()   # the robot's program runs (or no protective stop)
                self.gripper.check_ready()   # an initialised PGE-50
            except (ValueError, ExecutionError, GripperError) as exc:  # SafetyError / IkError, no joint state, ...
                self.answer(stamp, HOME_FRAME, ExecutionResult(Outcome.REFUSED, f"refused: {exc}", 0))
                return
            self.emergency_stop.reset()
            home = self.planner.kinematics.fk(np.asarray(self.planner.config.motion.home_joints))[:3, 3]
            request = PickPlaceRequest(stamp, HOME_FRAME, "base_link", home, home)
            self._running = request
            self._worker = threading.Thread(target=self._execute_home, args=(request, path), daemon=True,
                                            name="home")
            self._worker.start()
        self.get_logger().info("going home: gripper open, then " + (
            f"{path.duration:.1f} s of arm motion" if path is not None else "no motion (the arm is home)"))

    def home_path(self, current: np.ndarray) -> JointPath | None:
        """The checked motion from ``current`` home (None: already home); SafetyError where none passes."""
        safety, moves, motion = self.planner.safety, self.planner.trajectories, self.planner.config.motion
        safety.check_joints(current, "current joints")
        home = np.asarray(motion.home_joints, dtype=np.float64)
        if np.abs(current - home).max() <= HOME_TOLERANCE_RAD:
            return None
        tcp = self.planner.kinematics.fk(current)[:3, 3]
        home_z = self.planner.kinematics.fk(home)[2, 3]
        up = tcp + [0.0, 0.0, max(0.0, min(motion.approach_height_m, home_z - tcp[2]))]
        if up[2] > tcp[2] + 1e-4:
            try:
                rise = moves.cartesian_line(current, up, "up")
                path = JointPath.chain([rise, moves.joint_move(rise.goal, home, "home")])
                safety.check_trajectory(path, "home")
                return path
            except ValueError:  # the line up fails a check (reach, box): the joint move alone
                pass
        path = moves.joint_move(current, home, "home")
        safety.check_trajectory(path, "home")
        return path

    def _execute_home(self, request: PickPlaceRequest, path: JointPath | None) -> None:
        try:
            if self.emergency_stop.is_set():
                raise EmergencyStopped(f"emergency stop before opening the gripper: {self.emergency_stop.reason}")
            self.gripper.open()
            if path is not None:
                self.backend.execute(path, self.emergency_stop)
            result = ExecutionResult(Outcome.DONE, "home: gripper open, arm at the home joints",
                                     1 + (path is not None))
        except EmergencyStopped as exc:
            self.backend.stop()
            result = ExecutionResult(Outcome.STOPPED, str(exc), 0)
        except ExecutionError as exc:
            self.backend.stop()
            result = ExecutionResult(Outcome.MOTION_FAULT, str(exc), 0)
        except GripperError as exc:
            self.backend.stop()
            result = ExecutionResult(Outcome.GRIPPER_FAULT, str(exc), 0)
        with self._lock:
            self._running = None
        self.answer(request.stamp, request.frame_id, result)

    # --- publishing -------------------------------------------------------------------------------
    def answer(self, stamp: TimeMsg, frame_id: str, result: ExecutionResult) -> None:
        self._last_result = f"{result.outcome.value}: {result.message}"
        line = f"request {stamp.sec}.{stamp.nanosec:09d}: {self._last_result}"
        if result.success:  # (rclpy refuses one call site logging at two severities)
            self.get_logger().info(line)
        else:
            self.get_logger().warning(line)
        try:
            self.result_pub.publish(result_message(stamp, frame_id, result))
        except RCLError:
            if rclpy.ok():
                raise  # otherwise the node is shutting down under a running motion

    def publish_diagnostics(self) -> None:
        with self._lock:
            running = self._running
        age = time.monotonic() - self._joint_state_wall if self._joint_state_wall is not None else math.inf
        if self.backend_name == "topic" and age > 1.0:
            level, message = DiagnosticStatus.WARN, f"no joint state for {age:.1f} s of wall time"
        elif self.emergency_stop.is_set():
            level, message = DiagnosticStatus.WARN, f"stopped: {self.emergency_stop.reason}"
        else:
            level, message = DiagnosticStatus.OK, "executing a pick-and-place" if running is not None else "idle"
        status = DiagnosticStatus(level=level, name="ur5_driver", message=message, hardware_id="ur5", values=[
            KeyValue(key="backend", value=self.backend_name), KeyValue(key="gripper", value=self.gripper_name),
            KeyValue(key="joint_state_age_s", value=f"{age:.3f}"),
            *([KeyValue(key="speed_scaling", value=f"{self.backend.speed_scaling:.3f}"),
               KeyValue(key="program_running", value=str(self.backend.program_running).lower())]
              if self.backend_name == "topic" else []),
            KeyValue(key="last_result", value=self._last_result)])
        self.diagnostics_pub.publish(DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()),
                                                     status=[status]))

    def destroy_node(self) -> None:
        with self._lock:
            running, worker = self._running, self._worker
        if running is not None:  # never leave the arm moving unattended
            self.emergency_stop.trigger("the driver is shutting down")
            try:
                self.backend.stop()
            except RCLError:
                pass  # the context was shut down from outside: the worker stops the arm on the flag
            worker.join(timeout=5.0)
        super().destroy_node()


def main(args=None):
    # rclpy's own SIGINT / SIGTERM handling shuts the context down first, after which the stop can
    # no longer be published. Here the handler only records the signal (it may interrupt a callback
    # that holds a lock); the loop below then stops the arm while the context is up, and shuts down.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals: list[str] = []
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda signum, frame: signals.append(signal.Signals(signum).name))
    node = Ur5Driver()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not signals and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)  # a signal is acted on within this
        if signals:
            node.stop_for_shutdown(f"{signals[0]} received")
    except ExternalShutdownException:
        pass
    finally:
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
