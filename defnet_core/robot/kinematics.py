"""UR5 forward and inverse kinematics with Pinocchio, and the top-down grasp orientation.

Frames: every pose here is a 4x4 homogeneous transform of
the TCP in the URDF's ``base_link`` frame unless a name says otherwise (at zero joints the arm lies
along base_link +x). The controller's (pendant / RTDE) ``base`` frame is ``base_link`` rotated pi
about z, i.e. (-x, -y, z): :func:`base_link_to_rtde_base` converts. The TCP is the flange frame
``tool0`` (z along the flange normal) translated by the gripper's configured offset.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from defnet_core.config import resolve_config_path
from defnet_core.robot.config import IkConfig, KinematicsConfig, UR_JOINT_NAMES
from defnet_core.robot.errors import IkError

TCP_FRAME = "tcp"

# base_link -> base (URDF joint base_link-base_fixed_joint): a rotation of pi about z.
_BASE_LINK_TO_RTDE_BASE = np.diag([-1.0, -1.0, 1.0, 1.0])


def base_link_to_rtde_base(pose_in_base_link) -> np.ndarray:
    """A 4x4 pose (or a 3-vector point) in ``base_link`` -> the same in the controller's ``base``."""
    value = np.asarray(pose_in_base_link, dtype=np.float64)
    if value.shape == (3,):
        return _BASE_LINK_TO_RTDE_BASE[:3, :3] @ value
    _check_pose(value, "pose_in_base_link")
    return _BASE_LINK_TO_RTDE_BASE @ value


def rtde_base_to_base_link(pose_in_rtde_base) -> np.ndarray:
    """Inverse of :func:`base_link_to_rtde_base` (the rotation is its own inverse)."""
    return base_link_to_rtde_base(pose_in_rtde_base)


def rtde_pose_vector(pose_in_base_link) -> list[float]:
    """A 4x4 TCP pose in base_link -> ur_rtde's [x, y, z, rx, ry, rz] (m, rotation vector) in ``base``."""
    pose = base_link_to_rtde_base(pose_in_base_link)
    return [*pose[:3, 3].tolist(), *pin.log3(pose[:3, :3]).tolist()]


def top_down_rotation(closing_direction_xy) -> np.ndarray:
    """The TCP rotation (in base_link) that points the TCP z straight down (-z of base_link) and
    closes the jaws along ``closing_direction_xy`` (a horizontal direction, any length > 0).

    The jaws close along the TCP y axis (KinematicsConfig.gripper_yaw_on_flange rotates the gripper on
    the flange; the TCP frame follows the gripper), so y = the direction, z = down, x = y cross z.
    """
    d = np.asarray(closing_direction_xy, dtype=np.float64)
    if d.shape != (2,) or not np.all(np.isfinite(d)) or np.hypot(*d) < 1e-9:
        raise ValueError(f"closing_direction_xy must be a finite non-zero 2-vector, got {closing_direction_xy!r}")
    y = np.array([d[0], d[1], 0.0]) / np.hypot(*d)
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([np.cross(y, z), y, z])


def grasp_rotation(grasp_xy, place_xy) -> np.ndarray:
    """Top-down TCP rotation for a fold from ``grasp_xy`` to ``place_xy`` (base_link, metres).

    The fold line (the crease) is perpendicular to pick->place. The jaws close along pick->place,
    i.e. *across* the fold line, so the pads lie parallel to the crease: the pinched strip of towel
    runs along the fold edge and the pull acts normal to the pads, not as shear along them.
    """
    direction = np.asarray(place_xy, dtype=np.float64)[:2] - np.asarray(grasp_xy, dtype=np.float64)[:2]
    if not np.all(np.isfinite(direction)) or np.hypot(*direction) < 1e-3:
        raise ValueError(f"place {place_xy!r} must be a finite point at least 1 mm from grasp {grasp_xy!r}")
    return top_down_rotation(direction)


def pose_from(rotation, position) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = position
    return pose


def _check_pose(pose: np.ndarray, name: str) -> None:
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError(f"{name} must be a finite 4x4 transform, got {pose!r}")
    rotation = pose[:3, :3]
    if np.abs(rotation @ rotation.T - np.eye(3)).max() > 1e-6 or np.linalg.det(rotation) < 0:
        raise ValueError(f"{name} has a rotation block that is not a rotation: {rotation!r}")


class Ur5Kinematics:
    """FK/IK of the TCP in base_link, built from the URDF in config/ (pin.buildModelFromUrdf).

    Joint vectors are in :data:`UR_JOINT_NAMES` order (the URDF's joint order, checked on load).
    ``position_min`` / ``position_max`` are the limits IK respects (default: the URDF's).
    """

    def __init__(self, config: KinematicsConfig = KinematicsConfig(), ik: IkConfig = IkConfig(),
                 position_min=None, position_max=None):
        self.config = config
        self.ik_config = ik
        self.model = pin.buildModelFromUrdf(str(resolve_config_path(config.urdf)))
        names = tuple(self.model.names[1:])
        if names != UR_JOINT_NAMES:
            raise ValueError(f"{config.urdf}: joints {names} are not the UR5's {UR_JOINT_NAMES}")
        if not self.model.existFrame(config.flange_frame):
            raise ValueError(f"{config.urdf}: no frame {config.flange_frame!r}")
        flange_id = self.model.getFrameId(config.flange_frame)
        flange = self.model.frames[flange_id]
        tcp_in_flange = pin.SE3(pin.utils.rotate("z", config.gripper_yaw_on_flange),
                                np.asarray(config.tcp_offset_in_flange, dtype=np.float64))
        self.tcp_id = self.model.addFrame(pin.Frame(TCP_FRAME, flange.parentJoint, flange_id,
                                                    flange.placement * tcp_in_flange, pin.FrameType.OP_FRAME))
        self.data = self.model.createData()
        urdf_min, urdf_max = self.model.lowerPositionLimit.copy(), self.model.upperPositionLimit.copy()
        self.position_min = urdf_min if position_min is None else np.asarray(position_min, dtype=np.float64)
        self.position_max = urdf_max if position_max is None else np.asarray(position_max, dtype=np.float64)
        if np.any(self.position_min < urdf_min - 1e-3) or np.any(self.position_max > urdf_max + 1e-3):
            raise ValueError(f"joint limits [{self.position_min}, {self.position_max}] exceed the URDF's "
                             f"[{urdf_min}, {urdf_max}]")
        # The URDF's limits can be a hair inside the configured rounded ones; IK stays in both.
        self.position_min = np.maximum(self.position_min, urdf_min)
        self.position_max = np.minimum(self.position_max, urdf_max)
        # Joints with a range of a full turn or more are periodic for IK; the others are clipped.
        self._clipped = self.position_max - self.position_min < 2 * math.pi + 1e-6

    # --- forward kinematics ----------------------------------------------------------------------
    def as_joints(self, q, name="q") -> np.ndarray:
        """``q`` as a float array, refused unless it is 6 finite angles."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError(f"{name} must be 6 finite joint angles (rad), got {q!r}")
        return q

    def fk(self, q) -> np.ndarray:
        """The TCP pose in base_link (4x4) at joints ``q``."""
        q = self.as_joints(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tcp_id].homogeneous.copy()

    def frame_pose(self, q, frame: str) -> np.ndarray:
        """The pose of any URDF frame (e.g. ``tool0``, ``base``) in base_link at joints ``q``."""
        q = self.as_joints(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.model.getFrameId(frame)].homogeneous.copy()

    def jacobian(self, q) -> np.ndarray:
        """6x6 TCP Jacobian, rows (linear; angular) velocity in base_link axes at the TCP."""
        q = self.as_joints(q)
        return pin.computeFrameJacobian(self.model, self.data, q, self.tcp_id, pin.LOCAL_WORLD_ALIGNED)

    # --- inverse kinematics ----------------------------------------------------------------------
    def ik(self, target_pose, seed, half_turn_symmetric: bool = False) -> np.ndarray:
        """Joints that put the TCP at ``target_pose`` (4x4 in base_link), nearest the ``seed`` joints.

        Levenberg-Marquardt on the log6 error with the frame Jacobian: damping
        lambda = w |e|^2 + lambda_min (Sugihara's adaptive rule), a step that raises the error is
        refused and the damping raised. Joints whose range is under a full turn (the elbow) are
        clipped to their limits at every iterate; the others are periodic, so they iterate freely and
        the solution takes the whole-turn equivalent nearest the seed inside the limits (wrist_3 never
        unwinds for nothing). ``half_turn_symmetric``: the tool is the same turned half a turn about
        TCP z (a two-jaw gripper), so of the target and its half-turned twin the one nearer the seed's
        orientation is solved. Raises :class:`IkError` when it does not converge within the limits.
        """
        target_pose = np.asarray(target_pose, dtype=np.float64)
        _check_pose(target_pose, "target_pose")
        seed = self.as_joints(seed, "seed")
        if half_turn_symmetric:
            target_pose = self._nearer_half_turn(target_pose, self.fk(seed))
        target = pin.SE3(target_pose[:3, :3].copy(), target_pose[:3, 3].copy())
        cfg = self.ik_config
        q = np.clip(seed, self.position_min, self.position_max)
        error = self._log6_error(q, target)
        weight = cfg.damping_weight
        for _ in range(cfg.max_iterations):
            if np.linalg.norm(error) < cfg.tolerance:
                break
            jac = self._error_jacobian(q, target)
            damping = weight * float(error @ error) + cfg.damping_min
            step = -jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), error)
            q_new = np.where(self._clipped, np.clip(q + step, self.position_min, self.position_max), q + step)
            error_new = self._log6_error(q_new, target)
            if error_new @ error_new < error @ error:
                q, error = q_new, error_new
                weight = max(weight * 0.5, cfg.damping_weight)
            else:
                weight *= 10.0
        if np.linalg.norm(error) >= cfg.tolerance:
            raise IkError(target_pose[:3, 3].tolist(), f"IK failed for TCP position {np.round(target_pose[:3, 3], 4).tolist()} m (base_link): "
                          f"residual |log6| {np.linalg.norm(error):.3g} after {cfg.max_iterations} iterations "
                          f"within the joint limits (unreachable)")
        return self._nearest_equivalent(q, seed)

    @staticmethod
    def _nearer_half_turn(target_pose: np.ndarray, current_pose: np.ndarray) -> np.ndarray:
        twin = target_pose.copy()
        twin[:3, :2] *= -1.0  # rotated pi about its own z: x -> -x, y -> -y
        def angle(pose):
            return np.arccos(np.clip((np.trace(current_pose[:3, :3].T @ pose[:3, :3]) - 1) / 2, -1, 1))
        return twin if angle(twin) < angle(target_pose) else target_pose

    def _nearest_equivalent(self, q, seed) -> np.ndarray:
        turn = 2 * math.pi
        q = np.where(self._clipped, q, q + turn * np.round((seed - q) / turn))
        # A periodic joint's nearest equivalent may sit just outside its range: step back in by turns.
        q = np.where(q > self.position_max, q - turn * np.ceil((q - self.position_max) / turn), q)
        q = np.where(q < self.position_min, q + turn * np.ceil((self.position_min - q) / turn), q)
        if np.any(q > self.position_max) or np.any(q < self.position_min):
            raise IkError(q.tolist(), f"IK solution {np.round(q, 4).tolist()} has no equivalent within the joint limits")
        return q

    def _log6_error(self, q, target: pin.SE3) -> np.ndarray:
        pin.framesForwardKinematics(self.model, self.data, q)
        return pin.log6(target.actInv(self.data.oMf[self.tcp_id])).vector

    def _error_jacobian(self, q, target: pin.SE3) -> np.ndarray:
        # d log6(target^-1 * T(q)) / dq = Jlog6(target^-1 * T(q)) * J_local(q)   (data.oMf is current)
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.tcp_id, pin.LOCAL)
        return pin.Jlog6(target.actInv(self.data.oMf[self.tcp_id])) @ jac
