# The simulated cloth cell (sim_bridge/cloth.py). Lengths in metres, in the table frame of
# workspace.yaml unless said otherwise. A range [low, high] is drawn uniformly at every reset(seed);
# a range of width 0 (low == high) is no randomisation.
cloth:
  side_x_m: 0.30            # towel side along table +x in the start pose (s of goals.yaml)
  side_y_m: 0.30            # towel side along table +y (t); a rectangle when different
  vertices_x: 25            # grid vertices along each side
  vertices_y: 25
  particle_radius_m: 0.004  # contact radius; one layer of towel is two radii thick
  mass_kg: [0.08, 0.12]     # whole towel
  friction: [0.8, 1.2]      # sliding friction, towel-towel and towel-table
  edge_damping: [0.0, 0.002]  # N s/m along each edge
  air_drag: 0.002           # N s/m per vertex (terminal speed of a falling towel ~0.8 m/s)
  start_offset_m: 0.02      # start centre drawn in [-a, a]^2 around the ROI centre
  start_yaw_rad: 0.1        # start yaw drawn in [-a, a]
  rgba: [0.2, 0.45, 0.8, 1.0]
physics:
  timestep_s: 0.008         # 8 ms keeps the layering (REFERENCE.md: 10 ms let 5 % pass through)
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
