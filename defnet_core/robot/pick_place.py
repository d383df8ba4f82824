"""The pick-and-place primitive: plan it whole, validate it whole, then execute it step by step.

Sequence (SoftGym's primitive, with the simulator's fold arc for its
lift / transit / lower): home -> above grasp -> down -> close -> fold arc to the place -> open ->
up -> home. Moves without the towel (to above the grasp, back home) are ruckig joint moves; every
move with the gripper near or holding the towel is a TCP path (a line, or the arc of
:func:`~defnet_core.robot.trajectory.fold_arc`). Positions are TCP positions in base_link
after :func:`to_base_link`; the orientation is top-down with the jaws closing along pick->place
(:func:`~defnet_core.robot.kinematics.grasp_rotation`), held through the carry so the towel is not
twisted. A plan is a tuple of steps (trajectories and gripper commands) for any back end.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from defnet_core.robot.backends import MotionBackend
from defnet_core.robot.config import RobotConfig
from defnet_core.robot.errors import EmergencyStopped, ExecutionError, GripperError, SafetyError
from defnet_core.robot.gripper import Gripper, GripState
from defnet_core.robot.kinematics import Ur5Kinematics, grasp_rotation, pose_from
from defnet_core.robot.safety import EmergencyStop, SafetyChecker
from defnet_core.robot.trajectory import JointTrajectory, TrajectoryPlanner, fold_arc
from defnet_core.workspace import WorkspaceConfig

FRAMES = ("base_link", "table", "camera")

# The robot must be where the plan starts (rad): farther means it moved since planning.
_START_TOLERANCE_RAD = 0.02


def to_base_link(point, frame: str, workspace: WorkspaceConfig, T_base_camera=None) -> np.ndarray:
    """A 3-D point in ``frame`` -> base_link. ``table``: workspace.yaml's table frame
    (WorkspaceConfig.table_to_base); ``camera``: the camera's optical frame, ``T_base_camera`` its
    4x4 pose in base_link (the configured extrinsics); ``base_link``: unchanged."""
    point = np.asarray(point, dtype=np.float64)
    if point.shape != (3,):
        raise SafetyError("finite pose", point.tolist(), f"a point must be 3 numbers, got {point.tolist()!r}")
    if not np.all(np.isfinite(point)):
        raise SafetyError("finite pose", point.tolist(), f"point {point.tolist()!r} in {frame} is not finite")
    if frame == "base_link":
        return point
    if frame == "table":
        return workspace.table_to_base(point)
    if frame == "camera":
        transform = None if T_base_camera is None else np.asarray(T_base_camera, dtype=np.float64)
        if transform is None or transform.shape != (4, 4) or not np.all(np.isfinite(transform)):
            raise ValueError(f"frame 'camera' needs T_base_camera as a finite 4x4 transform, got {T_base_camera!r}")
        return transform[:3, :3] @ point + transform[:3, 3]
    raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")


MIN_LIFT_M = 0.01  # the lowest carry: a centimetre clears the towel under the held point


@dataclass(frozen=True)
class TrajectoryStep:
    name: str
    trajectory: JointTrajectory


@dataclass(frozen=True)
class GripperStep:
    name: str
    close: bool   # True: close on the towel; False: open and release it


@dataclass(frozen=True)
class PickPlacePlan:
    """The validated steps, and the grasp / place TCP poses (4x4, base_link) they reach.
    ``abort_from_grasp`` (validated with the steps): straight up from the grasp and home, the way
    out when the gripper closes on nothing."""

    steps: tuple[TrajectoryStep | GripperStep, ...]
    grasp_pose: np.ndarray
    place_pose: np.ndarray
    abort_from_grasp: JointTrajectory | None = None

    @property
    def trajectories(self) -> list[JointTrajectory]:
        return [step.trajectory for step in self.steps if isinstance(step, TrajectoryStep)]

    @property
    def robot_time_s(self) -> float:
        """The arm's motion time (the gripper's open / close time comes on top)."""
        return sum(trajectory.duration for trajectory in self.trajectories)


class PickPlacePlanner:
    """Plans :class:`PickPlacePlan` s with the configured heights, speeds and limits."""

    def __init__(self, config: RobotConfig = RobotConfig(), workspace: WorkspaceConfig = WorkspaceConfig(),
                 kinematics: Ur5Kinematics | None = None):
        self.config = config
        self.workspace = workspace
        self.kinematics = kinematics or Ur5Kinematics(config.kinematics, config.ik,
                                                      config.limits.position_min, config.limits.position_max)
        self.trajectories = TrajectoryPlanner(self.kinematics, config.limits, config.motion)
        self.safety = SafetyChecker(self.kinematics, config.limits, config.safety, workspace)

    def plan(self, grasp, place, current_joints, frame: str = "base_link", T_base_camera=None) -> PickPlacePlan:
        """Plan a pick at ``grasp`` and a place at ``place`` (TCP positions, 3-vectors in ``frame``,
        see :func:`to_base_link`) from the robot's ``current_joints``. Raises SafetyError (a
        ValueError naming the check and the value) when any target or any sample of any motion
        fails a check; the returned plan has passed them all."""
        motion = self.config.motion
        self.safety.check_joints(current_joints, "current joints")
        grasp = self.safety.check_tcp_position(to_base_link(grasp, frame, self.workspace, T_base_camera), "grasp")
        place = self.safety.check_tcp_position(to_base_link(place, frame, self.workspace, T_base_camera), "place")
        # The held towel follows the fold arc (trajectory.fold_arc, the simulated primitive's path),
        # at most lift_height_m high and no higher than half the fold's length: lifting a short fold
        # high drags the whole towel along instead of folding it.
        fold_length = float(np.linalg.norm(place[:2] - grasp[:2]))
        lift = min(motion.lift_height_m, max(MIN_LIFT_M, 0.5 * fold_length))
        approach = np.array([0.0, 0.0, motion.approach_height_m])
        for position, what in ((grasp + approach, "above grasp"), ((grasp + place) / 2 + [0.0, 0.0, lift], "arc top"),
                               (place + approach, "up after place")):
            self.safety.check_tcp_position(position, what)
        try:
            rotation = grasp_rotation(grasp[:2], place[:2])
        except ValueError as exc:
            raise SafetyError("fold length", float(np.linalg.norm(place[:2] - grasp[:2])), str(exc)) from exc
        home = np.asarray(motion.home_joints, dtype=np.float64)
        moves = self.trajectories

        q_above_grasp = self.kinematics.ik(pose_from(rotation, grasp + approach), home, half_turn_symmetric=True)
        descend = moves.cartesian_line(q_above_grasp, grasp, "down to grasp")
        to_grasp = JointTrajectory.chain([moves.joint_move(current_joints, home, "to home"),
                                          moves.joint_move(home, q_above_grasp, "above grasp"), descend])
        # Lines hold the orientation reached above the grasp (the target or its half-turned twin),
        # so the towel is not twisted on the way.
        # Carrying the towel, the TCP follows the arc in Cartesian space: a joint move there would
        # let the held corner sag or swing by up to ~6 cm over the ROI and drag the towel.
        carry = moves.cartesian_path(descend.goal, fold_arc(grasp, place, lift)[1:], "fold arc")
        rise = moves.cartesian_line(carry.goal, place + approach, "up")
        retreat = JointTrajectory.chain([rise, moves.joint_move(rise.goal, home, "home")])

        steps = (TrajectoryStep("to grasp", to_grasp), GripperStep("close", close=True),
                 TrajectoryStep("carry", carry), GripperStep("open", close=False),
                 TrajectoryStep("retreat", retreat))
        lift_off = moves.cartesian_line(descend.goal, grasp + approach, "up empty")
        abort = JointTrajectory.chain([lift_off, moves.joint_move(lift_off.goal, home, "home")])
        result = PickPlacePlan(steps, self.kinematics.fk(descend.goal), self.kinematics.fk(carry.goal), abort)
        self.validate(result)
        return result

    def validate(self, plan: PickPlacePlan) -> None:
        """Every trajectory of ``plan`` passes the safety checks and they chain without a jump."""
        previous_goal = None
        for step in plan.steps:
            if isinstance(step, TrajectoryStep):
                self.safety.check_trajectory(step.trajectory, step.name)
                if previous_goal is not None and np.abs(step.trajectory.start - previous_goal).max() > 1e-6:
                    raise SafetyError("continuity", step.trajectory.start.tolist(),
                                      f"step {step.name!r} does not start where the previous motion ended")
                previous_goal = step.trajectory.goal
        if plan.abort_from_grasp is not None:
            self.safety.check_trajectory(plan.abort_from_grasp, "abort from the grasp")
            if np.abs(plan.abort_from_grasp.start - plan.steps[0].trajectory.goal).max() > 1e-6:
                raise SafetyError("continuity", plan.abort_from_grasp.start.tolist(),
                                  "the abort from the grasp does not start at the grasp")


class Outcome(enum.Enum):
    DONE = "done"
    REFUSED = "refused"            # a safety check failed; nothing moved
    STOPPED = "stopped"            # the emergency stop was triggered
    MOTION_FAULT = "motion fault"  # timeout, lost feedback, the back end failed
    GRIPPER_FAULT = "gripper fault"
    NOTHING_CAUGHT = "nothing caught"  # the jaws closed fully: gripper reopened, arm home, towel untouched


@dataclass(frozen=True)
class ExecutionResult:
    outcome: Outcome
    message: str
    steps_completed: int

    @property
    def success(self) -> bool:
        return self.outcome is Outcome.DONE


class PickPlaceExecutor:
    """Runs a plan on a motion back end and a gripper, step by step, after validating all of it.

    Between steps it checks the emergency stop; the back ends check it between samples. Any fault
    stops the arm (``backend.stop()``) and is reported in the :class:`ExecutionResult`, never raised:
    the caller (the ROS node) answers its request with it. A close that ends ARRIVED (the jaws shut
    fully: nothing between the fingers) is "nothing caught": the gripper reopens, the arm leaves by
    the plan's validated ``abort_from_grasp`` and the carry never runs, so the towel stays as it lies.
    """

    def __init__(self, planner: PickPlacePlanner, backend: MotionBackend, gripper: Gripper,
                 emergency_stop: EmergencyStop | None = None):
        self.planner = planner
        self.backend = backend
        self.gripper = gripper
        self.emergency_stop = emergency_stop or EmergencyStop()

    def execute(self, plan: PickPlacePlan) -> ExecutionResult:
        try:
            self.planner.validate(plan)
            self.backend.check_ready()
            self.gripper.check_ready()
            start = plan.trajectories[0].start
            current = np.asarray(self.backend.current_joints(), dtype=np.float64)
            offset = float(np.abs(current - start).max())
            if offset > _START_TOLERANCE_RAD:
                raise SafetyError("start state", offset, f"the robot is {offset:.4f} rad from the plan's start "
                                  f"(more than {_START_TOLERANCE_RAD}); replan from the current joints")
        except (SafetyError, ExecutionError, GripperError) as exc:  # nothing has moved
            return ExecutionResult(Outcome.REFUSED, str(exc), 0)
        done = 0
        try:
            for step in plan.steps:
                if self.emergency_stop.is_set():
                    raise EmergencyStopped(f"emergency stop before step {step.name!r}: {self.emergency_stop.reason}")
                if isinstance(step, TrajectoryStep):
                    self.backend.execute(step.trajectory, self.emergency_stop)
                elif step.close:
                    if self.gripper.close() is not GripState.CAUGHT_OBJECT:
                        return self._nothing_caught(plan, done)
                else:
                    # The towel must still be held when it reaches the place point.
                    self.gripper.check_holding()
                    self.gripper.open()
                done += 1
        except EmergencyStopped as exc:
            self.backend.stop()
            return ExecutionResult(Outcome.STOPPED, str(exc), done)
        except ExecutionError as exc:
            self.backend.stop()
            return ExecutionResult(Outcome.MOTION_FAULT, str(exc), done)
        except GripperError as exc:
            self.backend.stop()
            return ExecutionResult(Outcome.GRIPPER_FAULT, str(exc), done)
        return ExecutionResult(Outcome.DONE, f"pick-and-place done in {len(plan.steps)} steps, "
                                             f"{plan.robot_time_s:.2f} s of arm motion", done)

    def _nothing_caught(self, plan: PickPlacePlan, done: int) -> ExecutionResult:
        """Reopen, leave by the abort path; faults on the way are reported as such."""
        what = "nothing caught: the gripper closed fully at the grasp (nothing between the fingers)"
        try:
            self.gripper.open()
            if plan.abort_from_grasp is not None:
                self.backend.execute(plan.abort_from_grasp, self.emergency_stop)
        except EmergencyStopped as exc:
            self.backend.stop()
            return ExecutionResult(Outcome.STOPPED, f"{what}; then {exc}", done)
        except ExecutionError as exc:
            self.backend.stop()
            return ExecutionResult(Outcome.MOTION_FAULT, f"{what}; then {exc}", done)
        except GripperError as exc:
            self.backend.stop()
            return ExecutionResult(Outcome.GRIPPER_FAULT, f"{what}; reopening failed: {exc}", done)
        return ExecutionResult(Outcome.NOTHING_CAUGHT, f"{what}; reopened and back home, the towel left as it lies",
                               done)
