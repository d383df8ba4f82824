# The Kinect V2 over the towel workspace (REFERENCE.md, "Kinect V2"), as kinect2_bridge publishes it.
# Read by defnet_core.perception.KinectConfig; the simulated Kinect (sim_bridge.kinect) renders these
# streams, and the height mapper turns the depth stream into observations, sim and real alike.
# Optical frames (REP 103): z forward, x right, y down; pixel centres at integer (u, v) (camera_info).

# /kinect2/sd/image_depth_rect: 16UC1 millimetres, z-depth along the optical axis, 0 = no reading.
depth:
  frame_id: kinect2_ir_optical_frame
  intrinsics: {width: 512, height: 424, fx: 365.5, fy: 365.5, cx: 254.9, cy: 205.4}

# /kinect2/qhd/image_color_rect: bgr8. kinect2_bridge's qhd is the hd (1920x1080) calibration
# scaled by 0.5: hd fx = fy = 1081.4, cx = 959.5, cy = 539.5. The simulated colour camera shares the
# depth camera's optical centre and axes (its 5 cm baseline on the real sensor is not modelled).
color:
  frame_id: kinect2_rgb_optical_frame
  intrinsics: {width: 960, height: 540, fx: 540.7, fy: 540.7, cx: 479.75, cy: 269.75}

# Pose of the depth optical frame in base_link: 0.9 m above the table frame origin of
# workspace.yaml (0.45, 0, 0), looking straight down. The quaternion (x, y, z, w) is a half turn about
# base_link x: optical z = -z (down), x = +x, y = -y, so image columns run along table +x and rows
# along table -y, like the height map. On the real cell put the hand-eye calibration here.
mount:
  position_in_base: [0.45, 0.0, 0.9]
  quaternion_xyzw_in_base: [1.0, 0.0, 0.0, 0.0]

# Depth errors: added by the simulated Kinect (seeded, so the same seed gives the same frames) and
# used by the height mapper to set the cloth threshold above the table's noise.
noise:
  sigma_mm: 1.0            # Gaussian, along the optical axis
  quantisation_mm: 1.0     # readings rounded to multiples of this (the image is integer mm anyway)
  missing_fraction: 0.005  # pixels reported as 0 at random
  min_range_m: 0.5         # outside the Kinect V2's working range it reports 0
  max_range_m: 4.5
  seed: 0

height_map:
  mask_threshold_m: null   # null: 5 sigma + half a quantisation step above the table (5.5 mm here)
  max_height_m: 0.25       # points higher than this (gripper, arm) are dropped
  max_fill_px: 2           # map holes within this many pixels of a reading are filled (lowest neighbour)
