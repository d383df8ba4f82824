"""Sampled joint trajectories: ruckig jerk-limited joint moves and Cartesian paths (lines, the fold arc).

Free ruckig has no intermediate waypoints, so every move is a rest-to-rest
state-to-state segment and the segments are chained. A Cartesian path (a polyline: a line, or the
fold arc sampled) is a 1-D ruckig profile of its length with IK per sample (0.04 ms
per sample); its joint velocities are the TCP's velocity mapped through the inverse frame
Jacobian, so positions and velocities agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import ruckig

from defnet_core.robot.config import JointLimitsConfig, MotionConfig, UR_JOINT_NAMES
from defnet_core.robot.errors import IkError
from defnet_core.robot.kinematics import Ur5Kinematics

# Consecutive segments must meet within this (rad); it is far below any joint's resolution.
_JOIN_TOLERANCE_RAD = 1e-6


def fold_arc(start, end, height: float, samples: int = 64) -> np.ndarray:
    """(samples, 3) points of the held point's path from ``start`` to ``end``: half an ellipse in the
    vertical plane through them, centred between them, ``height`` over their chord.

    A fold turns the flap over the fold line (the perpendicular bisector of pick -> place). While the
    held point is no further from the fold line's middle than half the pick-place distance, the flap
    hangs slack and no cloth is peeled off the lower layer; a straight lift / carry / lower does peel
    (its corners lie up to 41 % further out: it drags the towel, leaves a standing loop at the crease
    and the flap short of the place point). So callers cap ``height`` at half the distance. The
    simulated primitive (sim_bridge.cloth) and the robot's carry (robot.pick_place) both follow it.
    """
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    angle = np.linspace(0.0, np.pi, samples)
    along = (1.0 - np.cos(angle)) / 2          # 0 at start, 1 at end
    points = start + along[:, None] * (end - start)
    points[:, 2] += height * np.sin(angle)
    return points


@dataclass(frozen=True)
class JointTrajectory:
    """Samples of a joint trajectory: ``times`` (N,) s from its start, ``positions`` and
    ``velocities`` (N, 6) in :data:`UR_JOINT_NAMES` order. ``segments`` names its parts as
    (name, start time, end time). What trajectory_msgs/JointTrajectory carries, without ROS."""

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    segments: tuple[tuple[str, float, float], ...] = ()
    joint_names: tuple[str, ...] = field(default=UR_JOINT_NAMES)

    def __post_init__(self):
        times = np.asarray(self.times, dtype=np.float64)
        positions = np.asarray(self.positions, dtype=np.float64)
        velocities = np.asarray(self.velocities, dtype=np.float64)
        n = len(times)
        if times.ndim != 1 or n < 1:
            raise ValueError(f"times must be a non-empty 1-D array, got shape {times.shape}")
        if positions.shape != (n, 6) or velocities.shape != (n, 6):
            raise ValueError(f"positions and velocities must be ({n}, 6), got {positions.shape} and {velocities.shape}")
        if times[0] != 0.0 or np.any(np.diff(times) <= 0):
            raise ValueError(f"times must start at 0 and increase strictly, got {times[:3]}...")
        for name, value in (("times", times), ("positions", positions), ("velocities", velocities)):
            if not np.all(np.isfinite(value)):
                bad = int(np.argwhere(~np.isfinite(value))[0][0])
                raise ValueError(f"{name} must be finite, got {value[bad]!r} at sample {bad}")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "velocities", velocities)

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def start(self) -> np.ndarray:
        return self.positions[0]

    @property
    def goal(self) -> np.ndarray:
        return self.positions[-1]

    def positions_at(self, times) -> np.ndarray:
        """Positions linearly interpolated at ``times`` (clamped to [0, duration]), shape (len, 6)."""
        times = np.clip(np.asarray(times, dtype=np.float64), 0.0, self.duration)
        return np.stack([np.interp(times, self.times, self.positions[:, j]) for j in range(6)], axis=-1)

    @classmethod
    def chain(cls, parts: list["JointTrajectory"]) -> "JointTrajectory":
        """One trajectory of ``parts`` played one after the other; each must start where the last ended."""
        if not parts:
            raise ValueError("chain needs at least one trajectory")
        times, positions, velocities, segments = [parts[0].times], [parts[0].positions], [parts[0].velocities], list(parts[0].segments)
        offset = parts[0].duration
        for part in parts[1:]:
            gap = np.abs(part.start - positions[-1][-1]).max()
            if gap > _JOIN_TOLERANCE_RAD:
                raise ValueError(f"segment {part.segments[0][0] if part.segments else 'unnamed'!r} starts {gap:.3g} rad away from where the last ended")
            times.append(part.times[1:] + offset)
            positions.append(part.positions[1:])
            velocities.append(part.velocities[1:])
            segments.extend((name, t0 + offset, t1 + offset) for name, t0, t1 in part.segments)
            offset += part.duration
        return cls(np.concatenate(times), np.concatenate(positions), np.concatenate(velocities), tuple(segments))


def _sample_times(duration: float, rate_hz: float) -> np.ndarray:
    """0, 1/rate, 2/rate, ... and the end time itself (not repeated when it falls on a sample)."""
    times = np.arange(0.0, duration, 1.0 / rate_hz) if duration > 0 else np.zeros(1)
    if duration - times[-1] > 1e-9:
        times = np.append(times, duration)
    return times


class TrajectoryPlanner:
    """Rest-to-rest joint and Cartesian segments sampled at ``motion.sample_rate_hz``."""

    def __init__(self, kinematics: Ur5Kinematics, limits: JointLimitsConfig = JointLimitsConfig(),
                 motion: MotionConfig = MotionConfig()):
        self.kinematics = kinematics
        self.limits = limits
        self.motion = motion
        self._joint_otg = ruckig.Ruckig(6)
        self._path_otg = ruckig.Ruckig(1)

    def joint_move(self, q_start, q_goal, name: str = "joint move") -> JointTrajectory:
        """A time-synchronised jerk-limited move from rest at ``q_start`` to rest at ``q_goal``,
        at ``transit_velocity_fraction`` of the velocity limit and the full acceleration / jerk limits."""
        q_start = self.kinematics.as_joints(q_start, "q_start")
        q_goal = self.kinematics.as_joints(q_goal, "q_goal")
        inp = ruckig.InputParameter(6)
        inp.current_position = q_start.tolist()
        inp.target_position = q_goal.tolist()
        inp.max_velocity = (np.asarray(self.limits.velocity_max) * self.motion.transit_velocity_fraction).tolist()
        inp.max_acceleration = list(self.limits.acceleration_max)
        inp.max_jerk = list(self.limits.jerk_max)
        profile = ruckig.Trajectory(6)
        result = self._joint_otg.calculate(inp, profile)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise ValueError(f"ruckig could not plan {name} from {q_start.tolist()} to {q_goal.tolist()}: {result}")
        times = _sample_times(profile.duration, self.motion.sample_rate_hz)
        positions, velocities = [], []
        for t in times:
            p, v, _ = profile.at_time(float(t))
            positions.append(p)
            velocities.append(v)
        return JointTrajectory(times, positions, velocities, ((name, 0.0, float(times[-1])),))

    def cartesian_line(self, q_start, goal_position, name: str = "line") -> JointTrajectory:
        """The TCP from its pose at ``q_start`` along the straight line to ``goal_position``
        (base_link, m), its orientation held (see :meth:`cartesian_path`)."""
        goal_position = np.asarray(goal_position, dtype=np.float64)
        if goal_position.shape != (3,) or not np.all(np.isfinite(goal_position)):
            raise ValueError(f"goal_position must be 3 finite numbers (m, base_link), got {goal_position!r}")
        return self.cartesian_path(q_start, goal_position[None], name)

    def cartesian_path(self, q_start, waypoints, name: str = "path") -> JointTrajectory:
        """The TCP from its pose at ``q_start`` along the polyline through ``waypoints`` ((M, 3),
        base_link, m), its orientation held, rest to rest, by a 1-D ruckig profile of the path
        length (cartesian speed / acceleration / jerk) with IK per sample seeded from the last.
        Raises :class:`IkError` (reachability) where a sample has no IK solution or the Jacobian
        is singular."""
        q_start = self.kinematics.as_joints(q_start, "q_start")
        waypoints = np.asarray(waypoints, dtype=np.float64)
        if waypoints.ndim != 2 or waypoints.shape[1] != 3 or not np.all(np.isfinite(waypoints)):
            raise ValueError(f"waypoints must be (M, 3) finite positions (m, base_link), got shape {waypoints.shape}")
        start_pose = self.kinematics.fk(q_start)
        points = np.concatenate([start_pose[:3, 3][None], waypoints])
        lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
        points, lengths = np.concatenate([points[:1], points[1:][lengths > 1e-12]]), lengths[lengths > 1e-12]
        if len(lengths) == 0:
            return JointTrajectory([0.0], [q_start], [np.zeros(6)], ((name, 0.0, 0.0),))
        arc = np.concatenate([[0.0], np.cumsum(lengths)])
        directions = np.diff(points, axis=0) / lengths[:, None]
        inp = ruckig.InputParameter(1)
        inp.current_position = [0.0]
        inp.target_position = [float(arc[-1])]
        inp.max_velocity = [self.motion.cartesian_speed_m_s]
        inp.max_acceleration = [self.motion.cartesian_acceleration_m_s2]
        inp.max_jerk = [self.motion.cartesian_jerk_m_s3]
        profile = ruckig.Trajectory(1)
        result = self._path_otg.calculate(inp, profile)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise ValueError(f"ruckig could not plan {name} of {arc[-1]:.4f} m: {result}")
        times = _sample_times(profile.duration, self.motion.sample_rate_hz)
        positions, velocities = [q_start], [np.zeros(6)]
        pose = start_pose.copy()
        for t in times[1:]:
            (s,), (s_dot,), _ = profile.at_time(float(t))
            piece = min(int(np.searchsorted(arc, s, side="right")) - 1, len(lengths) - 1)
            pose[:3, 3] = points[piece] + (s - arc[piece]) * directions[piece]
            q = self.kinematics.ik(pose, positions[-1])
            twist = np.concatenate([s_dot * directions[piece], np.zeros(3)])
            try:
                q_dot = np.linalg.solve(self.kinematics.jacobian(q), twist)
            except np.linalg.LinAlgError as exc:
                raise IkError(pose[:3, 3].tolist(), f"{name}: singular Jacobian at TCP {np.round(pose[:3, 3], 4).tolist()} m") from exc
            positions.append(q)
            velocities.append(q_dot)
        velocities[-1] = np.zeros(6)  # the profile ends at rest; IK noise must not leave a residual
        return JointTrajectory(times, positions, velocities, ((name, 0.0, float(times[-1])),))
