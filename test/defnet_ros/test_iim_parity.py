"""One seeded goal both ways on the simulated cell: what ``defnet eval`` runs (defnet_core.iim.run_iim
over the simulator) and ``/fold`` through the multi-process graph (sim_cloth, kinect_ingest,
fpm_planner, fam_proposer, ur5_driver, iim_coordinator, each in its own process). Both drive the
IIM's one implementation (defnet_core.iim.IIMRun), so they must stop for the same reason, with the
same detail, after the same actions.

Deterministic by construction: the same 9x9 towel and seed, brought to rest as sim_cloth brings it
(cell_at_rest), the same tiny model (a two-node roadmap, the start towel and the goal: the first
plan is one step, towards the goal image), the same policy settings (nodes.yaml's, with the
overrides below given to both), and a Kinect without noise, dropped or flying pixels (the shipped
cloth threshold kept), so every frame of the towel at rest is the same whichever frame the graph
plans from. With ``extra_actions`` 0 the fold's budget is its first plan's one step: after that
action the replan ends the fold (a one-step replan does not fit in the 0 actions left; an empty one
is plan_empty), so only the first action, made from the same start observation on both sides, is
compared; the second action would be made from the towel after a pick-and-place, which the arm
through the driver and the simulator's scripted grasp leave a little differently.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from defnet_core.config import load_yaml
from defnet_core.eval.runner import SimEnv
from defnet_core.iim import run_iim
from defnet_core.perception import KinectConfig
from defnet_core.policy import DeFNetPolicy, PolicyConfig
from defnet_core.robot import RobotConfig, Ur5Kinematics
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.bringup import NODES
from defnet_ros.conversions import pose_array_to_points
from defnet_ros.sim_graph import SimGraph
from defnet_ros.testing import build_tiny_model
from sim_bridge.cell import SimCell
from sim_bridge.goals import GoalLibrary
from sim_bridge.oracle import make_goal_state, sim_config_for
from sim_bridge.robot_loop import RobotInTheLoop

GRID = 9
SEED = 3
GOAL = "corner_in"
STARTUP_TIMEOUT_S = 90.0  # wall: six Python processes importing torch, MuJoCo, Pinocchio, rclpy on shared cores
FOLD_TIMEOUT_S = 120.0    # wall: one pick-and-place on the 9x9 towel and two plans
# the settings that differ from nodes.yaml, given to the graph's nodes and to run_iim's policy alike:
# every action is executed (the tiny random model's are a few millimetres), the budget is the first
# plan's steps, and the FAM reads the network's own flow (a random network's flow averages out over
# the mirror flips)
OVERRIDES = {"iim_coordinator": {"min_action_px": 0.0, "extra_actions": 0, "max_steps": 4},
             "fam_proposer": {"min_action_px": 0.0, "flip_average": False}}


def node_settings(node: str) -> dict:
    return {**load_yaml("nodes.yaml")[node]["ros__parameters"], **OVERRIDES.get(node, {})}


def policy_config(kinect: KinectConfig) -> PolicyConfig:
    """The graph's policy settings as one PolicyConfig: the planner's, the proposer's, the coordinator's."""
    planner, proposer, coordinator = (node_settings(n) for n in ("fpm_planner", "fam_proposer", "iim_coordinator"))
    assert proposer["min_action_px"] == coordinator["min_action_px"]  # one threshold in run_iim's policy
    return PolicyConfig(seed=planner["seed"], sharpen_subgoals_m=planner["sharpen_subgoals_m"],
                        keep_plan=planner["keep_plan"], place_radius_px=proposer["place_radius_px"],
                        flip_average=proposer["flip_average"], skip_reached_subgoals=proposer["skip_reached_subgoals"],
                        goal_place=proposer["goal_place"], min_action_px=coordinator["min_action_px"],
                        max_steps=coordinator["max_steps"], extra_actions=coordinator["extra_actions"],
                        mask_threshold_m=kinect.mask_threshold_m)


def write_configs(folder: Path) -> tuple[Path, Path, Path]:
    """sim.yaml with a 9x9 towel a grasp reaches from any cloth pixel (vertices 37.5 mm apart, 30 mm
    grasp radius); camera.yaml and sim.yaml without depth noise, dropped or flying pixels, with the
    shipped cloth threshold (null there means one above the noise); robot.yaml whose driver waits 3 s for a joint state
    mid-motion (two shared cores can starve its callbacks for over a second)."""
    sim = load_yaml("sim.yaml")
    sim["cloth"].update(vertices_x=GRID, vertices_y=GRID)
    sim["gripper"]["grasp_radius_m"] = 0.03
    if "sensor" in sim:  # no depth noise sigma drawn per towel either
        sim["sensor"]["depth_sigma_mm"] = None
    camera = load_yaml("camera.yaml")
    camera["height_map"]["mask_threshold_m"] = KinectConfig.load().mask_threshold_m
    noise = camera["noise"]
    noise.update(sigma_mm=0.0, missing_fraction=0.0)
    if "flying_pixel_fraction" in noise:  # nor mixed depths at the towel's edges
        noise["flying_pixel_fraction"] = 0.0
    robot = load_yaml("robot.yaml")
    robot["topic_backend"]["joint_state_timeout_s"] = 3.0
    paths = folder / "sim_9x9.yaml", folder / "camera_noise_free.yaml", folder / "robot_patient.yaml"
    for path, config in zip(paths, (sim, camera, robot)):
        path.write_text(yaml.safe_dump(config))
    return paths


def cell_at_rest(sim_config, kinect: KinectConfig) -> SimCell:
    """The towel of SEED as sim_cloth starts it: the cell, then the arm at home and the physics run
    until the towel is quiet (RobotInTheLoop's start), which moves it by a fraction of a millimetre."""
    cell = SimCell(sim_config, kinect, seed=SEED)
    robot = RobotConfig.load()
    kinematics = Ur5Kinematics(robot.kinematics, robot.ik, robot.limits.position_min, robot.limits.position_max)
    RobotInTheLoop(cell.sim, kinematics, np.array(robot.motion.home_joints)).run_until_idle()
    return cell


@pytest.fixture(scope="module")
def cell_setup(tmp_path_factory):
    """The configs, the start observation and the goal, and the tiny model over them."""
    folder = tmp_path_factory.mktemp("parity")
    sim_path, camera_path, robot_path = write_configs(folder)
    sim_config, kinect = sim_config_for(GRID, sim_path), KinectConfig.load(camera_path)
    goal = make_goal_state(GoalLibrary.load().get(GOAL), sim_config).observation.height
    cell = cell_at_rest(sim_config, kinect)
    try:
        start = cell.observe().height
    finally:
        cell.close()
    model_dir = build_tiny_model(folder / "model", [start, goal])
    return dict(folder=folder, sim_path=sim_path, camera_path=camera_path, robot_path=robot_path,
                sim_config=sim_config, kinect=kinect, goal=goal, model_dir=model_dir)


def run_in_the_simulator(setup) -> tuple[str, str, np.ndarray]:
    """``defnet eval``'s loop: (stop reason, detail, (n, 2, 2) actions' [pick, place] pixels)."""
    policy = DeFNetPolicy.load(setup["model_dir"], policy_config(setup["kinect"]), WorkspaceConfig.load())
    cell = cell_at_rest(setup["sim_config"], setup["kinect"])
    try:
        episode = run_iim(policy, SimEnv(cell), setup["goal"])
    finally:
        cell.close()
    pixels = np.array([[a.pick_uv, a.place_uv] for a in episode.actions]).reshape(-1, 2, 2)
    return episode.stop_reason, episode.stop_detail, pixels


def fold_on_the_graph(setup) -> tuple[str, str, np.ndarray]:
    """``/fold``: (stop reason, detail, (n, 2, 2) the driver's requests as [pick, place] pixels)."""
    camera = str(setup["camera_path"])
    params = [f"sim_cloth:sim_file:={setup['sim_path']}", f"sim_cloth:seed:={SEED}", "sim_cloth:publish_color:=false",
              "sim_cloth:camera_rate_hz:=2.0", f"ur5_driver:robot_file:={setup['robot_path']}",
              *(f"{node}:camera_file:={camera}" for node in NODES),
              *(f"{node}:{name}:={str(value).lower() if isinstance(value, bool) else value}"
                for node, values in OVERRIDES.items() for name, value in values.items())]
    graph = None
    try:
        graph = SimGraph(setup["model_dir"], setup["folder"] / "graph.log", GRID, params=params)
        graph.wait_ready(STARTUP_TIMEOUT_S)
        graph.wait_settled()
        graph.set_goal(setup["goal"])
        answer = graph.fold(FOLD_TIMEOUT_S)
        match = re.fullmatch(r"(\d+) step\(s\), final IoU \d\.\d{3} to the goal, stopped: (\w+) \((.*)\)",
                             answer.message)
        assert match and answer.success == (match[2] == "plan_empty"), answer.message  # success: goal reached
        workspace = WorkspaceConfig.load()
        pixels = np.array([workspace.table_to_pixel(workspace.base_to_table(pose_array_to_points(r))[:, :2])
                           for r in graph.requests]).reshape(-1, 2, 2)
        assert int(match[1]) == len(pixels)
        return match[2], match[3], pixels
    finally:
        if graph is not None:
            graph.close()


def test_defnet_eval_and_fold_on_the_graph_stop_alike_after_the_same_actions(cell_setup):
    reason, detail, actions = run_in_the_simulator(cell_setup)
    graph_reason, graph_detail, graph_actions = fold_on_the_graph(cell_setup)

    print(f"run_iim: {reason} ({detail}), actions {actions.tolist()}; /fold: {graph_reason} ({graph_detail}), "
          f"actions {graph_actions.tolist()}")
    assert len(actions) == 1  # the first plan's one step; the budget then ends the fold
    assert (graph_reason, graph_detail) == (reason, detail)
    assert graph_actions.shape == actions.shape
    np.testing.assert_allclose(graph_actions, actions, atol=1.0)
