"""Motion back ends behind one interface: the joint trajectory controller topic, and ur_rtde servoJ.

Both are pure Python (no rclpy): the topic back end hands trajectories to a ``publish`` callback and
is fed joint states, so the ROS node only wires it to a publisher and a subscription; the RTDE back
end imports ur_rtde lazily (an optional dependency). Every wait is measured on an injected clock
(the node's clock, sim time included), and every wait has a timeout.
"""

from __future__ import annotations

import abc
import math
import threading
import time
from collections.abc import Callable

import numpy as np

from defnet_core.robot.config import RtdeBackendConfig, TopicBackendConfig, UR_JOINT_NAMES
from defnet_core.robot.errors import EmergencyStopped, ExecutionError, ExecutionTimeout
from defnet_core.robot.safety import EmergencyStop
from defnet_core.robot.trajectory import JointTrajectory

#: publish(joint_names, times (N,), positions (N, 6), velocities (N, 6)): one
#: trajectory_msgs/JointTrajectory with N >= 1 points. ros2_controllers' joint trajectory controller
#: refuses an empty one ("Empty trajectory received.") and keeps executing; a stop is therefore the
#: one-point hold of :meth:`TrajectoryTopicBackend.hold`, which replaces the running trajectory.
PublishTrajectory = Callable[[tuple, np.ndarray, np.ndarray, np.ndarray], None]


class MotionBackend(abc.ABC):
    """Executes sampled joint trajectories on an arm."""

    @abc.abstractmethod
    def execute(self, trajectory: JointTrajectory, emergency_stop: EmergencyStop,
                timeout_s: float | None = None) -> None:
        """Run ``trajectory`` to its end and return once the arm is at its goal. Raises
        EmergencyStopped / ExecutionTimeout / ExecutionError after stopping the arm. ``timeout_s``
        defaults to the trajectory's duration plus the configured margin."""

    @abc.abstractmethod
    def stop(self) -> str:
        """Stop the arm now (safe to call at any time, from any thread); says what was sent."""

    @abc.abstractmethod
    def current_joints(self) -> np.ndarray:
        """The measured joints (6, rad) in UR driver order."""

    def check_ready(self) -> None:
        """Raise ExecutionError with the reason when the arm cannot take a motion now."""


class TrajectoryTopicBackend(MotionBackend):
    """The ``/scaled_joint_trajectory_controller/joint_trajectory`` topic with ``/joint_states``.

    ``publish`` sends a trajectory (see :data:`PublishTrajectory`); ``on_joint_state`` is fed every
    joint state, ``on_speed_scaling`` / ``on_program_running`` ur_robot_driver's speed scaling and
    External Control program state (any thread). A trajectory is complete when its duration of
    trajectory time has elapsed and every joint is within ``goal_tolerance_rad`` of the goal;
    trajectory time advances at the reported speed scaling, as the scaled controller's does, so a
    slower pendant slider stretches every deadline alike. Joint states that stop arriving for
    ``joint_state_timeout_s`` mid-motion (or ``joint_state_wall_timeout_s`` on ``wall_clock``), the
    program stopping, or no completion by the timeout, stop the arm (:meth:`stop`) and raise.
    ``clock`` gives seconds (the node's clock); ``sleep`` waits between polls.
    """

    def __init__(self, publish: PublishTrajectory, config: TopicBackendConfig = TopicBackendConfig(),
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 wall_clock: Callable[[], float] = time.monotonic):
        self.publish = publish
        self.config = config
        self.clock = clock
        self.sleep = sleep
        self.wall_clock = wall_clock
        self._lock = threading.Lock()
        self._joints: np.ndarray | None = None
        self._velocities: np.ndarray | None = None
        self._received_at: float | None = None
        self._received_wall: float | None = None
        self._active_peak_velocity: np.ndarray | None = None  # the running trajectory's, when unmeasured
        self.speed_scaling = 1.0                # until ur_robot_driver reports one
        self.program_running: bool | None = None  # None: not reported yet
        self.last_stamp: float | None = None  # header stamp of the last joint state used (diagnostics)

    def on_joint_state(self, names, positions, stamp: float, velocities=()) -> None:
        """A sensor_msgs/JointState's names, positions, header stamp (s) and velocities (may be
        empty). Messages that lack one of the arm's joints (e.g. a gripper's own joint states) are
        ignored."""
        index = {name: i for i, name in enumerate(names)}
        if any(name not in index for name in UR_JOINT_NAMES) or len(positions) != len(names):
            return
        joints = np.array([positions[index[name]] for name in UR_JOINT_NAMES], dtype=np.float64)
        if not np.all(np.isfinite(joints)):
            return
        rates = None
        if velocities is not None and len(velocities) == len(names):
            rates = np.array([velocities[index[name]] for name in UR_JOINT_NAMES], dtype=np.float64)
            rates = rates if np.all(np.isfinite(rates)) else None
        received_at, received_wall = self.clock(), self.wall_clock()
        with self._lock:
            self._joints, self._velocities, self._received_at, self.last_stamp = joints, rates, received_at, float(stamp)
            self._received_wall = received_wall

    def on_speed_scaling(self, value: float) -> None:
        """``/speed_scaling_state_broadcaster/speed_scaling``: the slider times any safety scaling, in
        percent (ur_controllers' SpeedScalingStateBroadcaster publishes the factor times 100)."""
        value = float(value) / 100.0
        if math.isfinite(value):
            self.speed_scaling = min(max(value, 0.0), 1.0)

    def on_program_running(self, running: bool) -> None:
        """``/io_and_status_controller/robot_program_running``: false = no motion is executed."""
        self.program_running = bool(running)

    def _latest(self) -> tuple[np.ndarray | None, float | None, float | None]:
        with self._lock:
            return self._joints, self._received_at, self._received_wall

    def current_joints(self) -> np.ndarray:
        joints, _, _ = self._latest()
        if joints is None:
            raise ExecutionError("no joint state with all of the arm's joints has been received on /joint_states")
        return joints.copy()

    def check_ready(self) -> None:
        self.current_joints()
        if self.config.require_program_running and self.program_running is not True:
            raise ExecutionError("the robot's External Control program is not running (robot_program_running "
                                 + ("false" if self.program_running is False else "not reported yet")
                                 + "): start it on the pendant; nothing was sent")

    def hold(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The stop: (times (1,), positions (1, 6), velocities (1, 6)), the measured joints at zero
        velocity, reached in T = max(stop_time_min_s, 4 |v| / stop_deceleration_rad_s2) for the
        fastest joint's speed |v| (measured, else the running trajectory's peak). The controller's
        cubic from (q, v) to (q, 0) decelerates at most 4 |v| / T and runs on by 4/27 |v| T before
        settling back at q. None before any joint state."""
        with self._lock:
            joints, rates, peak = self._joints, self._velocities, self._active_peak_velocity
        if joints is None:
            return None
        speed = float(np.abs(rates).max()) if rates is not None else (float(peak.max()) if peak is not None else 0.0)
        duration = max(self.config.stop_time_min_s, 4.0 * speed / self.config.stop_deceleration_rad_s2)
        return np.array([duration]), joints[None, :].copy(), np.zeros((1, 6))

    def stop(self) -> str:
        hold = self.hold()
        if hold is None:
            return "no joint state to hold the arm at: nothing sent"
        self.publish(UR_JOINT_NAMES, *hold)
        return f"hold at the measured joints in {hold[0][0]:.2f} s sent"

    def execute(self, trajectory: JointTrajectory, emergency_stop: EmergencyStop,
                timeout_s: float | None = None) -> None:
        cfg = self.config
        timeout_s = trajectory.duration + cfg.goal_time_margin_s if timeout_s is None else timeout_s
        if emergency_stop.is_set():
            raise EmergencyStopped(f"emergency stop before the trajectory: {emergency_stop.reason}")
        self.check_ready()  # a joint state to hold at, and a program that executes
        started, wall_started = self.clock(), self.wall_clock()
        with self._lock:
            self._active_peak_velocity = np.abs(trajectory.velocities).max(axis=0)
        try:
            self.publish(UR_JOINT_NAMES, trajectory.times, trajectory.positions, trajectory.velocities)
            self._follow(trajectory, emergency_stop, timeout_s, started, wall_started)
        finally:
            with self._lock:
                self._active_peak_velocity = None

    def _follow(self, trajectory, emergency_stop, timeout_s, started, wall_started) -> None:
        cfg = self.config
        progress, last_now = 0.0, started  # trajectory time: the clock at the speed scaling
        while True:
            if emergency_stop.is_set():
                self.stop()
                raise EmergencyStopped(f"emergency stop during the trajectory: {emergency_stop.reason}")
            now, wall_now = self.clock(), self.wall_clock()
            progress += max(now - last_now, 0.0) * max(self.speed_scaling, cfg.min_speed_scaling)
            last_now = now
            if cfg.require_program_running and self.program_running is False:
                self.stop()
                raise ExecutionError(f"the robot's External Control program stopped running {now - started:.2f} s "
                                     f"into a {trajectory.duration:.2f} s trajectory; stopped the arm")
            joints, received_at, received_wall = self._latest()
            fresh = received_at is not None and received_at >= started and received_wall >= wall_started
            if (fresh and progress >= trajectory.duration
                    and np.abs(joints - trajectory.goal).max() <= cfg.goal_tolerance_rad):
                return
            last_heard, last_heard_wall = (received_at, received_wall) if fresh else (started, wall_started)
            if now - last_heard > cfg.joint_state_timeout_s:
                self.stop()
                raise ExecutionTimeout(f"no joint state for {now - last_heard:.2f} s (limit "
                                       f"{cfg.joint_state_timeout_s} s) {now - started:.2f} s into a "
                                       f"{trajectory.duration:.2f} s trajectory; stopped the arm")
            if wall_now - last_heard_wall > cfg.joint_state_wall_timeout_s:
                self.stop()
                raise ExecutionTimeout(f"no joint state for {wall_now - last_heard_wall:.1f} s of wall time (limit "
                                       f"{cfg.joint_state_wall_timeout_s} s) while the clock read {now:.2f} s; "
                                       f"has the simulator stopped? stopped the arm")
            if progress > timeout_s:
                self.stop()
                error = np.abs(joints - trajectory.goal).max() if joints is not None else float("nan")
                raise ExecutionTimeout(f"goal not reached within {timeout_s:.2f} s of trajectory time "
                                       f"({now - started:.2f} s on the clock, speed scaling {self.speed_scaling:.2f}; "
                                       f"largest joint error {error:.4f} rad, tolerance {cfg.goal_tolerance_rad}); "
                                       f"stopped the arm")
            self.sleep(cfg.poll_period_s)


def _import_ur_rtde():
    try:
        import rtde_control
        import rtde_receive
    except ImportError as exc:
        raise ImportError("the RTDE back end needs ur_rtde (pip install ur_rtde), which is not installed") from exc
    return rtde_control.RTDEControlInterface, rtde_receive.RTDEReceiveInterface


class RtdeServoBackend(MotionBackend):
    """ur_rtde ``servoJ`` streaming: the trajectory resampled at ``rate_hz`` (125 Hz on a CB3 UR5),
    each sample sent by servoJ(q, 0, 0, 1/rate, lookahead, gain) between initPeriod() and
    waitPeriod(), then servoStop(a); completion when getActualQ() is within tolerance of the goal.
    A protective or emergency stop the robot reports (RTDEReceiveInterface's isProtectiveStopped /
    isEmergencyStopped) refuses a motion, or ends one with ExecutionError.

    ``control`` / ``receive`` are RTDEControlInterface / RTDEReceiveInterface objects; when omitted
    they are created for ``config.host`` from ur_rtde, imported only then. Calls on ``control`` are
    serialised: a stop from another thread goes out between two servo samples.
    """

    def __init__(self, config: RtdeBackendConfig = RtdeBackendConfig(), control=None, receive=None,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        if control is None or receive is None:
            control_cls, receive_cls = _import_ur_rtde()
            control = control if control is not None else control_cls(config.host)
            receive = receive if receive is not None else receive_cls(config.host)
        self.config = config
        self.control = control
        self.receive = receive
        self.clock = clock
        self.sleep = sleep
        self._control_lock = threading.Lock()

    def current_joints(self) -> np.ndarray:
        return np.asarray(self.receive.getActualQ(), dtype=np.float64)

    def robot_stop_reason(self) -> str | None:
        """What the robot's own safety system reports, or None when it allows motion."""
        for query, what in (("isEmergencyStopped", "an emergency stop"), ("isProtectiveStopped", "a protective stop")):
            reported = getattr(self.receive, query, None)
            if reported is not None and reported():
                return f"the robot is in {what} ({query}); clear it on the pendant"
        return None

    def check_ready(self) -> None:
        reason = self.robot_stop_reason()
        if reason is not None:
            raise ExecutionError(f"{reason}; nothing was sent")

    def stop(self) -> str:
        with self._control_lock:
            self.control.servoStop(self.config.stop_deceleration_rad_s2)
        return f"servoStop at {self.config.stop_deceleration_rad_s2} rad/s^2 sent"

    def execute(self, trajectory: JointTrajectory, emergency_stop: EmergencyStop,
                timeout_s: float | None = None) -> None:
        cfg = self.config
        timeout_s = trajectory.duration + cfg.goal_time_margin_s if timeout_s is None else timeout_s
        period = 1.0 / cfg.rate_hz
        count = int(np.ceil(trajectory.duration / period - 1e-9)) + 1
        stream = trajectory.positions_at(np.arange(count) * period)
        self.check_ready()
        started = self.clock()
        for i, q in enumerate(stream):
            if emergency_stop.is_set():
                self.stop()
                raise EmergencyStopped(f"emergency stop at servo sample {i} of {count}: {emergency_stop.reason}")
            if (reason := self.robot_stop_reason()) is not None:
                self.stop()
                raise ExecutionError(f"{reason}, at servo sample {i} of {count}; servo stream stopped")
            if self.clock() - started > timeout_s:
                self.stop()
                raise ExecutionTimeout(f"servo stream overran its {timeout_s:.2f} s timeout at sample {i} of {count}")
            with self._control_lock:
                cycle = self.control.initPeriod()
                accepted = self.control.servoJ(q.tolist(), 0.0, 0.0, period, cfg.lookahead_time_s, cfg.gain)
                if accepted is not False:
                    self.control.waitPeriod(cycle)
            if accepted is False:
                self.stop()
                raise ExecutionError(f"servoJ refused sample {i} of {count} (is the robot in remote control?)")
        self.stop()
        while True:
            error = float(np.abs(self.current_joints() - trajectory.goal).max())
            if error <= cfg.goal_tolerance_rad:
                return
            if emergency_stop.is_set():
                self.stop()
                raise EmergencyStopped(f"emergency stop while settling: {emergency_stop.reason}")
            if (reason := self.robot_stop_reason()) is not None:
                raise ExecutionError(f"{reason}, while settling {error:.4f} rad from the goal")
            if self.clock() - started > timeout_s:
                raise ExecutionTimeout(f"goal not reached within {timeout_s:.2f} s (largest joint error "
                                       f"{error:.4f} rad, tolerance {cfg.goal_tolerance_rad})")
            self.sleep(period)
