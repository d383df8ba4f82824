import dataclasses

import numpy as np
import pytest

from defnet_core.robot.config import GripperConfig, RobotConfig
from defnet_core.robot.errors import GripperError, SafetyError
from defnet_core.robot.gripper import REG_TARGET_POSITION, Gripper, GripState, Pge50Gripper
from defnet_core.robot.pick_place import (MIN_LIFT_M, GripperStep, Outcome, PickPlaceExecutor, PickPlacePlanner, TrajectoryStep,
                                          to_base_link)
from defnet_core.robot.safety import EmergencyStop
from defnet_core.robot.trajectory import JointTrajectory
from defnet_core.workspace import WorkspaceConfig

CONFIG = RobotConfig.load()
HOME = np.array(CONFIG.motion.home_joints)
GRASP_TABLE = [0.1, 0.05, 0.01]   # table frame: base_link (0.55, 0.05, 0.01)
PLACE_TABLE = [-0.1, -0.05, 0.01]


@pytest.fixture(scope="module")
def planner():
    return PickPlacePlanner(CONFIG, WorkspaceConfig.load())


@pytest.fixture(scope="module")
def plan(planner):
    return planner.plan(GRASP_TABLE, PLACE_TABLE, HOME, frame="table")


class RecordingGripper(Gripper):
    def __init__(self, drop_on_check=False, close_state=GripState.CAUGHT_OBJECT, ready_error=None):
        self.commands = []
        self.drop_on_check = drop_on_check
        self.close_state = close_state
        self.ready_error = ready_error

    def check_ready(self):
        if self.ready_error:
            raise GripperError(self.ready_error)

    def open(self):
        self.commands.append("open")
        return GripState.ARRIVED

    def close(self):
        self.commands.append("close")
        return self.close_state

    def check_holding(self):
        self.commands.append("check")
        if self.drop_on_check:
            raise GripperError("PGE-50 reports the object dropped")


def _segment_end(step, name):
    trajectory = step.trajectory
    (end,) = [t1 for segment, _, t1 in trajectory.segments if segment == name]
    return trajectory.positions[np.searchsorted(trajectory.times, end - 1e-9)]


def test_the_sequence_and_its_heights(planner, plan):
    assert [step.name for step in plan.steps] == ["to grasp", "close", "carry", "open", "retreat"]
    assert [type(step) for step in plan.steps] == [TrajectoryStep, GripperStep, TrajectoryStep, GripperStep, TrajectoryStep]
    assert plan.steps[1].close and not plan.steps[3].close
    to_grasp, carry, retreat = plan.steps[0], plan.steps[2], plan.steps[4]
    assert [s[0] for s in to_grasp.trajectory.segments] == ["to home", "above grasp", "down to grasp"]
    assert [s[0] for s in carry.trajectory.segments] == ["fold arc"]
    assert [s[0] for s in retreat.trajectory.segments] == ["up", "home"]
    fk = planner.kinematics.fk
    np.testing.assert_allclose(fk(_segment_end(to_grasp, "above grasp"))[:3, 3], [0.55, 0.05, 0.01 + 0.08], atol=1e-6)
    np.testing.assert_allclose(fk(to_grasp.trajectory.goal)[:3, 3], [0.55, 0.05, 0.01], atol=1e-6)
    # the fold arc: half an ellipse over the chord, its top midway, lift_height_m (0.10) high, since
    # half the 0.224 m fold is more; every sample within the ellipse's slack bound (no peeling)
    tcp = np.array([fk(q)[:3, 3] for q in carry.trajectory.positions])
    top = tcp[np.argmax(tcp[:, 2])]
    np.testing.assert_allclose(top, [0.45, 0.0, 0.11], atol=2e-3)
    middle, half = np.array([0.45, 0.0]), np.linalg.norm([0.2, 0.1]) / 2
    along = (tcp[:, :2] - middle) @ (np.array([-0.2, -0.1]) / (2 * half))
    assert np.all((along / half) ** 2 + ((tcp[:, 2] - 0.01) / 0.10) ** 2 <= 1.0 + 1e-3)
    np.testing.assert_allclose(fk(carry.trajectory.goal)[:3, 3], [0.35, -0.05, 0.01], atol=1e-6)
    np.testing.assert_allclose(fk(_segment_end(retreat, "up"))[:3, 3], [0.35, -0.05, 0.09], atol=1e-6)
    np.testing.assert_allclose(retreat.trajectory.goal, HOME, atol=1e-9)
    assert plan.robot_time_s == pytest.approx(sum(s.trajectory.duration for s in (to_grasp, carry, retreat)))


def test_grasp_is_top_down_with_the_jaws_across_the_fold_line(plan):
    for pose in (plan.grasp_pose, plan.place_pose):
        np.testing.assert_allclose(pose[:3, 2], [0, 0, -1], atol=1e-6)
    pick_to_place = np.array([-0.2, -0.1, 0.0]) / np.linalg.norm([-0.2, -0.1])
    # The jaws close along TCP y: parallel (either sign) to pick->place, so across the fold line.
    assert abs(plan.grasp_pose[:3, 1] @ pick_to_place) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(plan.place_pose[:3, :3], plan.grasp_pose[:3, :3], atol=1e-6)  # not twisted


def test_every_sample_is_within_limits_and_continuous(planner, plan):
    for trajectory in plan.trajectories:
        planner.safety.check_trajectory(trajectory)  # raises on any violation
    for before, after in zip(plan.trajectories, plan.trajectories[1:]):
        np.testing.assert_allclose(after.start, before.goal, atol=1e-9)


def test_points_in_the_camera_frame_go_through_the_extrinsics():
    workspace = WorkspaceConfig()
    # A camera 0.9 m above the table centre looking straight down (x right, y towards -x of base_link).
    camera = np.array([[0, -1, 0, 0.45], [-1, 0, 0, 0.0], [0, 0, -1, 0.9], [0, 0, 0, 1.0]])
    np.testing.assert_allclose(to_base_link([0.0, 0.0, 0.89], "camera", workspace, camera), [0.45, 0, 0.01])
    np.testing.assert_allclose(to_base_link([0.1, 0.2, 0.89], "camera", workspace, camera), [0.25, -0.1, 0.01])
    np.testing.assert_allclose(to_base_link([0.1, 0.0, 0.0], "table", workspace), [0.55, 0, 0])
    with pytest.raises(ValueError, match="needs T_base_camera"):
        to_base_link([0.0, 0.0, 0.5], "camera", workspace)
    with pytest.raises(ValueError, match="frame must be one of"):
        to_base_link([0.0, 0.0, 0.5], "tool0", workspace)


def test_execute_runs_the_steps_in_order(planner, plan, topic_rig):
    backend, controller, clock = topic_rig(HOME)
    gripper = RecordingGripper()
    result = PickPlaceExecutor(planner, backend, gripper).execute(plan)
    assert result.success and result.outcome is Outcome.DONE and result.steps_completed == 5
    assert gripper.commands == ["close", "check", "open"]
    assert len(controller.published) == 3
    np.testing.assert_allclose(backend.current_joints(), HOME, atol=1e-9)
    assert clock.now == pytest.approx(plan.robot_time_s, abs=0.05)


def test_emergency_stop_halts_the_pick_and_place_in_progress(planner, plan, topic_rig):
    backend, controller, clock = topic_rig(HOME)
    stop = EmergencyStop()
    gripper = RecordingGripper()
    clock.on_sleep.append(lambda: clock.now >= 1.0 and stop.trigger("operator"))
    result = PickPlaceExecutor(planner, backend, gripper, stop).execute(plan)
    assert result.outcome is Outcome.STOPPED and "operator" in result.message
    assert result.steps_completed == 0 and gripper.commands == []
    # stopped: the hold at the measured joints is the last word
    _, times, positions, velocities = controller.published[-1]
    assert len(times) == 1 and np.all(velocities == 0)
    np.testing.assert_allclose(positions[0], backend.current_joints(), atol=1e-12)


def test_a_close_on_nothing_reopens_and_leaves_straight_up_without_the_carry(planner, plan, topic_rig):
    backend, controller, _ = topic_rig(HOME)
    gripper = RecordingGripper(close_state=GripState.ARRIVED)   # the jaws shut fully
    result = PickPlaceExecutor(planner, backend, gripper).execute(plan)
    assert result.outcome is Outcome.NOTHING_CAUGHT and not result.success
    assert "nothing caught" in result.message and "the towel left as it lies" in result.message
    assert result.steps_completed == 1 and gripper.commands == ["close", "open"]
    # to the grasp, then the abort path; the carry was never sent
    assert len(controller.published) == 2
    np.testing.assert_array_equal(controller.published[1][2], plan.abort_from_grasp.positions)
    fk = planner.kinematics.fk
    (_, _, lifted), _ = plan.abort_from_grasp.segments
    up = [fk(q)[:3, 3] for q, t in zip(plan.abort_from_grasp.positions, plan.abort_from_grasp.times) if t <= lifted]
    np.testing.assert_allclose(np.array(up)[:, :2], [[0.55, 0.05]] * len(up), atol=1e-4)   # straight up ...
    assert up[-1][2] == pytest.approx(0.01 + 0.08, abs=1e-4)                              # ... to the approach height
    np.testing.assert_allclose(backend.current_joints(), HOME, atol=1e-9)


def test_a_gripper_that_is_not_ready_refuses_before_anything_moves(planner, plan, topic_rig):
    backend, controller, _ = topic_rig(HOME)
    gripper = RecordingGripper(ready_error="PGE-50 is not initialised: activate the gripper first")
    result = PickPlaceExecutor(planner, backend, gripper).execute(plan)
    assert result.outcome is Outcome.REFUSED and "not initialised" in result.message
    assert controller.published == [] and gripper.commands == []


def test_a_dropped_towel_stops_before_the_release(planner, plan, topic_rig):
    backend, controller, _ = topic_rig(HOME)
    gripper = RecordingGripper(drop_on_check=True)
    result = PickPlaceExecutor(planner, backend, gripper).execute(plan)
    assert result.outcome is Outcome.GRIPPER_FAULT and "dropped" in result.message
    assert result.steps_completed == 3 and gripper.commands == ["close", "check"]


def test_lost_joint_states_are_a_motion_fault(planner, plan, topic_rig):
    backend, _, _ = topic_rig(HOME, silent_after=0.5)
    result = PickPlaceExecutor(planner, backend, RecordingGripper()).execute(plan)
    assert result.outcome is Outcome.MOTION_FAULT and "no joint state" in result.message


def test_a_plan_that_fails_validation_moves_nothing(planner, plan, topic_rig):
    backend, controller, _ = topic_rig(HOME)
    carry = plan.steps[2].trajectory
    velocities = carry.velocities.copy()
    velocities[10, 1] = 5.0  # tampered after planning
    bad = dataclasses.replace(plan, steps=plan.steps[:2] + (TrajectoryStep("carry", JointTrajectory(
        carry.times, carry.positions, velocities, carry.segments)),) + plan.steps[3:])
    gripper = RecordingGripper()
    result = PickPlaceExecutor(planner, backend, gripper).execute(bad)
    assert result.outcome is Outcome.REFUSED and "joint velocity limits" in result.message
    assert controller.published == [] and gripper.commands == []


def test_a_robot_away_from_the_plan_start_is_refused(planner, plan, topic_rig):
    backend, controller, _ = topic_rig(HOME + [0.1, 0, 0, 0, 0, 0])
    result = PickPlaceExecutor(planner, backend, RecordingGripper()).execute(plan)
    assert result.outcome is Outcome.REFUSED and "0.1000 rad from the plan's start" in result.message
    assert controller.published == []


def test_planning_from_elsewhere_goes_home_first(planner):
    start = HOME + [0.3, -0.1, 0.2, 0.0, 0.0, 0.5]
    plan = planner.plan(GRASP_TABLE, PLACE_TABLE, start, frame="table")
    first = plan.steps[0].trajectory
    np.testing.assert_allclose(first.start, start)
    np.testing.assert_allclose(_segment_end(plan.steps[0], "to home"), HOME, atol=1e-9)


def test_current_joints_outside_the_limits_are_refused(planner):
    with pytest.raises(SafetyError, match="current joints: joint 2 at 3.5000 rad"):
        planner.plan(GRASP_TABLE, PLACE_TABLE, [0, 0, 3.5, 0, 0, 0], frame="table")


@pytest.mark.parametrize("corner", [(1, 1), (1, -1), (-1, 1), (-1, -1)])
def test_folds_from_every_roi_corner_plan_within_limits(planner, corner):
    # Corner of the 0.5 m ROI to its centre, and back out to the far corner: the longest reaches.
    half = 0.24
    grasp = [corner[0] * half, corner[1] * half, 0.005]
    for place in ([0.0, 0.0, 0.005], [-corner[0] * half, -corner[1] * half, 0.005]):
        plan = planner.plan(grasp, place, HOME, frame="table")
        np.testing.assert_allclose(plan.grasp_pose[:3, 3], [0.45 + grasp[0], grasp[1], 0.005], atol=1e-6)


def test_a_short_fold_lifts_the_towel_half_its_length(planner):
    # 6 cm from grasp to place: the arc rises 3 cm, not lift_height_m's 10 cm
    def top(plan):
        tcp = np.array([planner.kinematics.fk(q)[:3, 3] for q in plan.steps[2].trajectory.positions])
        return tcp[np.argmax(tcp[:, 2])]

    np.testing.assert_allclose(top(planner.plan([0.45, 0.0, 0.01], [0.45, 0.06, 0.01], HOME)), [0.45, 0.03, 0.04],
                               atol=1e-3)
    tiny = planner.plan([0.45, 0.0, 0.01], [0.45, 0.004, 0.01], HOME)
    assert top(tiny)[2] == pytest.approx(0.01 + MIN_LIFT_M, abs=5e-4)  # the samples straddle the top


def test_a_pge50_that_closes_fully_ends_the_step_reopened(planner, plan, topic_rig, pge50_client, pge50_emulator):
    backend, controller, _ = topic_rig(HOME)
    gripper = Pge50Gripper(pge50_client, GripperConfig(poll_period_s=0.001))
    gripper.initialise()
    result = PickPlaceExecutor(planner, backend, gripper).execute(plan)
    assert result.outcome is Outcome.NOTHING_CAUGHT
    targets = [value for register, value in pge50_emulator.writes if register == REG_TARGET_POSITION]
    assert targets == [0, 1000] and gripper.position() == 1000   # closed fully, then reopened
    assert len(controller.published) == 2                        # no carry
