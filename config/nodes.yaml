# Parameters of the ROS 2 nodes (ROS params-file format: one top-level section per node). Pass with
# `--ros-args --params-file config/nodes.yaml`; the values here are also the nodes' defaults. Every
# parameter is declared with a description and range (see each node's module docstring for its
# topics). File names are looked up in config/ (defnet_core.config.resolve_config_path).
# On a running graph `ros2 param set` applies a parameter of kinect_ingest, fpm_planner, fam_proposer
# and iim_coordinator at once (a model parameter reloads the model, used from the end of a running
# fold on; a folder that does not load is refused with the reason); the ones marked read-only are
# refused: restart the node with the new value.

sim_cloth:                      # sim_bridge/ros_node.py: the simulated cell standing in for the drivers
  ros__parameters:
    use_sim_time: false         # must stay false: sim_cloth publishes /clock
    grid: 0                     # towel vertices per side; 0 = sim_file's (25)
    seed: 0                     # the first towel, and every /sim_cloth/reset (set it, then call reset)
    sim_file: sim.yaml
    camera_file: camera.yaml
    workspace_file: workspace.yaml
    robot_file: robot.yaml      # kinematics + TCP offset: the sim gripper is put at FK(joints)
    real_time_factor: 0.0       # sim s per wall s (idle: 0 = 1); while something moves 0 = as fast as the CPU allows
    joint_state_rate_hz: 125.0  # /joint_states and /clock, per sim second while moving
    idle_rate_hz: 50.0          # /joint_states and /clock, per wall second while nothing moves
    camera_rate_hz: 5.0         # Kinect frames per wall second while the arm is still
    camera_moving_rate_hz: 0.0  # Kinect frames per sim second while the arm moves (0 = none)
    publish_color: true         # also render /kinect2/qhd/image_color_rect (the dearer render)
    particles_rate_hz: 5.0      # /sim/particles per wall second
    gripper_motion_s: 0.5       # sim s from a gripper command to its settled state
    speed_scaling: 1.0          # the pendant's speed slider (0-1; published in percent as ur_robot_driver does)
    program_running: true       # the External Control program runs (false: the arm stands still)

ur5_driver:                     # defnet_ros/ur5_driver.py: pick-and-place requests -> arm + gripper
  ros__parameters:
    use_sim_time: false         # true on the simulated cell (every wait then runs on /clock)
    backend: topic              # topic (trajectory controller + /joint_states) or rtde (ur_rtde servoJ)
    gripper: topic              # topic (/pge50/command, /pge50/state) or modbus (PGE-50-26 over RS-485)
    robot_file: robot.yaml      # limits, TCP offset, motion, safety box, back-end and gripper settings
    workspace_file: workspace.yaml
    camera_file: camera.yaml    # the Kinect's mount, for requests in its optical frame
    gripper_timeout_s: 3.0      # topic gripper: a command must settle within this (node clock)
    diagnostics_period_s: 1.0   # /diagnostics, wall time

kinect_ingest:                  # defnet_ros/kinect_ingest.py: Kinect depth -> /defnet/observation (+ mask)
  ros__parameters:
    use_sim_time: false         # true on the simulated cell: frames carry sim-time stamps
    workspace_file: workspace.yaml  # read-only
    camera_file: camera.yaml    # read-only; intrinsics until camera_info arrives, the mount in base_link, noise
    max_frame_age_s: 1.0        # older depth frames are dropped (node clock)
    warning_period_s: 5.0       # at most one warning per drop reason per period

fpm_planner:                    # defnet_ros/fpm_planner.py: observation + goal -> /defnet/subgoal (the plan's sub-goals, stacked), /defnet/plan_info
  ros__parameters:
    use_sim_time: false         # true on the simulated cell (stamps are then sim time)
    model_dir: ""               # model folder (vae.pt, flownet.pt, picknet.pt, lsr.npz); "" = models/default; set: reloaded
    device: cpu                 # cpu or cuda[:N]
    torch_threads: 1            # CPU threads for inference (the graph's six processes share the cores)
    seed: 0                     # draw among the shortest paths
    sharpen_subgoals_m: 0.003   # FPM: a decoded sub-goal takes the observation's, else the goal's, height within this (0: as decoded)
    keep_plan: true             # IIM: after an action, a replan longer than the rest of its plan gives way to the rest (false: every replan)
    buffer_size: 10             # plans and action infos kept by stamp, for the coordinator's /defnet/fold_step
    workspace_file: workspace.yaml  # read-only
    camera_file: camera.yaml    # read-only
    publish_plan_image: true    # /defnet/plan_image: current | sub-goal | goal

fam_proposer:                   # defnet_ros/fam_proposer.py: observation + sub-goals -> /defnet/action (base_link)
  ros__parameters:
    use_sim_time: false
    model_dir: ""               # the same model folder as fpm_planner's ("" = models/default)
    device: cpu
    torch_threads: 1
    workspace_file: workspace.yaml  # read-only
    camera_file: camera.yaml    # read-only
    place_radius_px: 4.0        # FAM: place = pick + the largest flow within this of the pick (0: at the pick, FabricFlowNet's)
    flip_average: true          # FAM: FlowNet averaged over the image's mirror flips (false: the network's own flow)
    skip_reached_subgoals: true # FAM: act towards the plan's first sub-goal the towel has not reached (false: the first)
    goal_place: true            # FAM: a fold the goal image shows left alone is placed by the goal's flow at its pick
    min_action_px: 10.0         # FAM: a sub-goal it moves the towel less than this for is reached; = iim_coordinator's
    layer_thickness_m: 0.008    # place height = surface under it + one layer (sim.yaml: two particle radii)
    buffer_size: 10             # observations (and unmatched sub-goals) kept by stamp

iim_coordinator:                # defnet_ros/iim_coordinator.py: /fold, /fold_cancel, /defnet/status, /defnet/debug_image
  ros__parameters:
    use_sim_time: false
    max_steps: 8                # IIM: most pick-and-places per fold (twice the largest goal tier)
    extra_actions: 1            # IIM: a fold takes at most its first plan's steps + this many actions (a replan past them only if it fits)
    min_action_px: 10.0         # IIM: a shorter action ends the fold (observation px, 2.5 mm each; FabricFlowNet's 10)
    settle_s: 0.5               # an observation is fresh when stamped this long after the arm is home
    plan_timeout_s: 20.0        # node clock: plan info and action for a fresh observation
    motion_timeout_s: 120.0     # node clock: the driver's result of one pick-and-place
    wall_guard_s: 600.0         # wall clock: no wait lasts longer, whatever /clock does
    clock_timeout_s: 5.0        # use_sim_time: a fold ends (clock_frozen) when /clock stands still this long in wall time
    status_period_s: 1.0        # /defnet/status, wall time; read-only
    publish_debug_image: true
    workspace_file: workspace.yaml  # read-only
    camera_file: camera.yaml    # read-only; Kinect depth goals are made into height maps with its intrinsics and mount
