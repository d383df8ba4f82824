"""Safety checks before any motion, and the emergency stop.

Workspace box, minimum TCP height over the table, joint position and velocity
limits, IK failure -> refuse with a reason, never a partial motion. Every check raises
:class:`~defnet_core.robot.errors.SafetyError` naming the check and the offending value. Positions
are in base_link; the table's height comes from workspace.yaml's table frame.
"""

from __future__ import annotations

import threading

import numpy as np

from defnet_core.robot.config import JointLimitsConfig, SafetyConfig
from defnet_core.robot.errors import SafetyError
from defnet_core.robot.kinematics import Ur5Kinematics
from defnet_core.robot.trajectory import JointTrajectory
from defnet_core.workspace import WorkspaceConfig

# Sampled velocities may exceed a limit by rounding only; a joint step between samples may exceed
# the limit times the interval by this fraction (a 2nd-order term at the samples of a ruckig profile).
_VELOCITY_TOLERANCE = 1e-6
_STEP_TOLERANCE = 0.05


class SafetyChecker:
    """Checks TCP targets and whole sampled trajectories against the configured limits."""

    def __init__(self, kinematics: Ur5Kinematics, limits: JointLimitsConfig = JointLimitsConfig(),
                 safety: SafetyConfig = SafetyConfig(), workspace: WorkspaceConfig = WorkspaceConfig()):
        self.kinematics = kinematics
        self.limits = limits
        self.safety = safety
        self.workspace = workspace
        self._position_min = np.asarray(limits.position_min)
        self._position_max = np.asarray(limits.position_max)
        self._velocity_max = np.asarray(limits.velocity_max)

    def check_tcp_position(self, position, what: str = "TCP target") -> np.ndarray:
        """A TCP position (base_link, m) must be finite, inside the workspace box and no lower than
        ``min_tcp_height_above_table_m`` over the table. Returns it as a float array."""
        position = np.asarray(position, dtype=np.float64)
        if position.shape != (3,):
            raise SafetyError("finite pose", position.shape, f"{what} must be 3 numbers, got shape {position.shape}")
        if not np.all(np.isfinite(position)):
            raise SafetyError("finite pose", position.tolist(), f"{what} {position.tolist()!r} is not finite")
        box_min, box_max = np.asarray(self.safety.workspace_min), np.asarray(self.safety.workspace_max)
        if np.any(position < box_min) or np.any(position > box_max):
            raise SafetyError("workspace box", position.tolist(),
                              f"{what} at {np.round(position, 4).tolist()} m (base_link) is outside the box "
                              f"{list(self.safety.workspace_min)} .. {list(self.safety.workspace_max)}")
        height = float(self.workspace.base_to_table(position)[2])
        if height < self.safety.min_tcp_height_above_table_m:
            raise SafetyError("height above table", height,
                              f"{what} at {np.round(position, 4).tolist()} m is {height:.4f} m above the table, "
                              f"below the minimum {self.safety.min_tcp_height_above_table_m} m")
        return position

    def check_joints(self, q, what: str = "joints") -> None:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise SafetyError("finite joints", q.tolist(), f"{what} must be 6 finite angles, got {q.tolist()!r}")
        outside = np.flatnonzero((q < self._position_min) | (q > self._position_max))
        if outside.size:
            j = int(outside[0])
            raise SafetyError("joint position limits", float(q[j]),
                              f"{what}: joint {j} at {q[j]:.4f} rad is outside [{self._position_min[j]}, {self._position_max[j]}]")

    def check_trajectory(self, trajectory: JointTrajectory, what: str = "trajectory") -> None:
        """Every sample within the joint position and velocity limits, no joint stepping faster than
        its velocity limit between samples (a jump = a discontinuity), every TCP position safe."""
        positions, velocities = trajectory.positions, trajectory.velocities
        for i, q in enumerate(positions):
            self.check_joints(q, f"{what} sample {i} (t={trajectory.times[i]:.3f} s)")
        over = np.abs(velocities) > self._velocity_max * (1 + _VELOCITY_TOLERANCE)
        if over.any():
            i, j = (int(k) for k in np.argwhere(over)[0])
            raise SafetyError("joint velocity limits", float(velocities[i, j]),
                              f"{what} sample {i} (t={trajectory.times[i]:.3f} s): joint {j} at "
                              f"{velocities[i, j]:.4f} rad/s exceeds the limit {self._velocity_max[j]} rad/s")
        if len(trajectory.times) > 1:
            steps = np.abs(np.diff(positions, axis=0))
            allowed = np.diff(trajectory.times)[:, None] * self._velocity_max * (1 + _STEP_TOLERANCE) + 1e-9
            jump = steps > allowed
            if jump.any():
                i, j = (int(k) for k in np.argwhere(jump)[0])
                raise SafetyError("continuity", float(steps[i, j]),
                                  f"{what}: joint {j} steps {steps[i, j]:.4f} rad between samples {i} and {i + 1}, "
                                  f"more than its velocity limit allows ({allowed[i, j]:.4f} rad)")
        for i, q in enumerate(positions):
            self.check_tcp_position(self.kinematics.fk(q)[:3, 3], f"{what} sample {i} (t={trajectory.times[i]:.3f} s) TCP")


class EmergencyStop:
    """A thread-safe stop latch: any thread may ``trigger`` it; executors and back ends poll it
    between samples and segments, stop the arm and refuse to move until it is ``reset``."""

    def __init__(self):
        self._event = threading.Event()
        self._lock = threading.Lock()
        self._reason = ""

    def trigger(self, reason: str = "emergency stop") -> None:
        with self._lock:
            if not self._event.is_set():
                self._reason = reason
            self._event.set()

    def reset(self) -> None:
        with self._lock:
            self._reason = ""
            self._event.clear()

    def is_set(self) -> bool:
        return self._event.is_set()

    @property
    def reason(self) -> str:
        with self._lock:
            return self._reason
