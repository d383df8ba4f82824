"""The oracle folder on a small towel: it folds the right material point to the right place."""


import numpy as np
import pytest

from defnet_core.cli import main as defnet
from sim_bridge.cell import SimCell, nominal_config
from sim_bridge.goals import Fold, Goal
from sim_bridge.oracle import execute_goal, fold_action, make_goal_state, sim_config_for

GRID = 9


@pytest.fixture(scope="module")
def cell():
    cell = SimCell(nominal_config(sim_config_for(GRID)), seed=0)
    yield cell
    cell.close()


def test_nominal_config_has_no_randomisation():
    cloth = nominal_config(sim_config_for(GRID)).cloth
    assert cloth.start_offset_m == 0.0 and cloth.start_yaw_rad == 0.0
    assert cloth.mass_kg[0] == cloth.mass_kg[1] == pytest.approx(0.10)
    # the trials' towel of the shipped sim.yaml: the 0.30 m square; the noise sigma range's midpoint 2 mm
    assert cloth.side_x_m == cloth.side_y_m == pytest.approx((0.30, 0.30))
    assert nominal_config(sim_config_for(GRID)).sensor.depth_sigma_mm == (2.0, 2.0)


def test_trials_fold_one_towel_size_and_training_draws_every_range():
    trials, training = sim_config_for(GRID), sim_config_for(GRID, training=True)
    assert trials.cloth.side_x_m == trials.cloth.side_y_m == (0.30, 0.30)
    assert trials.cloth.start_yaw_rad == training.cloth.start_yaw_rad == 0.3
    assert training.cloth.side_x_m == (0.25, 0.40) and trials.sensor == training.sensor
    rectangle = sim_config_for(GRID, towel=(0.30, 0.40)).cloth  # defnet eval --towel 0.30x0.40
    assert (rectangle.side_x_m, rectangle.side_y_m) == ((0.30, 0.30), (0.40, 0.40))


def test_a_fixed_rectangle_in_sim_yaml_evaluates_on_that_towel(tmp_path):
    path = tmp_path / "sim.yaml"
    path.write_text("cloth:\n  side_x_m: 0.30\n  side_y_m: 0.40\n  vertices_x: 7\n  vertices_y: 7\n")
    config = sim_config_for(None, path)
    goal = Goal(name="corner_in", tier=1, folds=(Fold(pick=(0.0, 0.0), place=(0.5, 0.5)),))
    state = make_goal_state(goal, config)
    # the nominal 0.30 x 0.40 towel centred on the table: the corner folded in lies near the centre
    assert state.particles.shape == (49, 3) and np.linalg.norm(state.particles[0, :2]) < 0.03
    cell = SimCell(config, seed=1)
    try:
        model = cell.sim.model
        for seed in (2, 3):
            cell.reset(seed)
            assert cell.sim.side_m == (0.30, 0.40) and cell.sim.model is model   # never rebuilt
        assert execute_goal(cell, goal).final.observation.mask.any()
    finally:
        cell.close()


def test_a_cell_of_drawn_sizes_rebuilds_its_kinect_and_draws_the_noise(tmp_path):
    cell = SimCell(sim_config_for(5, training=True), seed=0)
    try:
        sides, kinect = cell.sim.side_m, cell.kinect
        cell.reset(1)
        assert cell.sim.side_m != sides and cell.kinect is not kinect and cell.sim.builds == 2
        assert cell.kinect.model is cell.sim.model
        assert 1.0 <= cell.depth_sigma_mm <= 3.0 and cell.kinect.config.noise.sigma_mm == cell.depth_sigma_mm
        first = cell.observe().height
        cell.reset(1)                                       # the same seed: the same towel and noise
        assert cell.sim.builds == 2
        np.testing.assert_array_equal(cell.observe().height, first)
        sigmas = set()
        for seed in range(2, 6):
            cell.reset(seed)
            sigmas.add(round(cell.depth_sigma_mm, 6))
            # the oracle folds the drawn towel: its corner's grasp point is that towel's corner
            pick, _ = fold_action(cell.sim, Fold(pick=(1.0, 1.0), place=(0.5, 0.5)))
            np.testing.assert_allclose(pick, cell.sim.start_pose_xy((1.0, 1.0)), atol=2e-3)
        assert len(sigmas) == 4
    finally:
        cell.close()


def test_fold_action_of_a_corner_on_the_nominal_towel(cell):
    pick, place = fold_action(cell.sim, Fold(pick=(0.0, 0.0), place=(1.0, 1.0)))
    # the nominal 0.30 m towel is centred on the table origin: corners at +-0.15 m
    np.testing.assert_allclose(pick, [-0.15, -0.15], atol=2e-3)
    np.testing.assert_allclose(place, [0.15, 0.15], atol=1e-9)


def test_corner_fold_puts_the_corner_on_the_centre(cell):
    cell.reset(0)
    goal = Goal(name="corner_in", tier=1, folds=(Fold(pick=(0.0, 0.0), place=(0.5, 0.5)),))
    run = execute_goal(cell, goal)
    corner = int(np.argmin(np.linalg.norm(cell.sim.material_coords(), axis=1)))
    # the corner lies within a couple of cm of the centre, one layer up, and the far corner did not move
    assert np.linalg.norm(run.final.particles[corner, :2]) < 0.025
    far = int(np.argmax(np.linalg.norm(cell.sim.material_coords(), axis=1)))
    np.testing.assert_allclose(run.final.particles[far], run.start.particles[far], atol=5e-3)
    assert len(run.steps) == 1 and run.final.observation.mask.any()


def test_cli_sim_fold_writes_a_picture(tmp_path, capsys):
    assert defnet(["sim-fold", "corner_in", "--grid", str(GRID), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "mean particle distance error to the goal" in out and "ideal mirrored fold" in out
    assert (tmp_path / "corner_in_seed1.png").stat().st_size > 10_000


def test_cli_unknown_goal_is_a_clear_error(capsys):
    assert defnet(["sim-fold", "no_such_goal", "--grid", str(GRID)]) == 2
    assert "unknown goal 'no_such_goal'" in capsys.readouterr().err
