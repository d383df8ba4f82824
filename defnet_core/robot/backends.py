"""Motion back ends behind one interface: the joint trajectory controller topic, and ur_rtde servoJ.

Both are pure Python (no rclpy): the topic back end hands trajectories to a ``publish`` callback and
is fed joint states, so the ROS node only wires it to a publisher and a subscription; the RTDE back
end imports ur_rtde lazily (an optional dependency). Every wait is measured on an injected clock
(the node's clock, sim time included), and every wait has a timeout.
"""

from __future__ import annotations

import abc
import threading
import time
from collections.abc import Callable

import numpy as np

from defnet_core.robot.config import RtdeBackendConfig, TopicBackendConfig, UR_JOINT_NAMES
from defnet_core.robot.errors import EmergencyStopped, ExecutionError, ExecutionTimeout
from defnet_core.robot.safety import EmergencyStop
from defnet_core.robot.trajectory import JointTrajectory

#: publish(joint_names, times (N,), positions (N, 6), velocities (N, 6)): one
#: trajectory_msgs/JointTrajectory; N = 0 is the empty trajectory, which ros2_controllers' joint
#: trajectory controller takes (on its topic) as "stop and hold the current position".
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
    def stop(self) -> None:
        """Stop the arm now (safe to call at any time, from any thread)."""

    @abc.abstractmethod
    def current_joints(self) -> np.ndarray:
        """The measured joints (6, rad) in UR driver order."""


class TrajectoryTopicBackend(MotionBackend):
    """The ``/scaled_joint_trajectory_controller/joint_trajectory`` topic with ``/joint_states``.

    ``publish`` sends a trajectory (see :data:`PublishTrajectory`); ``on_joint_state`` is fed every
    joint state (any thread). A trajectory is complete when its duration has elapsed and every joint
    is within ``goal_tolerance_rad`` of the goal; joint states that stop arriving for
    ``joint_state_timeout_s`` mid-motion (or ``joint_state_wall_timeout_s`` on ``wall_clock``), or
    no completion by the timeout, stop the arm (an empty trajectory) and raise ExecutionTimeout.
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
        self._received_at: float | None = None
        self._received_wall: float | None = None
        self.last_stamp: float | None = None  # header stamp of the last joint state used (diagnostics)

    def on_joint_state(self, names, positions, stamp: float) -> None:
        """A sensor_msgs/JointState's names, positions and header stamp (s). Messages that lack one
        of the arm's joints (e.g. a gripper's own joint states) are ignored."""
        index = {name: i for i, name in enumerate(names)}
        if any(name not in index for name in UR_JOINT_NAMES) or len(positions) != len(names):
            return
        joints = np.array([positions[index[name]] for name in UR_JOINT_NAMES], dtype=np.float64)
        if not np.all(np.isfinite(joints)):
            return
        received_at, received_wall = self.clock(), self.wall_clock()
        with self._lock:
            self._joints, self._received_at, self.last_stamp = joints, received_at, float(stamp)
            self._received_wall = received_wall

    def _latest(self) -> tuple[np.ndarray | None, float | None, float | None]:
        with self._lock:
            return self._joints, self._received_at, self._received_wall

    def current_joints(self) -> np.ndarray:
        joints, _, _ = self._latest()
        if joints is None:
            raise ExecutionError("no joint state with all of the arm's joints has been received on /joint_states")
        return joints.copy()

    def stop(self) -> None:
        self.publish(UR_JOINT_NAMES, np.zeros(0), np.zeros((0, 6)), np.zeros((0, 6)))

    def execute(self, trajectory: JointTrajectory, emergency_stop: EmergencyStop,
                timeout_s: float | None = None) -> None:
        cfg = self.config
        timeout_s = trajectory.duration + cfg.goal_time_margin_s if timeout_s is None else timeout_s
        if emergency_stop.is_set():
            raise EmergencyStopped(f"emergency stop before the trajectory: {emergency_stop.reason}")
        started, wall_started = self.clock(), self.wall_clock()
        self.publish(UR_JOINT_NAMES, trajectory.times, trajectory.positions, trajectory.velocities)
        while True:
            if emergency_stop.is_set():
                self.stop()
                raise EmergencyStopped(f"emergency stop during the trajectory: {emergency_stop.reason}")
            now, wall_now = self.clock(), self.wall_clock()
            joints, received_at, received_wall = self._latest()
            fresh = received_at is not None and received_at >= started and received_wall >= wall_started
            if (fresh and now - started >= trajectory.duration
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
            if now - started > timeout_s:
                self.stop()
                error = np.abs(joints - trajectory.goal).max() if joints is not None else float("nan")
                raise ExecutionTimeout(f"goal not reached within {timeout_s:.2f} s (largest joint error "
                                       f"{error:.4f} rad, tolerance {cfg.goal_tolerance_rad}); stopped the arm")
            self.sleep(cfg.poll_period_s)


def _import_ur_rtde():
    try:
        import rtde_control
        import rtde_receive
    except ImportError as exc:
        raise ImportError("the RTDE back end needs ur_rtde (pip install ur_rtde), which is not installed") from exc
    return rtde_control.RTDEControlInterface, rtde_receive.RTDEReceiveInterface


class RtdeServoBackend(MotionBackend):
    """ur_rtde ``servoJ`` streaming (REFERENCE.md): the trajectory resampled at ``rate_hz`` (125 Hz
    on a CB3 UR5), each sample sent by servoJ(q, 0, 0, 1/rate, lookahead, gain) between initPeriod()
    and waitPeriod(), then servoStop(); completion when getActualQ() is within tolerance of the goal.

    ``control`` / ``receive`` are RTDEControlInterface / RTDEReceiveInterface objects; when omitted
    they are created for ``config.host`` from ur_rtde, imported only then.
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

    def current_joints(self) -> np.ndarray:
        return np.asarray(self.receive.getActualQ(), dtype=np.float64)

    def stop(self) -> None:
        self.control.servoStop()

    def execute(self, trajectory: JointTrajectory, emergency_stop: EmergencyStop,
                timeout_s: float | None = None) -> None:
        cfg = self.config
        timeout_s = trajectory.duration + cfg.goal_time_margin_s if timeout_s is None else timeout_s
        period = 1.0 / cfg.rate_hz
        count = int(np.ceil(trajectory.duration / period - 1e-9)) + 1
        stream = trajectory.positions_at(np.arange(count) * period)
        started = self.clock()
        for i, q in enumerate(stream):
            if emergency_stop.is_set():
                self.stop()
                raise EmergencyStopped(f"emergency stop at servo sample {i} of {count}: {emergency_stop.reason}")
            if self.clock() - started > timeout_s:
                self.stop()
                raise ExecutionTimeout(f"servo stream overran its {timeout_s:.2f} s timeout at sample {i} of {count}")
            cycle = self.control.initPeriod()
            if self.control.servoJ(q.tolist(), 0.0, 0.0, period, cfg.lookahead_time_s, cfg.gain) is False:
                self.stop()
                raise ExecutionError(f"servoJ refused sample {i} of {count} (is the robot in remote control?)")
            self.control.waitPeriod(cycle)
        self.stop()
        while True:
            error = float(np.abs(self.current_joints() - trajectory.goal).max())
            if error <= cfg.goal_tolerance_rad:
                return
            if emergency_stop.is_set():
                self.stop()
                raise EmergencyStopped(f"emergency stop while settling: {emergency_stop.reason}")
            if self.clock() - started > timeout_s:
                raise ExecutionTimeout(f"goal not reached within {timeout_s:.2f} s (largest joint error "
                                       f"{error:.4f} rad, tolerance {cfg.goal_tolerance_rad})")
            self.sleep(period)
