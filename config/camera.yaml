# The Kinect V2 over the towel workspace (sd depth 512x424 16UC1 mm, qhd colour 960x540), as kinect2_bridge publishes it.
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

# Depth errors, as the simulated Kinect adds them (seeded, so the same seed gives the same frames;
# SimKinect.reseed(seed, sigma_mm) changes seed and sigma per episode). The height mapper does not
# read this section: it estimates each frame's noise from the frame itself, as on the real sensor,
# whose sigma is not known exactly (a Kinect V2 at 0.9 m: about 1-3 mm, more at edges).
noise:
  sigma_mm: 1.0            # Gaussian, along the optical axis
  quantisation_mm: 1.0     # readings rounded to multiples of this (the image is integer mm anyway)
  missing_fraction: 0.005  # pixels reported as 0 at random
  min_range_m: 0.5         # outside the Kinect V2's working range it reports 0
  max_range_m: 4.5
  # Flying pixels: a time-of-flight pixel whose footprint straddles a depth edge mixes light from
  # both sides and reads a depth between them. Of the pixels whose 3x3 neighbourhood spans more
  # than flying_pixel_min_step_mm, this fraction reads near + w (far - near), w uniform in [0, 1]
  # (the real sensor shows such pixels along most edges, thinned by libfreenect2's edge filter).
  flying_pixel_fraction: 0.5
  flying_pixel_min_step_mm: 5.0
  seed: 0

# Depth -> height map + cloth mask (defnet_core.perception.HeightMapper): the highest point per
# 2.5 mm pixel, holes filled, a 5x5 median (the height map the models get is this filtered one,
# 0 off the cloth). Cloth: the filtered height above a threshold set from the frame's own noise
# (estimated from the map itself, not from the noise section), grown by hysteresis, its outline at
# the edges' half height, then an opening and small-blob / small-hole removal. Measured on the
# simulated cell: the flat towel's mask IoU >= 0.98 at sigma 1-3 mm with flying pixels; the
# thinnest layer masked whole is 4 mm at sigma 1-2 mm, 5 mm at 3 mm.
height_map:
  mask_threshold_m: 0.0055 # cloth in a clean (filtered, 0 off the cloth) height map: bare goal
                           # arrays, decoded sub-goals; also the cap of the frame threshold. Set it
                           # to about half a layer for a real towel of 3-5 mm (~2 mm)
  max_height_m: 0.25       # points higher than this (gripper, arm) are dropped
  max_fill_px: 2           # map holes within this many pixels of a reading are filled (lowest neighbour)
  median_px: 5             # median filter before thresholding: 1 (none), 3 or 5
  noise_sigmas: 5.0        # frame threshold in sigmas of the filtered map's noise (0.31 x the raw map's):
                           # 2 mm at sigma 1 mm (the floor), 3.1 mm at 2 mm, 4.5 mm at 3 mm
  grow_fraction: 0.5       # the mask grows from those seeds into pixels above this fraction of it
  min_threshold_m: 0.002   # floor: two 1 mm depth steps, and a table calibrated to ~1 mm stays out
  min_blob_px: 25          # cloth blobs and holes in the cloth below this many pixels are noise
