"""`defnet demo` (defnet_ros.demo): the graph brought up, a named goal published, /fold called, the
figures, the debug pictures and the true particle error written, the graph shut down, on a 9x9
towel with a tiny random model whose two-node roadmap is the start towel and the goal (so the plan
has one step; with min_action_px 0 and max_steps 1 the fold executes exactly one action)."""

import json

import cv2
import numpy as np
import pytest

from defnet_core.cli import main
from defnet_ros.demo import run_demo
from defnet_ros.testing import build_tiny_model
from sim_bridge.cell import SimCell
from sim_bridge.goals import GoalLibrary
from sim_bridge.oracle import make_goal_state, sim_config_for

GRID = 9
SEED = 1
GOAL = "corner_in"


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    config = sim_config_for(GRID)
    cell = SimCell(config, seed=SEED)
    try:
        start = cell.observe()
    finally:
        cell.close()
    goal = make_goal_state(GoalLibrary.load().get(GOAL), config)
    return build_tiny_model(tmp_path_factory.mktemp("model"), [start.height, goal.observation.height])


def test_the_demo_folds_through_the_graph_and_writes_its_figures(model_dir, tmp_path):
    lines = []
    # a random network's flow averages out over the mirror flips (models/flownet.py): this test is
    # about the graph, so the FAM reads the network's own flow
    figures = run_demo(model_dir, GOAL, seed=SEED, grid=GRID, out_dir=tmp_path, max_steps=1, say=lines.append,
                       params=["iim_coordinator:min_action_px:=0.0", "fam_proposer:flip_average:=false"])

    assert figures == json.loads((tmp_path / "demo.json").read_text())
    # one step allowed: the fold ends on max_steps, which is no success (the goal was not judged reached)
    assert not figures["success"], figures["answer"]
    assert figures["answer"].startswith("1 step(s), final IoU ") and "stopped: max_steps" in figures["answer"]
    assert len(figures["steps"]) == 1 and figures["steps"][0]["step"] == 1
    assert 0 < figures["steps"][0]["motion_s"] < figures["steps"][0]["step_s"] <= figures["fold_wall_s"]
    # the start towel is the flat 9x9 one, the goal a corner folded in: tens of millimetres apart
    assert 5.0 < figures["error_before_mm"] < 100.0 and np.isfinite(figures["error_after_mm"])
    # one picture at the step and one at the end: current | sub-goal | goal, 200 px each
    assert len(figures["debug_pictures"]) >= 2
    picture = cv2.imread(figures["debug_pictures"][-1])
    assert picture.shape == (200, 600, 3)
    assert any(line.startswith("  step 1: ") for line in lines)
    assert any("/fold answered failure" in line for line in lines)


def test_the_demo_verb_refuses_an_unknown_goal_and_a_folder_without_a_model(model_dir, tmp_path, capfd):
    # `defnet demo` runs `python -m defnet_ros.demo` in a process of its own: its stderr is the fd's
    assert main(["demo", "--model", str(model_dir), "--goal", "no_such_goal", "--out", str(tmp_path)]) == 2
    assert "no_such_goal" in capfd.readouterr().err
    assert main(["demo", "--model", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert f"model folder {str(tmp_path)!r} lacks vae.pt, flownet.pt, picknet.pt, lsr.npz" in capfd.readouterr().err


def test_the_demo_exits_0_on_every_iim_stop_and_1_on_a_failure():
    from defnet_ros.demo import fold_ran_to_an_iim_stop

    assert fold_ran_to_an_iim_stop("1 step(s), final IoU 0.952 to the goal, stopped: plan_empty (start node 4 is the goal node)")
    assert fold_ran_to_an_iim_stop("1 step(s), final IoU 0.887 to the goal, stopped: action_budget (the plan's 2 step(s) ...)")
    assert not fold_ran_to_an_iim_stop("0 step(s), final IoU 0.100 to the goal, stopped: driver_lost (ur5_driver left)")
    assert not fold_ran_to_an_iim_stop("refused: no goal")
