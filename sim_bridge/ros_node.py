"""The simulated cell as a ROS 2 node standing in for the real drivers (the only rclpy module of sim_bridge).

It speaks exactly the real cell's interfaces: ur_robot_driver's
``/scaled_joint_trajectory_controller/joint_trajectory`` and ``/joint_states`` (its joint names),
kinect2_bridge's ``/kinect2/{sd,qhd}/...`` names and encodings, and the gripper's command / state
topics; plus what only a simulator has: ``/clock`` (it owns simulated time, so it runs on the wall
clock itself) and the true particle positions for evaluation. The physics, arm and gripper are
:class:`~sim_bridge.robot_loop.RobotInTheLoop` on a :class:`~sim_bridge.cell.SimCell`; this module
only wires them to messages.

Interfaces (names are contracts; QoS in brackets):

- ``/scaled_joint_trajectory_controller/joint_trajectory`` trajectory_msgs/JointTrajectory, in
  [reliable, 10]: the UR5's six joints by name in any order; header.stamp 0 = start now, else the
  start in sim time. As the real controller: an empty trajectory is refused ("Empty trajectory
  received.", logged) and the running one goes on; a new one replaces it; the stop is a one-point
  trajectory at the current joints, reached from the arm's current velocity.
- ``/speed_scaling_state_broadcaster/speed_scaling`` std_msgs/Float64, out [reliable, 10], with
  every joint state: the ``speed_scaling`` parameter (0-1, the pendant slider; default 1), at which
  the trajectory's time runs, published in percent as ur_robot_driver's broadcaster does.
- ``/io_and_status_controller/robot_program_running`` std_msgs/Bool, out [reliable, transient
  local, 1]: the ``program_running`` parameter (default true); false = the arm stands still.
  Both parameters may be set while the node runs (``ros2 param set``).
- ``/pge50/command`` std_msgs/Bool, in [reliable, 10]: true = close, false = open.
- ``/pge50/state`` std_msgs/UInt8, out [reliable, transient local, 1]: GripState (0 moving,
  1 arrived, 2 caught object, 3 object dropped: the PGE-50's 0x0201 register), on every change.
- ``/joint_states`` sensor_msgs/JointState, out [reliable, 10]: positions and velocities.
- ``/clock`` rosgraph_msgs/Clock, out [reliable, 1]: the simulated time.
- ``/kinect2/sd/image_depth_rect`` (16UC1 mm, 512x424), ``/kinect2/sd/camera_info``,
  ``/kinect2/qhd/image_color_rect`` (bgr8, 960x540), ``/kinect2/qhd/camera_info``, out
  [qos_profile_sensor_data], frame ids from camera.yaml.
- ``/sim/particles`` sensor_msgs/PointCloud2, out [reliable, transient local, 1]: the towel's
  vertices (float32 x, y, z in base_link, vertex order of ClothSim), for evaluation only.
- ``/sim_cloth/reset`` std_srvs/Trigger: a new towel drawn from the ``seed`` parameter, gripper
  open, arm at home; refused while a trajectory runs.

Time: while something moves (arm, gripper, or cloth not yet settled) physics steps run as fast as
the CPU allows, or at ``real_time_factor``; otherwise the clock runs at wall speed (or at
``real_time_factor``) without physics steps (RobotInTheLoop skips them while nothing can change),
so ``use_sim_time`` nodes see time move. A SimulationUnstable stops the loop (no /clock, no joint
states: the driver times out) until ``/sim_cloth/reset``.
"""

from __future__ import annotations

import time

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2, PointField
from rcl_interfaces.msg import SetParametersResult
from std_msgs.msg import Bool, Float64, Header, UInt8
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from defnet_core.perception import CameraStreamConfig, KinectConfig
from defnet_core.robot import RobotConfig, Ur5Kinematics, UR_JOINT_NAMES
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.conversions import numpy_to_image
from defnet_ros.params import declare
from defnet_ros.ur5_driver import (GRIPPER_COMMAND_TOPIC, GRIPPER_STATE_TOPIC, LATCHED, PROGRAM_RUNNING_TOPIC, RELIABLE,
                                   SPEED_SCALING_TOPIC, TRAJECTORY_TOPIC)
from sim_bridge.cell import SimCell
from sim_bridge.cloth import SimulationUnstable
from sim_bridge.oracle import sim_config_for
from sim_bridge.robot_loop import RobotInTheLoop, RobotLoopConfig, TrajectoryRejected

PARTICLES_TOPIC = "/sim/particles"
BASE_FRAME = "base_link"

# Each timer callback steps physics for at most this much wall time, so that commands (a stop, a new
# trajectory) are taken between chunks.
_STEP_BUDGET_S = 0.02
_TIMER_PERIOD_S = 0.002


def particles_to_cloud(points, header: Header) -> PointCloud2:
    """(N, 3) points -> a PointCloud2 of float32 x, y, z (sensor_msgs_py is not on PyPI)."""
    points = np.ascontiguousarray(points, dtype="<f4").reshape(-1, 3)
    fields = [PointField(name=name, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, name in enumerate("xyz")]
    return PointCloud2(header=header, height=1, width=len(points), fields=fields, is_bigendian=False,
                       point_step=12, row_step=12 * len(points), data=points.tobytes(), is_dense=True)


def cloud_to_particles(msg: PointCloud2) -> np.ndarray:
    """A PointCloud2 made by :func:`particles_to_cloud` -> (N, 3) float64 points."""
    layout = [(f.name, f.offset, f.datatype) for f in msg.fields]
    expected = [(name, 4 * i, PointField.FLOAT32) for i, name in enumerate("xyz")]
    if layout != expected or msg.point_step != 12 or msg.is_bigendian:
        raise ValueError(f"expected a little-endian float32 x, y, z cloud with point_step 12, got fields "
                         f"{layout} and point_step {msg.point_step}")
    data = np.frombuffer(bytes(msg.data), dtype="<f4")
    if data.size != 3 * msg.width * msg.height:
        raise ValueError(f"cloud data holds {data.size} floats, width*height*3 = {3 * msg.width * msg.height}")
    return data.reshape(-1, 3).astype(np.float64)


def camera_info(stream: CameraStreamConfig, header: Header) -> CameraInfo:
    """kinect2_bridge's rectified stream: no distortion, P = [K | 0]."""
    k = stream.intrinsics.matrix
    return CameraInfo(header=header, width=stream.intrinsics.width, height=stream.intrinsics.height,
                      distortion_model="plumb_bob", d=[0.0] * 5, k=k.reshape(-1).tolist(),
                      r=np.eye(3).reshape(-1).tolist(), p=np.hstack([k, np.zeros((3, 1))]).reshape(-1).tolist())


class SimClothNode(Node):
    def __init__(self, **node_kwargs):
        super().__init__("sim_cloth", **node_kwargs)
        if self.get_parameter("use_sim_time").value:
            raise ValueError("sim_cloth publishes /clock and must run on the wall clock: use_sim_time must be false")
        grid = declare(self, "grid", 0, "towel vertices per side; 0 = sim_file's", 0, 64, read_only=True)
        self.seed = declare(self, "seed", 0, "towel seed of the first towel and of every /sim_cloth/reset",
                            0, 2**31 - 1)
        sim_file = declare(self, "sim_file", "sim.yaml", "simulator YAML (towel, physics, gripper)", read_only=True)
        camera_file = declare(self, "camera_file", "camera.yaml", "camera YAML (intrinsics, mount, noise)", read_only=True)
        workspace_file = declare(self, "workspace_file", "workspace.yaml", "workspace YAML (table pose, ROI)", read_only=True)
        robot_file = declare(self, "robot_file", "robot.yaml", "robot YAML (kinematics, TCP offset, home joints)", read_only=True)
        self.real_time_factor = declare(self, "real_time_factor", 0.0,
                                        "sim s per wall s while something moves; 0 = as fast as the CPU allows",
                                        0.0, 100.0, read_only=True)
        self.joint_state_period = 1.0 / declare(self, "joint_state_rate_hz", 125.0,
                                                "/joint_states and /clock rate in sim time while the arm moves",
                                                1.0, 1000.0, read_only=True)
        self.idle_period = 1.0 / declare(self, "idle_rate_hz", 50.0,
                                         "/joint_states and /clock rate in wall time while nothing moves", 1.0, 1000.0, read_only=True)
        self.camera_period = 1.0 / declare(self, "camera_rate_hz", 5.0,
                                           "Kinect frames per wall second while the arm is still", 0.1, 30.0, read_only=True)
        moving_rate = declare(self, "camera_moving_rate_hz", 0.0,
                              "Kinect frames per sim second while the arm moves; 0 = none (rendering costs 20-40 ms)",
                              0.0, 30.0, read_only=True)
        self.camera_moving_period = 1.0 / moving_rate if moving_rate > 0 else None
        self.publish_color = declare(self, "publish_color", True, "also render and publish the qhd colour stream", read_only=True)
        self.particles_period = 1.0 / declare(self, "particles_rate_hz", 5.0,
                                              "ground-truth particle rate in wall time", 0.1, 100.0, read_only=True)
        gripper_motion_s = declare(self, "gripper_motion_s", 0.5,
                                   "sim seconds from a gripper command to its settled state", 0.0, 5.0, read_only=True)
        speed_scaling = declare(self, "speed_scaling", 1.0,
                                "the pendant's speed slider: trajectories run at this fraction of their speed",
                                0.0, 1.0)
        program_running = declare(self, "program_running", True,
                                  "the robot's External Control program runs (false: the arm stands still)")

        robot = RobotConfig.load(robot_file)
        self.home = np.array(robot.motion.home_joints)
        self.kinect_config = KinectConfig.load(camera_file)
        self.cell = SimCell(sim_config_for(grid or None, sim_file), self.kinect_config,
                            WorkspaceConfig.load(workspace_file), seed=self.seed)
        kinematics = Ur5Kinematics(robot.kinematics, robot.ik, robot.limits.position_min, robot.limits.position_max)
        self.loop = RobotInTheLoop(self.cell.sim, kinematics, self.home, RobotLoopConfig(gripper_motion_s))
        self.loop.set_speed_scaling(speed_scaling)
        self.loop.program_running = program_running

        self.joint_state_pub = self.create_publisher(JointState, "/joint_states", RELIABLE)
        self.clock_pub = self.create_publisher(Clock, "/clock",
                                               QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        self.gripper_pub = self.create_publisher(UInt8, GRIPPER_STATE_TOPIC, LATCHED)
        self.speed_scaling_pub = self.create_publisher(Float64, SPEED_SCALING_TOPIC, RELIABLE)
        self.program_running_pub = self.create_publisher(Bool, PROGRAM_RUNNING_TOPIC, LATCHED)
        self.particles_pub = self.create_publisher(PointCloud2, PARTICLES_TOPIC, LATCHED)
        self.depth_pub = self.create_publisher(Image, "/kinect2/sd/image_depth_rect", qos_profile_sensor_data)
        self.depth_info_pub = self.create_publisher(CameraInfo, "/kinect2/sd/camera_info", qos_profile_sensor_data)
        self.color_pub = self.create_publisher(Image, "/kinect2/qhd/image_color_rect", qos_profile_sensor_data)
        self.color_info_pub = self.create_publisher(CameraInfo, "/kinect2/qhd/camera_info", qos_profile_sensor_data)
        self.create_subscription(JointTrajectory, TRAJECTORY_TOPIC, self.on_trajectory, RELIABLE)
        self.create_subscription(Bool, GRIPPER_COMMAND_TOPIC, self.on_gripper_command, RELIABLE)
        self.create_service(Trigger, "/sim_cloth/reset", self.on_reset)

        self.fault: str | None = None
        self.frames_published = 0
        wall = time.monotonic()
        self._anchor = (wall, self.loop.time)   # (wall, sim) where the current pacing started
        self._was_busy = False
        self._last_state_sim = -float("inf")    # /joint_states + /clock: by sim time while moving ...
        self._last_state_wall = -float("inf")   # ... and by wall time while idle
        self._last_camera = (-float("inf"), -float("inf"))  # (wall, sim)
        self._last_particles = -float("inf")
        self._published_grip = None
        self.create_timer(_TIMER_PERIOD_S, self.run_once)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.publish_state()
        self.program_running_pub.publish(Bool(data=self.loop.program_running))
        self.get_logger().info(f"simulated cell up: {self.cell.sim.grid_shape[0]}x{self.cell.sim.grid_shape[1]} "
                               f"towel, seed {self.seed}, real_time_factor {self.real_time_factor or 'max'}")

    # --- commands ---------------------------------------------------------------------------------
    def on_trajectory(self, msg: JointTrajectory) -> None:
        times = [Duration.from_msg(p.time_from_start).nanoseconds * 1e-9 for p in msg.points]
        positions = [list(p.positions) for p in msg.points]
        with_velocities = bool(msg.points) and all(len(p.velocities) > 0 for p in msg.points)
        velocities = [list(p.velocities) for p in msg.points] if with_velocities else None
        start = Time.from_msg(msg.header.stamp).nanoseconds * 1e-9
        try:
            self.loop.follow(times, positions, velocities, msg.joint_names, start_time=start if start > 0 else None)
        except TrajectoryRejected as exc:
            self.get_logger().error(str(exc))   # the controller's own words
            return
        if msg.points:
            self.get_logger().debug(f"following a {len(msg.points)}-point trajectory of {times[-1]:.2f} s")

    def on_set_parameters(self, parameters) -> SetParametersResult:
        """``speed_scaling`` and ``program_running`` change the robot's state at once (ranges are
        enforced by their descriptors before this runs)."""
        for parameter in parameters:
            if parameter.name == "speed_scaling":
                self.loop.set_speed_scaling(parameter.value)
            elif parameter.name == "program_running":
                self.loop.program_running = bool(parameter.value)
                self.program_running_pub.publish(Bool(data=self.loop.program_running))
        return SetParametersResult(successful=True)

    def on_gripper_command(self, msg: Bool) -> None:
        self.loop.command_gripper(msg.data)
        self.publish_gripper()

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.loop.executing:
            response.success, response.message = False, "refused: a trajectory is executing (stop the arm first)"
            return response
        self.seed = self.get_parameter("seed").value
        try:
            self.cell.reset(self.seed)
        except SimulationUnstable as exc:
            response.success, response.message = False, f"the new towel from seed {self.seed} did not settle: {exc}"
            return response
        self.loop.stop()
        self.loop.joints = self.home.copy()
        self.loop.cloth_reset()
        self.fault = None
        self.publish_state()
        self.publish_gripper()
        self.publish_particles()
        response.success = True
        side_x, side_y = self.cell.sim.side_m  # drawn per reset (a new size rebuilt the scene and the Kinect)
        response.message = (f"new {side_x:.3f} x {side_y:.3f} m {self.cell.sim.grid_shape[0]}x"
                            f"{self.cell.sim.grid_shape[1]} towel from seed {self.seed}; gripper open, arm at home")
        return response

    # --- the loop ---------------------------------------------------------------------------------
    def run_once(self) -> None:
        """One timer tick: physics while something moves, the clock at wall speed otherwise."""
        if self.fault is not None:
            return
        wall = time.monotonic()
        busy = self.loop.busy
        if busy != self._was_busy:
            self._anchor, self._was_busy = (wall, self.loop.time), busy
        try:
            if busy:
                self._step_busy(wall)
            else:
                self._step_idle(wall)
        except SimulationUnstable as exc:
            self.loop.stop()
            self.fault = f"{exc}; call /sim_cloth/reset"
            self.get_logger().error(self.fault)
            return
        self.publish_gripper()
        if wall - self._last_particles >= self.particles_period:
            self._last_particles = wall
            self.publish_particles()
        if not self.loop.executing and wall - self._last_camera[0] >= self.camera_period:
            self.publish_camera()

    def _step_busy(self, wall: float) -> None:
        dt = self.cell.sim.timestep
        target = (self._anchor[1] + self.real_time_factor * (wall - self._anchor[0]) if self.real_time_factor
                  else None)
        while self.loop.busy and time.monotonic() - wall < _STEP_BUDGET_S:
            if target is not None and self.loop.time + dt > target + 1e-9:
                break
            self.loop.tick()
            if self.loop.time - self._last_state_sim >= self.joint_state_period - 1e-9:
                self._last_state_sim = self.loop.time
                self.publish_state()
            if self.camera_moving_period is not None and self.loop.executing \
                    and self.loop.time - self._last_camera[1] >= self.camera_moving_period:
                self.publish_camera()
            self.publish_gripper()

    def _step_idle(self, wall: float) -> None:
        # the clock follows the wall (at real_time_factor if set): whole timesteps, without physics
        # (RobotInTheLoop skips them while nothing moves)
        behind = self._anchor[1] + (self.real_time_factor or 1.0) * (wall - self._anchor[0]) - self.loop.time
        self.loop.tick(int(behind / self.cell.sim.timestep))
        if wall - self._last_state_wall >= self.idle_period:
            self._last_state_wall = wall
            self.publish_state()

    # --- publishing -------------------------------------------------------------------------------
    def header(self, frame_id: str) -> Header:
        return Header(stamp=Time(seconds=self.loop.time).to_msg(), frame_id=frame_id)

    def publish_state(self) -> None:
        """/clock and /joint_states at the loop's time."""
        self.clock_pub.publish(Clock(clock=Time(seconds=self.loop.time).to_msg()))
        self.joint_state_pub.publish(JointState(header=self.header(BASE_FRAME), name=list(UR_JOINT_NAMES),
                                                position=self.loop.joints.tolist(),
                                                velocity=self.loop.joint_velocities.tolist()))
        self.speed_scaling_pub.publish(Float64(data=100.0 * self.loop.speed_scaling))

    def publish_gripper(self) -> None:
        """/pge50/state on every change (a command is always followed by MOVING, then the result)."""
        if self.loop.gripper_state != self._published_grip:
            self._published_grip = self.loop.gripper_state
            self.gripper_pub.publish(UInt8(data=int(self.loop.gripper_state)))

    def publish_particles(self) -> None:
        self.particles_pub.publish(particles_to_cloud(self.cell.sim.particles(), self.header(BASE_FRAME)))

    def publish_camera(self) -> None:
        self._last_camera = (time.monotonic(), self.loop.time)
        depth_header = self.header(self.kinect_config.depth.frame_id)
        self.depth_pub.publish(numpy_to_image(self.cell.kinect.render_depth(), "16UC1", depth_header))
        self.depth_info_pub.publish(camera_info(self.kinect_config.depth, depth_header))
        if self.publish_color:
            color_header = self.header(self.kinect_config.color.frame_id)
            self.color_pub.publish(numpy_to_image(self.cell.kinect.render_color(), "bgr8", color_header))
            self.color_info_pub.publish(camera_info(self.kinect_config.color, color_header))
        self.frames_published += 1

    def destroy_node(self) -> None:
        self.cell.close()
        super().destroy_node()
