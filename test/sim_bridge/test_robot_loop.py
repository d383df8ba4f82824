"""The UR5 in the simulated loop: the arm's own trajectories carry the gripper that moves the towel."""

import numpy as np
import pytest

from defnet_core.robot import GripState, PickPlacePlanner, RobotConfig, TrajectoryStep, UR_JOINT_NAMES
from defnet_core.workspace import WorkspaceConfig
from sim_bridge.cloth import ClothSim
from sim_bridge.oracle import sim_config_for
from sim_bridge.robot_loop import RobotInTheLoop, RobotLoopConfig, TrajectoryRejected

ROBOT = RobotConfig.load()
WORKSPACE = WorkspaceConfig.load()
HOME = np.array(ROBOT.motion.home_joints)


@pytest.fixture(scope="module")
def planner():
    return PickPlacePlanner(ROBOT, WORKSPACE)


@pytest.fixture
def loop(planner):
    sim = ClothSim(sim_config_for(9), WORKSPACE, seed=0)
    return RobotInTheLoop(sim, planner.kinematics, HOME)


def corner_and_far_corner(sim: ClothSim) -> tuple[int, int]:
    st = sim.material_coords()
    return int(np.argmin(np.linalg.norm(st, axis=1))), int(np.argmin(np.linalg.norm(st - 1.0, axis=1)))


def test_a_planned_pick_and_place_moves_the_corner_to_the_place_point(loop, planner):
    sim = loop.sim
    before = sim.particles()
    corner, far = corner_and_far_corner(sim)
    # place one layer above the towel's middle: the corner is folded onto the centre
    place = np.array([*before[:, :2].mean(axis=0), before[:, 2].max() + sim.config.cloth.layer_height_m])
    plan = planner.plan(before[corner], place, loop.joints)
    for step in plan.steps:
        if isinstance(step, TrajectoryStep):
            loop.execute(step.trajectory.times, step.trajectory.positions, step.trajectory.velocities)
            np.testing.assert_allclose(loop.joints, step.trajectory.goal, atol=1e-9)
        elif step.close:
            assert loop.gripper(True) is GripState.CAUGHT_OBJECT
            assert sim.grasped_vertex == corner
        else:
            assert loop.gripper(False) is GripState.ARRIVED
            assert sim.grasped_vertex is None
    after = sim.particles()
    assert np.linalg.norm(after[corner] - place) < 0.025
    assert np.linalg.norm(after[far] - before[far]) < 0.01
    np.testing.assert_allclose(loop.joints, HOME, atol=1e-9)


def test_closing_away_from_the_towel_grasps_nothing(loop):
    assert np.linalg.norm(loop.sim.particles() - loop.tcp_position, axis=1).min() > 0.2  # home is 0.35 m up
    assert loop.gripper(True) is GripState.ARRIVED
    assert loop.sim.grasped_vertex is None


def test_the_gripper_moves_for_its_configured_time(planner):
    sim = ClothSim(sim_config_for(9), WORKSPACE, seed=0)
    loop = RobotInTheLoop(sim, planner.kinematics, HOME, RobotLoopConfig(gripper_motion_s=0.2))
    loop.command_gripper(True)
    start = loop.time
    while loop.gripper_moving:
        assert loop.gripper_state is GripState.MOVING
        loop.tick()
    assert loop.time - start == pytest.approx(0.2, abs=sim.timestep)


def test_trajectory_is_followed_by_name_from_the_current_state(loop):
    goal = HOME + np.array([0.1, -0.05, 0.05, 0.0, 0.0, 0.2])
    shuffled = list(reversed(UR_JOINT_NAMES))
    # one point 2 s ahead: the controller moves there from where the arm is
    loop.follow([2.0], goal[::-1][None, :], joint_names=shuffled)
    loop.tick(round(1.0 / loop.sim.timestep))  # 125 steps of 8 ms
    np.testing.assert_allclose(loop.joints, (HOME + goal) / 2, atol=1e-9)  # linear without velocities
    loop.run_until_idle()
    np.testing.assert_allclose(loop.joints, goal, atol=1e-12)
    assert not loop.executing


def test_empty_trajectory_stops_and_holds(loop):
    goal = HOME + 0.2
    loop.follow([0.0, 2.0], [HOME, goal])
    loop.tick(round(1.0 / loop.sim.timestep))
    loop.follow([], np.zeros((0, 6)))
    held = loop.joints.copy()
    assert not loop.executing
    loop.tick(50)
    np.testing.assert_array_equal(loop.joints, held)
    assert 0.05 < np.abs(held - HOME).max() < 0.15


def test_a_quiet_cloth_is_not_stepped_while_the_clock_runs(loop):
    loop.run_until_idle()
    physics_time, before = loop.sim.sim_time, loop.sim.particles()
    clock = loop.time
    loop.tick(100)
    assert loop.time == pytest.approx(clock + 100 * loop.sim.timestep)
    assert loop.sim.sim_time == physics_time
    np.testing.assert_array_equal(loop.sim.particles(), before)


@pytest.mark.parametrize("names, times, positions, match", [
    (UR_JOINT_NAMES[:5], [1.0], np.zeros((1, 5)), "joint_names"),
    (UR_JOINT_NAMES, [1.0, 0.5], np.zeros((2, 6)), "strictly increasing"),
    (UR_JOINT_NAMES, [1.0], np.full((1, 6), np.nan), "finite"),
    (UR_JOINT_NAMES, [1.0, 2.0], np.zeros((1, 6)), "2 points of 6 joints"),
])
def test_bad_trajectories_are_rejected_and_the_arm_keeps_still(loop, names, times, positions, match):
    with pytest.raises(TrajectoryRejected, match=match):
        loop.follow(times, positions, joint_names=names)
    loop.tick(10)
    np.testing.assert_array_equal(loop.joints, HOME)
