"""The UR5 and the PGE-50 in the simulated loop: joint trajectories executed in simulated time.

What the real cell's drivers do, played on :class:`~sim_bridge.cloth.ClothSim`: a
joint trajectory (what ur_robot_driver's ``scaled_joint_trajectory_controller`` accepts) is followed
at the physics timestep, and at every step the simulated gripper (a mocap body) is put at the TCP
that the UR5's forward kinematics gives for the interpolated joints. The cloth moves only because
that gripper, carried by the arm, closed on it: nothing here takes a pick point.

Trajectory semantics follow ros2_controllers' joint trajectory controller: a new trajectory replaces
the one running; when its first point is later than its start the arm moves there from its current
position and velocity (so a one-point trajectory at the current joints with zero velocity is the
stop: the arm decelerates along that spline and holds); positions between points are cubic Hermite
splines when velocities are given (linear otherwise); at the end the arm holds the last point. An
empty trajectory is refused ("Empty trajectory received.") and the running one goes on, as is one
stamped to start in the past that has already ended. As ur_robot_driver's scaled controller, the
trajectory's time runs at ``speed_scaling`` (the pendant slider); while ``program_running`` is false
(the External Control program stopped) the arm stands still and the trajectory does not advance.

Speed (the simulator's main cost): the gripper has no geometry, so while
the cloth is quiet (ClothSim's own "settled": every vertex slower than ``quiet_speed_m_s`` for
``quiet_duration_s``) and the gripper neither moves a held vertex nor has just closed or opened, a
physics step would change nothing; the loop's clock then advances without one
(ClothSim.pick_and_place skips the empty moves the same way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicHermiteSpline, make_interp_spline

from defnet_core.config import require
from defnet_core.robot import GripState, Ur5Kinematics, UR_JOINT_NAMES
from sim_bridge.cloth import ClothSim


class TrajectoryRejected(ValueError):
    """A joint trajectory the controller does not accept (what a real controller would reject)."""


@dataclass(frozen=True)
class RobotLoopConfig:
    # The PGE-50-26 closes its 26 mm stroke in about 0.7 s at full speed (DH-Robotics datasheet);
    # the towel's corner is grasped when the jaws meet. Command -> settled state takes this long.
    gripper_motion_s: float = 0.5

    def __post_init__(self):
        require(isinstance(self.gripper_motion_s, (int, float)) and math.isfinite(self.gripper_motion_s)
                and 0.0 <= self.gripper_motion_s <= 5.0,
                f"gripper_motion_s must be a number in [0, 5] s, got {self.gripper_motion_s!r}")


class _Spline:
    """A validated trajectory as position / velocity functions of the time since its start."""

    def __init__(self, times: np.ndarray, positions: np.ndarray, velocities: np.ndarray | None):
        if len(times) == 1:  # a single point reached at t = 0: hold it
            times = np.array([times[0], times[0] + 1e-9])
            positions = np.repeat(positions, 2, axis=0)
            velocities = None if velocities is None else np.zeros_like(positions)
        self.duration = float(times[-1])
        self.goal = positions[-1].copy()
        self._curve = (CubicHermiteSpline(times, positions, velocities, axis=0) if velocities is not None
                       else make_interp_spline(times, positions, k=1, axis=0))
        self._rate = self._curve.derivative()

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if t >= self.duration:
            return self.goal.copy(), np.zeros(6)
        t = max(t, 0.0)
        return self._curve(t), self._rate(t)


class RobotInTheLoop:
    """The arm and gripper on a :class:`ClothSim`, advanced one physics timestep at a time.

    ``time`` is the loop's clock (simulated seconds, what the node publishes on ``/clock``);
    ``joints`` / ``joint_velocities`` are the arm's state in :data:`UR_JOINT_NAMES` order, starting at
    ``home_joints``. Commands (:meth:`follow`, :meth:`stop`, :meth:`command_gripper`) take effect at
    the next :meth:`tick`.
    """

    def __init__(self, sim: ClothSim, kinematics: Ur5Kinematics, home_joints,
                 config: RobotLoopConfig = RobotLoopConfig()):
        self.sim = sim
        self.kinematics = kinematics
        self.config = config
        self.time = sim.sim_time
        self.joints = kinematics.as_joints(home_joints, "home_joints").copy()
        self.joint_velocities = np.zeros(6)
        self.speed_scaling = 1.0
        self.program_running = True
        self._spline: _Spline | None = None
        self._elapsed = 0.0   # trajectory time since its start (negative before a stamped start)
        self.cloth_reset()

    # --- state ------------------------------------------------------------------------------------
    @property
    def tcp_position(self) -> np.ndarray:
        """The TCP (fingertip centre) in base_link, from the joints by forward kinematics."""
        return self.kinematics.fk(self.joints)[:3, 3]

    @property
    def executing(self) -> bool:
        """A trajectory is running (its end has not been reached)."""
        return self._spline is not None

    @property
    def gripper_moving(self) -> bool:
        return self._gripper_done_at is not None

    @property
    def cloth_quiet(self) -> bool:
        cfg = self.sim.config.gripper
        return self._quiet_steps >= max(1, round(cfg.quiet_duration_s / self.sim.timestep))

    @property
    def busy(self) -> bool:
        """Something moves: the arm, the gripper, or the cloth (not yet settled)."""
        return (self.executing and self.program_running) or self.gripper_moving or not self.cloth_quiet

    # --- commands ---------------------------------------------------------------------------------
    def follow(self, times, positions, velocities=None, joint_names=UR_JOINT_NAMES,
               start_time: float | None = None) -> None:
        """Start a trajectory (trajectory_msgs/JointTrajectory's content): ``times`` (N,) s from
        ``start_time`` (the loop's clock; None = now), ``positions`` (N, J) and optional
        ``velocities`` (N, J) for ``joint_names``, which must be the arm's six joints in any order.
        Raises TrajectoryRejected (N = 0 among the reasons); the arm then keeps doing what it did."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        if len(times) == 0:
            raise TrajectoryRejected("Empty trajectory received.")
        names = list(joint_names)
        if sorted(names) != sorted(UR_JOINT_NAMES):
            raise TrajectoryRejected(f"joint_names must be the UR5's {list(UR_JOINT_NAMES)} (any order), got {names}")
        order = [names.index(name) for name in UR_JOINT_NAMES]
        positions = self._matrix(positions, len(times), len(names), "positions")[:, order]
        has_velocities = velocities is not None and np.size(velocities) > 0
        velocities = (self._matrix(velocities, len(times), len(names), "velocities")[:, order] if has_velocities
                      else None)
        if not np.all(np.isfinite(times)) or times[0] < 0 or np.any(np.diff(times) <= 0):
            raise TrajectoryRejected(f"time_from_start must be finite, >= 0 and strictly increasing, "
                                     f"got {times[:4].tolist()}...")
        if start_time is not None and not math.isfinite(start_time):
            raise TrajectoryRejected(f"start_time must be finite, got {start_time!r}")
        if start_time is not None and start_time + times[-1] < self.time:
            raise TrajectoryRejected(f"Received trajectory with non-zero start time ({start_time:.3f}) that ends in "
                                     f"the past ({start_time + times[-1]:.3f})")
        if times[0] > 0:  # the controller moves from the current state to the first point
            times = np.concatenate([[0.0], times])
            positions = np.vstack([self.joints, positions])
            if velocities is not None:
                velocities = np.vstack([self.joint_velocities, velocities])
        self._spline = _Spline(times, positions, velocities)
        self._elapsed = 0.0 if start_time is None else self.time - float(start_time)

    @staticmethod
    def _matrix(values, rows: int, columns: int, name: str) -> np.ndarray:
        array = np.asarray(values, dtype=np.float64)
        if array.size != rows * columns:
            raise TrajectoryRejected(f"{name} must hold {rows} points of {columns} joints, got {array.size} numbers")
        array = array.reshape(rows, columns)
        if not np.all(np.isfinite(array)):
            raise TrajectoryRejected(f"{name} must be finite, got {array[~np.isfinite(array)][:3].tolist()}")
        return array

    def stop(self) -> None:
        """Halt at once where the arm is (a reset, a simulation fault; not a controller command)."""
        self._spline = None
        self.joint_velocities = np.zeros(6)

    def set_speed_scaling(self, scaling: float) -> None:
        """The pendant's speed slider (0-1): the running trajectory's time advances at this rate."""
        scaling = float(scaling)
        if not (math.isfinite(scaling) and 0.0 <= scaling <= 1.0):
            raise ValueError(f"speed scaling must be in [0, 1], got {scaling!r}")
        self.speed_scaling = scaling

    def command_gripper(self, close: bool) -> None:
        """Start closing (True) or opening the gripper; it settles ``gripper_motion_s`` later."""
        self.gripper_closed = bool(close)
        self.gripper_state = GripState.MOVING
        self._gripper_done_at = self.time + self.config.gripper_motion_s

    # --- time -------------------------------------------------------------------------------------
    def tick(self, n_steps: int = 1) -> None:
        """Advance ``n_steps`` physics timesteps: arm along its trajectory, gripper to the TCP, cloth."""
        for _ in range(n_steps):
            self._tick_once()

    def _tick_once(self) -> None:
        dt = self.sim.timestep
        self.time += dt
        arm_moved = False
        if self._spline is not None and not self.program_running:
            self.joint_velocities = np.zeros(6)   # the robot executes nothing; the trajectory waits
        elif self._spline is not None:
            # before a stamped start the wait runs on the clock; the trajectory itself at the scaling
            self._elapsed += dt * (self.speed_scaling if self._elapsed >= 0.0 else 1.0)
            previous = self.joints
            self.joints, rate = self._spline.at(self._elapsed)
            self.joint_velocities = rate * self.speed_scaling
            arm_moved = not np.array_equal(previous, self.joints)
            if self._elapsed >= self._spline.duration:
                self.stop()
        if arm_moved:
            self.sim.set_gripper_pose(self.tcp_position)
        if self._gripper_done_at is not None and self.time >= self._gripper_done_at - 1e-9:
            self._finish_gripper()
        # a held vertex follows the moving gripper only through the physics
        if (arm_moved and self.sim.grasped_vertex is not None) or not self.cloth_quiet:
            self.sim.step(1)
            particles = self.sim.particles()
            speed = np.linalg.norm(particles - self._previous_particles, axis=1).max() / dt
            self._previous_particles = particles
            quiet = speed < self.sim.config.gripper.quiet_speed_m_s
            self._quiet_steps = self._quiet_steps + 1 if quiet else 0

    def _finish_gripper(self) -> None:
        self._gripper_done_at = None
        if self.gripper_closed:
            # jaws shut: a vertex within the grasp radius of the fingertip is held (ClothSim)
            grasped = self.sim.close_gripper()
            self.gripper_state = GripState.CAUGHT_OBJECT if grasped is not None else GripState.ARRIVED
        else:
            self.sim.open_gripper()
            self.gripper_state = GripState.ARRIVED
        self._quiet_steps = 0   # a grasped vertex is pulled to the fingertip; a released one falls

    def cloth_reset(self) -> None:
        """Take the towel as it is now (after ClothSim.reset), gripper open; the arm stays where it is."""
        self.sim.open_gripper()
        self.gripper_closed = False
        self.gripper_state = GripState.ARRIVED   # open, at rest
        self._gripper_done_at: float | None = None
        self._previous_particles = self.sim.particles()
        self._quiet_steps = 0                    # stepped until ClothSim's "settled" holds
        self.sim.set_gripper_pose(self.tcp_position)

    # --- blocking helpers (scripts and tests without ROS) ----------------------------------------
    def run_until_idle(self, max_seconds: float = 120.0) -> None:
        """Tick until the arm and gripper are still and the cloth is quiet; at most ``max_seconds``."""
        deadline = self.time + max_seconds
        while self.busy:
            if self.time > deadline:
                raise TimeoutError(f"the cell did not come to rest within {max_seconds} simulated s")
            self._tick_once()

    def execute(self, times, positions, velocities=None) -> None:
        """Follow a trajectory (UR_JOINT_NAMES order) to its end and until the cloth is quiet."""
        self.follow(times, positions, velocities)
        self.run_until_idle()

    def gripper(self, close: bool) -> GripState:
        """Close (grasp) or open (release) and wait until it has settled; returns its state."""
        self.command_gripper(close)
        self.run_until_idle()
        return self.gripper_state
