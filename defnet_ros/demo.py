"""The main job (``make demo`` = ``defnet demo``): the whole graph folds a towel on the simulated cell.

It brings the six nodes up (sim_bridge's cell as ``sim_cloth``, each node in its own process, a ROS
domain of its own, localhost only), makes the named goal's height map from the goal library (its
folds executed by the oracle from the demo's own start towel, the ``seed``'s: the paper's protocol,
a goal of the same towel in the same place, defnet eval's ``same_start``), publishes it on
``/defnet/goal_image``, calls ``/fold``, and prints the coordinator's status as it changes and the
timing of every step. At the end: /fold's answer, the true mean particle distance to the goal
state before and after (from ``/sim/particles``), the debug pictures of every step as PNG files
and a ``demo.json`` with the figures; then it shuts the graph down.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

import cv2

from defnet_core.config import load_yaml
from defnet_core.metrics import mean_particle_distance_mm
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.conversions import image_to_numpy
from defnet_ros.sim_graph import GraphError, SimGraph
from sim_bridge.goals import GoalLibrary
from sim_bridge.cell import SimCell
from sim_bridge.oracle import execute_goal, sim_config_for

STARTUP_TIMEOUT_S = 180.0  # wall: six processes importing torch, MuJoCo, Pinocchio and rclpy on two cores
STEP_TIMEOUT_S = 240.0     # wall, per allowed step: one pick-and-place of the 25x25 towel and its plan


def run_demo(model_dir, goal_name: str = "diagonal_triangle", goals_file="goals.yaml", seed: int = 1,
             grid: int | None = None, out_dir="out/demo", max_steps: int | None = None, say=print,
             params: list[str] = ()) -> dict:
    """Fold ``goal_name`` through the graph; returns the figures written to ``<out_dir>/demo.json``.
    ``params``: more NODE:NAME:=VALUE overrides for bringup.
    Raises GraphError when a node dies or a wait times out (the message ends with the nodes' log)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    goal = GoalLibrary.load(goals_file).get(goal_name)
    sim_config = sim_config_for(grid)
    say(f"demo: goal {goal.name!r} (tier {goal.tier}): making its height map from the start towel of seed {seed}")
    cell = SimCell(sim_config, seed=seed)  # the towel sim_cloth starts from with the same seed
    try:
        goal_state = execute_goal(cell, goal).final
    finally:
        cell.close()
    workspace = WorkspaceConfig.load()
    goal_particles = workspace.table_to_base(goal_state.particles)  # /sim/particles is in base_link
    params = [f"sim_cloth:seed:={seed}", "sim_cloth:publish_color:=false", *params]
    if max_steps is not None:
        params.append(f"iim_coordinator:max_steps:={max_steps}")
    steps_allowed = max_steps or load_yaml("nodes.yaml")["iim_coordinator"]["ros__parameters"]["max_steps"]

    started = time.monotonic()
    graph = SimGraph(model_dir, out / "graph.log", sim_config.cloth.vertices_x, params=params)
    say(f"demo: starting the graph on ROS domain {graph.domain_id} (nodes' output: {out / 'graph.log'})")
    try:
        graph.wait_ready(STARTUP_TIMEOUT_S)
        graph.wait_settled()
        up_s = time.monotonic() - started
        say(f"demo: the six nodes are up ({up_s:.1f} s)")
        before = graph.fresh_particles()
        graph.set_goal(goal_state.observation.height)
        error_before = mean_particle_distance_mm(before, goal_particles)
        say(f"demo: goal published on /defnet/goal_image; start towel {error_before:.1f} mm from the goal; "
            "calling /fold")

        shown = {"status": None, "timings": 0}

        def progress():
            if graph.statuses and graph.statuses[-1] != shown["status"]:
                shown["status"] = graph.statuses[-1]
                say(f"  status: {shown['status']}")
            for timing in graph.timings[shown["timings"]:]:
                say(f"  step {timing.step}: {timing.step_s:.1f} s (fresh frame {timing.observation_s:.2f} s, "
                    f"plan + action {timing.planning_s:.3f} s, arm {timing.motion_s:.1f} s)")
            shown["timings"] = len(graph.timings)

        fold_started = time.monotonic()
        answer = graph.fold(STEP_TIMEOUT_S * steps_allowed, on_spin=progress)
        fold_s = time.monotonic() - fold_started
        progress()
        graph.wait_settled()
        after = graph.fresh_particles()
        # the last debug picture is published as the fold ends: give it a moment to arrive
        graph.spin_until(lambda: len(graph.debug_images) > len(graph.timings), 5.0, "the final debug picture")
    finally:
        graph.close()

    pictures = []
    for i, image in enumerate(graph.debug_images):
        path = out / f"debug_{i:02d}.png"
        cv2.imwrite(str(path), image_to_numpy(image, ("bgr8",)))
        pictures.append(str(path))
    figures = {
        "goal": goal.name, "tier": goal.tier, "seed": seed, "grid": sim_config.cloth.vertices_x,
        "model_dir": str(model_dir),
        "success": bool(answer.success), "answer": answer.message,
        "error_before_mm": error_before, "error_after_mm": mean_particle_distance_mm(after, goal_particles),
        "fold_wall_s": fold_s, "startup_wall_s": up_s,
        "steps": [t.__dict__ for t in graph.timings], "debug_pictures": pictures,
    }
    (out / "demo.json").write_text(json.dumps(figures, indent=2))
    say(f"demo: /fold answered {'success' if answer.success else 'failure'}: {answer.message}")
    say(f"demo: true mean particle distance to the goal {figures['error_before_mm']:.1f} mm -> "
        f"{figures['error_after_mm']:.1f} mm; fold wall time {fold_s:.1f} s; "
        f"{len(pictures)} debug picture(s) and demo.json in {out}")
    return figures


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="defnet demo", description="the main job: fold a goal through the whole "
                                     "graph on the simulated cell")
    parser.add_argument("--goal", default="diagonal_triangle", help="goal name (default: diagonal_triangle)")
    parser.add_argument("--goals", default="goals.yaml", help="goal file (default: the shipped config/goals.yaml)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the simulated towel's start and physics")
    parser.add_argument("--grid", type=int, default=None, help="cloth vertices per side (default: config/sim.yaml)")
    parser.add_argument("--out", default="out/demo", help="folder for the pictures and demo.json")
    parser.add_argument("--model", default=None, help="model folder (default: the shipped models/default)")
    parser.add_argument("--max-steps", type=int, default=None, help="IIM: most pick-and-places "
                        "(default: config/nodes.yaml's)")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    """``defnet demo`` = ``python -m defnet_ros.demo`` (the defnet CLI runs this module: defnet_core
    itself never imports rclpy)."""
    args = parse_args(argv)
    from defnet_core.config import ConfigError, default_model_dir
    from defnet_core.lsr import RoadmapFileError
    from defnet_core.models.checkpoint import CheckpointError
    from defnet_core.policy import DeFNetPolicy, PolicyModelError

    model_dir = Path(args.model) if args.model else default_model_dir()
    try:  # here, not in two nodes' logs: a missing or mismatched part is named before anything starts
        DeFNetPolicy.load(model_dir)
    except (PolicyModelError, CheckpointError, RoadmapFileError) as exc:
        print(f"defnet demo: {exc}", file=sys.stderr)
        return 2
    try:
        figures = run_demo(model_dir, args.goal, args.goals, args.seed, args.grid, args.out, args.max_steps)
    except ConfigError as exc:  # an unknown goal, a bad goals file
        print(f"defnet demo: {exc}", file=sys.stderr)
        return 2
    except GraphError as exc:
        print(f"defnet demo: {exc}", file=sys.stderr)
        return 1
    return 0 if fold_ran_to_an_iim_stop(figures["answer"]) else 1


def fold_ran_to_an_iim_stop(answer: str) -> bool:
    """Whether /fold's answer ends on one of the IIM's own stops (defnet_core.iim.IIM_STOPS): the fold
    ran to its end, reached the goal or not (its ``success``), as opposed to a driver fault, a
    timeout or a cancel. The demo's exit code is 0 then: the job ran and reported what it did."""
    from defnet_core.iim import IIM_STOPS

    match = re.search(r"stopped: ([a-z_]+)", answer)
    return match is not None and match.group(1) in IIM_STOPS


if __name__ == "__main__":
    sys.exit(main())
