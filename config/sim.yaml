# The simulated cloth cell (sim_bridge/cloth.py). Lengths in metres, in the table frame of
# workspace.yaml unless said otherwise. A range [low, high] is drawn uniformly at every reset(seed);
# a range of width 0 (low == high) is no randomisation. These are the ranges `defnet generate`'s
# episodes draw; evaluation-like runs (defnet eval, sim-fold, the demo, the sim_cloth node) apply
# `trials` below. The nominal towel (goal states) has every range at its midpoint.
cloth:
  side_x_m: [0.25, 0.40]    # towel side along table +x in the start pose (s of goals.yaml); one number = fixed
  side_y_m: [0.25, 0.40]    # towel side along table +y (t); a size other than the last reset's rebuilds the scene
  max_aspect_ratio: 1.5     # the sides are drawn so that max(x, y) / min(x, y) <= this
  vertices_x: 25            # grid vertices along each side
  vertices_y: 25
  particle_radius_m: 0.004  # contact radius; one layer of towel is two radii thick
  mass_kg: [0.08, 0.12]     # whole towel
  friction: [0.8, 1.2]      # sliding friction, towel-towel and towel-table
  edge_damping: [0.0, 0.002]  # N s/m along each edge
  air_drag: 0.002           # N s/m per vertex (terminal speed of a falling towel ~0.8 m/s)
  start_offset_m: 0.02      # start centre drawn in [-a, a]^2 around the ROI centre
  start_yaw_rad: 0.3        # start yaw drawn in [-a, a]
  rgba: [0.2, 0.45, 0.8, 1.0]
sensor:
  depth_sigma_mm: [1.0, 3.0]  # the simulated Kinect's depth noise sigma per reset; null: camera.yaml's
trials:                     # evaluation-like runs (sim_bridge.oracle.sim_config_for) instead of the above
  side_x_m: 0.30            # the trials' towel (the paper's 0.30 m square); null: drawn from cloth's range
  side_y_m: 0.30            # (`defnet eval --towel 0.35` or `--towel 0.30x0.40` for another towel)
  start_yaw_rad: null       # start yaw drawn in [-a, a]; null: cloth's
physics:
  timestep_s: 0.008         # 8 ms keeps the layering (at 10 ms 5 % of a folded top layer passed through)
  solver_iterations: 50     # Newton; converges in 2-6 (capping it at 3 made settling slower)
  solver_tolerance: 1.0e-8
  max_vertex_speed_m_s: 20.0  # a faster vertex means the simulation went unstable: an error
  table_half_extent_m: 1.0
gripper:
  grasp_radius_m: 0.015     # closing grasps the nearest vertex within this distance of the TCP
  lift_height_m: 0.075      # height of the fold arc (at most half the pick-place distance)
  speed_m_s: 1.0            # along the fold arc, jerk-limited (ruckig)
  acceleration_m_s2: 8.0
  jerk_m_s3: 80.0
  release_clearance_m: 0.002  # the held vertex is let go this far above where it will rest
  quiet_speed_m_s: 0.05     # settled once every vertex is slower than this ...
  quiet_duration_s: 0.05    # ... for this long,
  settle_max_s: 1.0         # or after this long at most
