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


def test_an_empty_trajectory_is_refused_and_the_motion_goes_on(loop):
    goal = HOME + 0.2
    loop.follow([0.0, 2.0], [HOME, goal])
    loop.tick(round(1.0 / loop.sim.timestep))
    with pytest.raises(TrajectoryRejected, match=r"^Empty trajectory received\.$"):
        loop.follow([], np.zeros((0, 6)))
    assert loop.executing   # as the joint trajectory controller: the running trajectory continues
    loop.run_until_idle()
    np.testing.assert_allclose(loop.joints, goal, atol=1e-12)


def test_a_hold_at_the_current_joints_brings_the_arm_to_rest_there(loop):
    goal = HOME + np.array([0.0, 0.0, 0.6, 0.0, 0.0, 0.0])
    loop.follow([0.0, 2.0], [HOME, goal])   # linear: the elbow at 0.3 rad/s
    loop.tick(round(1.0 / loop.sim.timestep))
    stopped_at, speed = loop.joints.copy(), loop.joint_velocities[2]
    assert speed == pytest.approx(0.3) and stopped_at[2] == pytest.approx(HOME[2] + 0.3)
    # the driver's stop: one point at the measured joints, zero velocity, 0.12 s ahead (4 x 0.3 / 10)
    loop.follow([0.12], stopped_at[None, :], np.zeros((1, 6)))
    loop.run_until_idle()
    assert not loop.executing and np.all(loop.joint_velocities == 0)
    np.testing.assert_allclose(loop.joints, stopped_at, atol=1e-12)   # at rest where it was ...
    assert abs(goal[2] - loop.joints[2]) == pytest.approx(0.3)         # ... not at the old goal


def test_the_hold_runs_on_by_the_cubic_bound_only(loop):
    # from (q, 0.3 rad/s) to (q, 0) in 0.12 s the cubic runs on by at most 4/27 x 0.3 x 0.12 = 5.3 mrad
    goal = HOME + np.array([0.0, 0.0, 0.6, 0.0, 0.0, 0.0])
    loop.follow([0.0, 2.0], [HOME, goal])
    loop.tick(round(1.0 / loop.sim.timestep))
    stopped_at = loop.joints.copy()
    loop.follow([0.12], stopped_at[None, :], np.zeros((1, 6)))
    farthest = 0.0
    while loop.executing:
        loop.tick()
        farthest = max(farthest, loop.joints[2] - stopped_at[2])
    assert 0.004 < farthest <= 4 / 27 * 0.3 * 0.12 + 1e-9


def test_a_trajectory_stamped_to_end_in_the_past_is_refused(loop):
    loop.tick(round(2.0 / loop.sim.timestep))
    with pytest.raises(TrajectoryRejected, match="non-zero start time .* ends in the past"):
        loop.follow([0.5], (HOME + 0.1)[None, :], start_time=loop.time - 1.0)
    assert not loop.executing


def test_at_half_speed_scaling_a_trajectory_takes_twice_as_long(loop):
    goal = HOME + np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    loop.set_speed_scaling(0.5)
    loop.follow([0.0, 1.0], [HOME, goal])
    start = loop.time
    loop.tick(round(1.0 / loop.sim.timestep))
    np.testing.assert_allclose(loop.joints, (HOME + goal) / 2, atol=1e-9)   # half way after 1 s
    assert loop.joint_velocities[2] == pytest.approx(0.1)
    while loop.executing:
        loop.tick()
    assert loop.time - start == pytest.approx(2.0, abs=loop.sim.timestep)
    np.testing.assert_allclose(loop.joints, goal, atol=1e-12)


def test_while_the_program_is_not_running_the_arm_stands_still(loop):
    loop.program_running = False
    loop.follow([0.0, 1.0], [HOME, HOME + 0.1])
    loop.tick(round(2.0 / loop.sim.timestep))
    np.testing.assert_array_equal(loop.joints, HOME)
    assert not loop.busy   # nothing moves: the simulator's clock is not raced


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
