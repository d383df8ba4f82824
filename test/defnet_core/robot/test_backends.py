import sys

import numpy as np
import pytest

from defnet_core.robot.backends import RtdeServoBackend, TrajectoryTopicBackend
from defnet_core.robot.config import MotionConfig, RtdeBackendConfig, TopicBackendConfig, UR_JOINT_NAMES
from defnet_core.robot.errors import EmergencyStopped, ExecutionError, ExecutionTimeout
from defnet_core.robot.kinematics import Ur5Kinematics
from defnet_core.robot.safety import EmergencyStop
from defnet_core.robot.trajectory import TrajectoryPlanner

HOME = np.array(MotionConfig().home_joints)


@pytest.fixture(scope="module")
def move():
    """A 1.27 s joint move (elbow +0.5 rad, wrist_3 +1 rad), sampled at 125 Hz."""
    return TrajectoryPlanner(Ur5Kinematics()).joint_move(HOME, HOME + [0, 0, 0.5, 0, 0, 1.0])


# The move's fastest joint, wrist 3, peaks at its 1.6 rad/s transit speed (0.8 x 2.0): without
# measured velocities a stop takes 4 x 1.6 / 10 rad/s^2 = 0.64 s.
MOVE_STOP_S = 0.64


def assert_hold(published, joints, duration):
    """``published`` is the stop: one point at ``joints``, zero velocity, at ``duration`` s."""
    names, times, positions, velocities = published
    assert names == UR_JOINT_NAMES
    np.testing.assert_allclose(times, [duration], atol=1e-9)
    np.testing.assert_allclose(positions, [joints], atol=1e-12)
    np.testing.assert_array_equal(velocities, np.zeros((1, 6)))


# --- the joint trajectory controller topic ------------------------------------------------------
def test_topic_backend_completes_when_joint_states_reach_the_goal(topic_rig, move):
    backend, controller, clock = topic_rig(HOME)
    backend.execute(move, EmergencyStop())
    names, times, positions, velocities = controller.published[0]
    assert len(controller.published) == 1 and names == UR_JOINT_NAMES
    np.testing.assert_array_equal(positions, move.positions)
    np.testing.assert_array_equal(velocities, move.velocities)
    # Done once the duration has passed and the joints are at the goal: within one poll of the end.
    assert move.duration <= clock.now <= move.duration + 0.011
    np.testing.assert_allclose(backend.current_joints(), move.goal, atol=1e-9)


def test_joint_states_that_stop_mid_motion_time_out_and_stop_the_arm(topic_rig, move):
    backend, controller, clock = topic_rig(HOME, silent_after=0.6)
    with pytest.raises(ExecutionTimeout, match=r"no joint state for 0.5\d s \(limit 0.5 s\)"):
        backend.execute(move, EmergencyStop())
    assert clock.now == pytest.approx(0.6 + 0.5, abs=0.02)
    # the stop holds the joints last heard (at 0.6 s), not the goal
    last_heard = controller.published[0][2][round(0.6 * 125)]
    assert_hold(controller.published[-1], backend.current_joints(), MOVE_STOP_S)
    np.testing.assert_allclose(backend.current_joints(), last_heard, atol=0.02)


def test_an_arm_that_never_arrives_times_out(topic_rig, move):
    backend, controller, clock = topic_rig(HOME, stuck_after=0.7)
    with pytest.raises(ExecutionTimeout, match=f"goal not reached within {move.duration + 2.0:.2f} s"):
        backend.execute(move, EmergencyStop())
    assert clock.now == pytest.approx(move.duration + 2.0, abs=0.02)  # duration + goal_time_margin_s
    assert_hold(controller.published[-1], controller.joints, MOVE_STOP_S)   # where it is stuck


def test_emergency_stop_halts_a_topic_motion_in_progress(topic_rig, move):
    backend, controller, clock = topic_rig(HOME)
    stop = EmergencyStop()
    clock.on_sleep.append(lambda: clock.now >= 0.5 and stop.trigger("operator pressed stop"))
    with pytest.raises(EmergencyStopped, match="operator pressed stop"):
        backend.execute(move, stop)
    assert clock.now == pytest.approx(0.5, abs=0.011)
    assert len(controller.published) == 2
    assert_hold(controller.published[-1], backend.current_joints(), MOVE_STOP_S)
    # The controller takes the hold: the arm comes to rest part way, not at the goal.
    for _ in range(100):
        clock.sleep(0.01)
    assert 0.0 < backend.current_joints()[5] - HOME[5] < 1.0
    np.testing.assert_allclose(backend.current_joints(), controller.published[-1][2][0], atol=1e-12)


def test_joint_states_are_matched_by_name(topic_rig):
    backend, _, _ = topic_rig(HOME)
    names = list(reversed(UR_JOINT_NAMES)) + ["finger_joint"]
    backend.on_joint_state(names, [6.0, 5.0, 4.0, 3.0, 2.0, 1.0, 0.5], stamp=1.0)
    np.testing.assert_array_equal(backend.current_joints(), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    backend.on_joint_state(["finger_joint"], [0.0], stamp=2.0)  # another device's joint states
    np.testing.assert_array_equal(backend.current_joints(), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0])


def test_current_joints_before_any_joint_state_is_an_error():
    with pytest.raises(ExecutionError, match="no joint state"):
        TrajectoryTopicBackend(lambda *args: None).current_joints()


# --- ur_rtde servoJ --------------------------------------------------------------------------------
class RecordingRtde:
    """ur_rtde's RTDEControlInterface and RTDEReceiveInterface, recording every call. The arm is
    where the last servoJ put it; waitPeriod advances the clock by the servo period."""

    def __init__(self, clock, joints):
        self.clock = clock
        self.calls = []
        self.joints = list(joints)
        self.on_servo = None

    def initPeriod(self):
        self.calls.append(("initPeriod",))
        return self.clock.now

    def servoJ(self, q, speed, acceleration, time, lookahead_time, gain):
        self.calls.append(("servoJ", list(q), speed, acceleration, time, lookahead_time, gain))
        self.joints = list(q)
        if self.on_servo:
            self.on_servo()
        return True

    def waitPeriod(self, t_start):
        self.calls.append(("waitPeriod", t_start))
        self.clock.now = t_start + 1.0 / 125

    def servoStop(self, a=10.0):
        self.calls.append(("servoStop", a))

    def getActualQ(self):
        return list(self.joints)

    def isProtectiveStopped(self):
        return self.protective_stop

    protective_stop = False


def _rtde(fake_clock, joints):
    fake = RecordingRtde(fake_clock, joints)
    backend = RtdeServoBackend(RtdeBackendConfig(), control=fake, receive=fake, clock=fake_clock, sleep=fake_clock.sleep)
    return backend, fake


def test_rtde_streams_the_trajectory_at_125_hz(fake_clock, move):
    backend, fake = _rtde(fake_clock, HOME)
    backend.execute(move, EmergencyStop())
    servo = [call for call in fake.calls if call[0] == "servoJ"]
    count = int(np.ceil(move.duration * 125)) + 1
    assert len(servo) == count
    expected = move.positions_at(np.arange(count) / 125)
    np.testing.assert_allclose([call[1] for call in servo], expected, atol=1e-12)
    np.testing.assert_allclose(servo[-1][1], move.goal, atol=1e-12)  # the last sample is the goal
    assert all(call[2:] == (0.0, 0.0, 1 / 125, 0.1, 300.0) for call in servo)
    # Every servoJ inside its own initPeriod / waitPeriod, then one servoStop.
    assert [call[0] for call in fake.calls] == ["initPeriod", "servoJ", "waitPeriod"] * count + ["servoStop"]
    assert fake.calls[-1] == ("servoStop", 10.0)   # decelerating at stop_deceleration_rad_s2
    assert fake_clock.now == pytest.approx(count / 125)


def test_emergency_stop_halts_the_servo_stream(fake_clock, move):
    backend, fake = _rtde(fake_clock, HOME)
    stop = EmergencyStop()
    fake.on_servo = lambda: len([c for c in fake.calls if c[0] == "servoJ"]) == 40 and stop.trigger("stop button")
    with pytest.raises(EmergencyStopped, match="sample 40 of .*stop button"):
        backend.execute(move, stop)
    assert len([c for c in fake.calls if c[0] == "servoJ"]) == 40
    assert fake.calls[-1] == ("servoStop", 10.0)


def test_a_protective_stop_ends_the_servo_stream_and_refuses_the_next(fake_clock, move):
    backend, fake = _rtde(fake_clock, HOME)
    fake.on_servo = lambda: len([c for c in fake.calls if c[0] == "servoJ"]) == 30 and setattr(
        fake, "protective_stop", True)
    with pytest.raises(ExecutionError, match="protective stop .*at servo sample 30 of"):
        backend.execute(move, EmergencyStop())
    assert len([c for c in fake.calls if c[0] == "servoJ"]) == 30
    assert fake.calls[-1] == ("servoStop", 10.0)
    fake.calls.clear()
    with pytest.raises(ExecutionError, match="protective stop .*nothing was sent"):
        backend.execute(move, EmergencyStop())
    assert fake.calls == []


def test_rtde_without_ur_rtde_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "rtde_control", None)  # import fails as if not installed
    with pytest.raises(ImportError, match="pip install ur_rtde"):
        RtdeServoBackend(RtdeBackendConfig())



def test_a_frozen_sim_clock_still_times_out_on_the_wall_clock(fake_clock, move):
    published = []
    # The simulator died: its clock stands at 0 while the wall clock (fake_clock) runs on.
    backend = TrajectoryTopicBackend(lambda *msg: published.append(msg), clock=lambda: 0.0, sleep=fake_clock.sleep,
                                     wall_clock=fake_clock)
    backend.on_joint_state(UR_JOINT_NAMES, HOME.tolist(), stamp=0.0)
    backend.on_program_running(True)
    with pytest.raises(ExecutionTimeout, match=r"10.0 s of wall time .*has the simulator stopped"):
        backend.execute(move, EmergencyStop())
    assert fake_clock.now == pytest.approx(10.0, abs=0.02)
    assert_hold(published[-1], HOME, MOVE_STOP_S)


def test_the_stop_holds_the_measured_joints_and_decelerates_within_the_limit():
    published = []
    backend = TrajectoryTopicBackend(lambda *msg: published.append(msg))
    assert "nothing sent" in backend.stop() and published == []   # no joint state: nothing to hold at
    q = HOME + [0.1, 0, 0, 0, 0, 0]
    # elbow at 1.0 rad/s: the cubic from (q, 1.0) to (q, 0) in T decelerates at 4 x 1.0 / T:
    # T = 4 x 1.0 / 10 rad/s^2 = 0.4 s
    backend.on_joint_state(UR_JOINT_NAMES, q.tolist(), stamp=1.0, velocities=[0, 0, -1.0, 0, 0, 0.5])
    assert backend.stop() == "hold at the measured joints in 0.40 s sent"
    assert_hold(published[-1], q, 0.4)
    backend.on_joint_state(UR_JOINT_NAMES, q.tolist(), stamp=2.0, velocities=[0.0] * 6)
    backend.stop()
    assert_hold(published[-1], q, 0.1)   # at rest: stop_time_min_s


def test_at_half_speed_scaling_a_motion_takes_twice_as_long_and_succeeds(topic_rig, move):
    # a 0.2 s margin: unstretched, the 1.27 s move would time out after 1.47 s
    backend, controller, clock = topic_rig(HOME, config=TopicBackendConfig(goal_time_margin_s=0.2))
    controller.speed_scaling = 0.5
    backend.on_speed_scaling(50.0)  # percent, as ur_robot_driver publishes it
    backend.execute(move, EmergencyStop())
    assert 2 * move.duration <= clock.now <= 2 * move.duration + 0.011
    np.testing.assert_allclose(backend.current_joints(), move.goal, atol=1e-9)
    assert len(controller.published) == 1


def test_speed_scaling_in_percent_is_read_as_a_fraction():
    backend = TrajectoryTopicBackend(lambda *msg: None, TopicBackendConfig())
    backend.on_speed_scaling(50.0)
    assert backend.speed_scaling == 0.5
    backend.on_speed_scaling(150.0)
    assert backend.speed_scaling == 1.0


def test_a_motion_is_refused_while_the_program_is_not_running(topic_rig, move):
    backend, controller, clock = topic_rig(HOME)
    backend.on_program_running(False)
    with pytest.raises(ExecutionError, match="External Control program is not running .*false.*nothing was sent"):
        backend.execute(move, EmergencyStop())
    assert controller.published == [] and clock.now == 0.0
    unheard = TrajectoryTopicBackend(lambda *msg: None)
    unheard.on_joint_state(UR_JOINT_NAMES, HOME.tolist(), stamp=0.0)
    with pytest.raises(ExecutionError, match="not reported yet"):
        unheard.check_ready()


def test_a_program_that_stops_mid_motion_stops_the_arm(topic_rig, move):
    backend, controller, clock = topic_rig(HOME)
    clock.on_sleep.append(lambda: clock.now >= 0.5 and backend.on_program_running(False))
    with pytest.raises(ExecutionError, match="program stopped running 0.5\\d s into"):
        backend.execute(move, EmergencyStop())
    assert_hold(controller.published[-1], backend.current_joints(), MOVE_STOP_S)
