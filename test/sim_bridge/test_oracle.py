"""The oracle folder on a small towel: it folds the right material point to the right place."""


import numpy as np
import pytest

from defnet_core.cli import main as defnet
from sim_bridge.cell import SimCell, nominal_config
from sim_bridge.goals import Fold, Goal
from sim_bridge.oracle import execute_goal, fold_action, sim_config_for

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
