# The UR5 + DH-Robotics PGE-50-26 cell (defnet_core/robot/config.py documents every field).
# Every position and box is in the UR5's base_link frame; the controller's / RTDE `base` frame is
# base_link rotated pi about z, i.e. (-x, -y, z). Joint vectors are in the UR driver's order:
# shoulder_pan, shoulder_lift, elbow, wrist_1, wrist_2, wrist_3 (radians).
kinematics:
  urdf: ur5.urdf                    # config/ur5.urdf, from example-robot-data (meshes not needed)
  flange_frame: tool0
  tcp_offset_in_flange: [0.0, 0.0, 0.15]   # fingertip centre of the PGE-50-26 along the flange normal
  gripper_yaw_on_flange: 0.0        # rad about tool0 z; 0 = the jaws close along tool0 y
ik:
  max_iterations: 100
  tolerance: 1.0e-7                 # |log6| residual, m / rad
  damping_weight: 1.0e-2            # Levenberg-Marquardt lambda = w |e|^2 + lambda_min
  damping_min: 1.0e-9
limits:
  position_min: [-6.2832, -6.2832, -3.1416, -6.2832, -6.2832, -6.2832]
  position_max: [6.2832, 6.2832, 3.1416, 6.2832, 6.2832, 6.2832]
  velocity_max: [1.5, 1.5, 1.5, 2.0, 2.0, 2.0]         # rad/s: every sampled trajectory is checked
  acceleration_max: [3.0, 3.0, 3.0, 4.0, 4.0, 4.0]     # rad/s^2
  jerk_max: [20.0, 20.0, 20.0, 30.0, 30.0, 30.0]       # rad/s^3
motion:
  # TCP 0.35 m above the table centre (base_link 0.45, 0, 0.35), pointing down, elbow up.
  home_joints: [-0.245, -1.6744, 1.4939, -1.3903, -1.5708, -0.245]
  approach_height_m: 0.08           # the descent to grasp / place starts this far above the point
  lift_height_m: 0.10               # the highest lift of the held towel (a fold lifts at most half its length)
  transit_velocity_fraction: 0.8    # joint moves (without the towel) at this fraction of velocity_max
  cartesian_speed_m_s: 0.25         # straight TCP lines: descents, lifts and the carry
  cartesian_acceleration_m_s2: 1.0
  cartesian_jerk_m_s3: 10.0
  sample_rate_hz: 125.0
safety:
  workspace_min: [0.10, -0.45, -0.01]
  workspace_max: [0.85, 0.45, 0.60]
  min_tcp_height_above_table_m: 0.002
topic_backend:
  goal_tolerance_rad: 0.01
  goal_time_margin_s: 2.0
  joint_state_timeout_s: 0.5        # on the node's clock (sim time when use_sim_time)
  joint_state_wall_timeout_s: 10.0  # on the wall clock: a simulator whose /clock froze
  poll_period_s: 0.01
  # The stop: one point at the measured joints, zero velocity, time_from_start
  # max(stop_time_min_s, 4 |v| / stop_deceleration_rad_s2), |v| the fastest joint's measured speed
  # (the controller's cubic from (q, v) to (q, 0) decelerates at most 4 |v| / T): 0.48 s from the
  # 1.2 rad/s transit speed, 0.1 s at rest.
  stop_deceleration_rad_s2: 10.0
  stop_time_min_s: 0.1
  min_speed_scaling: 0.1            # deadlines stretch with the speed scaling down to this (10x)
  require_program_running: true     # refuse / stop motions unless robot_program_running is true
rtde_backend:
  host: 192.168.1.102
  rate_hz: 125.0                    # CB3 UR5
  lookahead_time_s: 0.1
  gain: 300.0
  goal_tolerance_rad: 0.01
  goal_time_margin_s: 2.0
  stop_deceleration_rad_s2: 10.0    # servoStop(a): the leading joint's deceleration
gripper:
  port: /dev/ttyUSB0                # or tcp://host:port: RTU frames over TCP (an RS-485 to Ethernet converter)
  baudrate: 115200
  unit_id: 1
  open_position: 1000
  closed_position: 0
  force_percent: 30
  speed_percent: 50
  timeout_s: 3.0
  response_timeout_s: 0.3
  poll_period_s: 0.02
