"""The robot's configuration (``config/robot.yaml``): kinematics, limits, motion, safety, back ends.

Every pose and box here is in the UR5's ``base_link`` frame (the pendant / RTDE ``base`` frame is
``base_link`` rotated pi about z). Joint vectors are in the UR driver's order, :data:`UR_JOINT_NAMES`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from defnet_core.config import load_config, require

#: The joint names of ur_robot_driver, in the order every joint vector here uses.
UR_JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)


def _finite_vector(value, length: int, name: str) -> None:
    require(
        isinstance(value, (tuple, list)) and len(value) == length
        and all(isinstance(v, (int, float)) and math.isfinite(v) for v in value),
        f"{name} must be {length} finite numbers, got {value!r}",
    )


def _positive_vector(value, length: int, name: str) -> None:
    _finite_vector(value, length, name)
    require(all(v > 0 for v in value), f"{name} must be all > 0, got {value!r}")


@dataclass(frozen=True)
class KinematicsConfig:
    """The arm model and the tool centre point (TCP)."""

    urdf: str = "ur5.urdf"  # looked up in config/ (defnet_core.config.resolve_config_path)
    flange_frame: str = "tool0"
    # TCP = flange_frame translated by this offset, expressed in the flange frame. The PGE-50-26
    # body plus fingers reach ~0.15 m along tool0 z (the flange normal); measure your mounting.
    tcp_offset_in_flange: tuple[float, float, float] = (0.0, 0.0, 0.15)
    # Rotation of the gripper about the flange z axis: with 0 the jaws close along tool0 y.
    gripper_yaw_on_flange: float = 0.0

    def __post_init__(self):
        require(isinstance(self.urdf, str) and self.urdf, f"urdf must be a file name, got {self.urdf!r}")
        require(isinstance(self.flange_frame, str) and self.flange_frame,
                f"flange_frame must be a frame name, got {self.flange_frame!r}")
        _finite_vector(self.tcp_offset_in_flange, 3, "tcp_offset_in_flange")
        require(all(abs(v) <= 0.5 for v in self.tcp_offset_in_flange),
                f"tcp_offset_in_flange must be within 0.5 m of the flange, got {self.tcp_offset_in_flange!r}")
        require(isinstance(self.gripper_yaw_on_flange, (int, float)) and math.isfinite(self.gripper_yaw_on_flange),
                f"gripper_yaw_on_flange must be finite, got {self.gripper_yaw_on_flange!r}")


@dataclass(frozen=True)
class IkConfig:
    """Levenberg-Marquardt IK on log6 (about 5 iterations, 0.15 ms median)."""

    max_iterations: int = 100
    tolerance: float = 1e-7        # on |log6 error| (metres / radians), the converged residual
    damping_weight: float = 1e-2   # lambda = damping_weight * |e|^2 + damping_min (Sugihara 2011)
    damping_min: float = 1e-9

    def __post_init__(self):
        require(isinstance(self.max_iterations, int) and 1 <= self.max_iterations <= 10000,
                f"max_iterations must be an int in [1, 10000], got {self.max_iterations!r}")
        require(0 < self.tolerance < 1e-2, f"tolerance must be in (0, 1e-2), got {self.tolerance!r}")
        require(0 < self.damping_weight < 1e3, f"damping_weight must be in (0, 1e3), got {self.damping_weight!r}")
        require(0 < self.damping_min < 1, f"damping_min must be in (0, 1), got {self.damping_min!r}")


@dataclass(frozen=True)
class JointLimitsConfig:
    """Per-joint limits, UR driver order. Positions must lie within the URDF's (checked on load)."""

    position_min: tuple[float, ...] = (-6.2832, -6.2832, -3.1416, -6.2832, -6.2832, -6.2832)
    position_max: tuple[float, ...] = (6.2832, 6.2832, 3.1416, 6.2832, 6.2832, 6.2832)
    velocity_max: tuple[float, ...] = (1.5, 1.5, 1.5, 2.0, 2.0, 2.0)        # rad/s, the safety limit
    acceleration_max: tuple[float, ...] = (3.0, 3.0, 3.0, 4.0, 4.0, 4.0)    # rad/s^2
    jerk_max: tuple[float, ...] = (20.0, 20.0, 20.0, 30.0, 30.0, 30.0)      # rad/s^3

    def __post_init__(self):
        _finite_vector(self.position_min, 6, "position_min")
        _finite_vector(self.position_max, 6, "position_max")
        require(all(lo < hi for lo, hi in zip(self.position_min, self.position_max)),
                f"position_min must be below position_max, got {self.position_min!r} / {self.position_max!r}")
        _positive_vector(self.velocity_max, 6, "velocity_max")
        _positive_vector(self.acceleration_max, 6, "acceleration_max")
        _positive_vector(self.jerk_max, 6, "jerk_max")


@dataclass(frozen=True)
class MotionConfig:
    """The pick-and-place primitive's parameters (heights are above the grasp / place point)."""

    home_joints: tuple[float, ...] = (-0.245, -1.6744, 1.4939, -1.3903, -1.5708, -0.245)
    approach_height_m: float = 0.08   # above-grasp / above-place start of the straight-line descent
    lift_height_m: float = 0.10       # straight-line lift after the grasp, then transit at this height
    transit_velocity_fraction: float = 0.8  # ruckig joint moves at this fraction of velocity_max
    cartesian_speed_m_s: float = 0.25
    cartesian_acceleration_m_s2: float = 1.0
    cartesian_jerk_m_s3: float = 10.0
    sample_rate_hz: float = 125.0     # samples of every JointTrajectory (the CB3 servo rate)

    def __post_init__(self):
        _finite_vector(self.home_joints, 6, "home_joints")
        require(0.01 <= self.approach_height_m <= 0.5, f"approach_height_m must be in [0.01, 0.5], got {self.approach_height_m!r}")
        require(0.01 <= self.lift_height_m <= 0.5, f"lift_height_m must be in [0.01, 0.5], got {self.lift_height_m!r}")
        require(0 < self.transit_velocity_fraction <= 1,
                f"transit_velocity_fraction must be in (0, 1], got {self.transit_velocity_fraction!r}")
        require(0 < self.cartesian_speed_m_s <= 1.0, f"cartesian_speed_m_s must be in (0, 1], got {self.cartesian_speed_m_s!r}")
        require(0 < self.cartesian_acceleration_m_s2 <= 10, f"cartesian_acceleration_m_s2 must be in (0, 10], got {self.cartesian_acceleration_m_s2!r}")
        require(0 < self.cartesian_jerk_m_s3 <= 1000, f"cartesian_jerk_m_s3 must be in (0, 1000], got {self.cartesian_jerk_m_s3!r}")
        require(10 <= self.sample_rate_hz <= 1000, f"sample_rate_hz must be in [10, 1000], got {self.sample_rate_hz!r}")


@dataclass(frozen=True)
class SafetyConfig:
    """Where the TCP may go, in base_link; heights over the table use workspace.yaml's table frame."""

    workspace_min: tuple[float, float, float] = (0.10, -0.45, -0.01)
    workspace_max: tuple[float, float, float] = (0.85, 0.45, 0.60)
    min_tcp_height_above_table_m: float = 0.002

    def __post_init__(self):
        _finite_vector(self.workspace_min, 3, "workspace_min")
        _finite_vector(self.workspace_max, 3, "workspace_max")
        require(all(lo < hi for lo, hi in zip(self.workspace_min, self.workspace_max)),
                f"workspace_min must be below workspace_max, got {self.workspace_min!r} / {self.workspace_max!r}")
        require(-0.05 <= self.min_tcp_height_above_table_m <= 0.5,
                f"min_tcp_height_above_table_m must be in [-0.05, 0.5], got {self.min_tcp_height_above_table_m!r}")


@dataclass(frozen=True)
class TopicBackendConfig:
    """The joint trajectory controller topic with /joint_states feedback."""

    goal_tolerance_rad: float = 0.01      # every joint within this of the goal = arrived
    goal_time_margin_s: float = 2.0       # timeout = trajectory duration + this margin
    joint_state_timeout_s: float = 0.5    # no joint state for this long mid-motion = fault
    # The same in wall-clock seconds: on sim time a simulator that dies stops its /clock too, and the
    # node's clock alone would wait for ever.
    joint_state_wall_timeout_s: float = 10.0
    poll_period_s: float = 0.01
    # A stop is a one-point trajectory at the measured joints, zero velocity, reached in
    # T = max(stop_time_min_s, 4 |v| / stop_deceleration_rad_s2) for the fastest joint's measured
    # speed |v|: the controller's cubic from (q, v) to (q, 0) in T decelerates at most 4 |v| / T.
    stop_deceleration_rad_s2: float = 10.0
    stop_time_min_s: float = 0.1
    # Deadlines run on trajectory time, which advances at the reported speed scaling (a pendant
    # slider at 50 % doubles them); below this scaling (a paused arm) they stretch no further.
    min_speed_scaling: float = 0.1
    # Refuse motions until the robot reports its External Control program running (and stop one
    # that is running when it stops). false only for a plain trajectory controller without it.
    require_program_running: bool = True

    def __post_init__(self):
        require(0 < self.goal_tolerance_rad <= 0.2, f"goal_tolerance_rad must be in (0, 0.2], got {self.goal_tolerance_rad!r}")
        require(0 < self.goal_time_margin_s <= 60, f"goal_time_margin_s must be in (0, 60], got {self.goal_time_margin_s!r}")
        require(0 < self.joint_state_timeout_s <= 10, f"joint_state_timeout_s must be in (0, 10], got {self.joint_state_timeout_s!r}")
        require(0 < self.joint_state_wall_timeout_s <= 120,
                f"joint_state_wall_timeout_s must be in (0, 120], got {self.joint_state_wall_timeout_s!r}")
        require(0 < self.poll_period_s <= 0.5, f"poll_period_s must be in (0, 0.5], got {self.poll_period_s!r}")
        require(0.5 <= self.stop_deceleration_rad_s2 <= 40,
                f"stop_deceleration_rad_s2 must be in [0.5, 40], got {self.stop_deceleration_rad_s2!r}")
        require(0.01 <= self.stop_time_min_s <= 1.0, f"stop_time_min_s must be in [0.01, 1], got {self.stop_time_min_s!r}")
        require(0.01 <= self.min_speed_scaling <= 1.0,
                f"min_speed_scaling must be in [0.01, 1], got {self.min_speed_scaling!r}")
        require(isinstance(self.require_program_running, bool),
                f"require_program_running must be true or false, got {self.require_program_running!r}")


@dataclass(frozen=True)
class RtdeBackendConfig:
    """ur_rtde servoJ streaming (125 Hz on a CB3, lookahead 0.03-0.2, gain 100-2000)."""

    host: str = "192.168.1.102"
    rate_hz: float = 125.0
    lookahead_time_s: float = 0.1
    gain: float = 300.0
    goal_tolerance_rad: float = 0.01
    goal_time_margin_s: float = 2.0
    stop_deceleration_rad_s2: float = 10.0  # servoStop(a): the leading joint's deceleration

    def __post_init__(self):
        require(isinstance(self.host, str) and self.host, f"host must be a host name or address, got {self.host!r}")
        require(0.5 <= self.stop_deceleration_rad_s2 <= 40,
                f"stop_deceleration_rad_s2 must be in [0.5, 40], got {self.stop_deceleration_rad_s2!r}")
        require(10 <= self.rate_hz <= 500, f"rate_hz must be in [10, 500], got {self.rate_hz!r}")
        require(0.03 <= self.lookahead_time_s <= 0.2, f"lookahead_time_s must be in [0.03, 0.2], got {self.lookahead_time_s!r}")
        require(100 <= self.gain <= 2000, f"gain must be in [100, 2000], got {self.gain!r}")
        require(0 < self.goal_tolerance_rad <= 0.2, f"goal_tolerance_rad must be in (0, 0.2], got {self.goal_tolerance_rad!r}")
        require(0 < self.goal_time_margin_s <= 60, f"goal_time_margin_s must be in (0, 60], got {self.goal_time_margin_s!r}")


@dataclass(frozen=True)
class GripperConfig:
    """The DH-Robotics PGE-50-26 over Modbus RTU (register map in gripper.py)."""

    # A serial device (RTU on RS-485), or tcp://host:port: the same RTU frames over TCP (an RS-485 to
    # Ethernet converter in transparent mode, or a gripper emulator).
    port: str = "/dev/ttyUSB0"
    baudrate: int = 115200
    unit_id: int = 1
    open_position: int = 1000      # register value (0-1000) of the open end; drivers differ
    closed_position: int = 0
    force_percent: int = 30        # 20-100 %
    speed_percent: int = 50        # 1-100 %
    timeout_s: float = 3.0         # for initialisation and for one open / close
    response_timeout_s: float = 0.3  # one Modbus request without an answer = the gripper is silent
    poll_period_s: float = 0.02

    def __post_init__(self):
        require(isinstance(self.port, str) and self.port, f"port must be a device path, got {self.port!r}")
        require(self.baudrate in (9600, 19200, 38400, 57600, 115200), f"baudrate must be a standard rate, got {self.baudrate!r}")
        require(isinstance(self.unit_id, int) and 1 <= self.unit_id <= 247, f"unit_id must be in [1, 247], got {self.unit_id!r}")
        for name in ("open_position", "closed_position"):
            value = getattr(self, name)
            require(isinstance(value, int) and 0 <= value <= 1000, f"{name} must be an int in [0, 1000], got {value!r}")
        require(self.open_position != self.closed_position,
                f"open_position and closed_position must differ, both are {self.open_position!r}")
        require(isinstance(self.force_percent, int) and 20 <= self.force_percent <= 100,
                f"force_percent must be an int in [20, 100], got {self.force_percent!r}")
        require(isinstance(self.speed_percent, int) and 1 <= self.speed_percent <= 100,
                f"speed_percent must be an int in [1, 100], got {self.speed_percent!r}")
        require(0 < self.timeout_s <= 30, f"timeout_s must be in (0, 30], got {self.timeout_s!r}")
        require(0 < self.response_timeout_s <= 5, f"response_timeout_s must be in (0, 5], got {self.response_timeout_s!r}")
        require(0 < self.poll_period_s <= 1, f"poll_period_s must be in (0, 1], got {self.poll_period_s!r}")


@dataclass(frozen=True)
class RobotConfig:
    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    ik: IkConfig = field(default_factory=IkConfig)
    limits: JointLimitsConfig = field(default_factory=JointLimitsConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    topic_backend: TopicBackendConfig = field(default_factory=TopicBackendConfig)
    rtde_backend: RtdeBackendConfig = field(default_factory=RtdeBackendConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)

    def __post_init__(self):
        require(all(lo <= q <= hi for lo, q, hi in
                    zip(self.limits.position_min, self.motion.home_joints, self.limits.position_max)),
                f"motion.home_joints {self.motion.home_joints!r} outside the joint position limits")

    @classmethod
    def load(cls, path="robot.yaml") -> "RobotConfig":
        return load_config(cls, path)
