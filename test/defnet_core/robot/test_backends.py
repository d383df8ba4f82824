import sys

import numpy as np
import pytest

from defnet_core.robot.backends import RtdeServoBackend, TrajectoryTopicBackend
from defnet_core.robot.config import MotionConfig, RtdeBackendConfig, UR_JOINT_NAMES
from defnet_core.robot.errors import EmergencyStopped, ExecutionError, ExecutionTimeout
from defnet_core.robot.kinematics import Ur5Kinematics
from defnet_core.robot.safety import EmergencyStop
from defnet_core.robot.trajectory import TrajectoryPlanner

HOME = np.array(MotionConfig().home_joints)


@pytest.fixture(scope="module")
def move():
    """A 1.27 s joint move (elbow +0.5 rad, wrist_3 +1 rad), sampled at 125 Hz."""
    return TrajectoryPlanner(Ur5Kinematics()).joint_move(HOME, HOME + [0, 0, 0.5, 0, 0, 1.0])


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
    assert len(controller.published[-1][1]) == 0  # the empty trajectory: hold position


def test_an_arm_that_never_arrives_times_out(topic_rig, move):
    backend, controller, clock = topic_rig(HOME, stuck_after=0.7)
    with pytest.raises(ExecutionTimeout, match=f"goal not reached within {move.duration + 2.0:.2f} s"):
        backend.execute(move, EmergencyStop())
    assert clock.now == pytest.approx(move.duration + 2.0, abs=0.02)  # duration + goal_time_margin_s
    assert len(controller.published[-1][1]) == 0


def test_emergency_stop_halts_a_topic_motion_in_progress(topic_rig, move):
    backend, controller, clock = topic_rig(HOME)
    stop = EmergencyStop()
    clock.on_sleep.append(lambda: clock.now >= 0.5 and stop.trigger("operator pressed stop"))
    with pytest.raises(EmergencyStopped, match="operator pressed stop"):
        backend.execute(move, stop)
    assert clock.now == pytest.approx(0.5, abs=0.011)
    assert len(controller.published) == 2 and len(controller.published[-1][1]) == 0
    # The arm halted part way, where the joint states last put it.
    controller.tick()
    assert 0.0 < backend.current_joints()[5] - HOME[5] < 1.0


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
        self.calls.append(("servoStop",))

    def getActualQ(self):
        return list(self.joints)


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
    assert fake_clock.now == pytest.approx(count / 125)


def test_emergency_stop_halts_the_servo_stream(fake_clock, move):
    backend, fake = _rtde(fake_clock, HOME)
    stop = EmergencyStop()
    fake.on_servo = lambda: len([c for c in fake.calls if c[0] == "servoJ"]) == 40 and stop.trigger("stop button")
    with pytest.raises(EmergencyStopped, match="sample 40 of .*stop button"):
        backend.execute(move, stop)
    assert len([c for c in fake.calls if c[0] == "servoJ"]) == 40
    assert fake.calls[-1] == ("servoStop",)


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
    with pytest.raises(ExecutionTimeout, match=r"10.0 s of wall time .*has the simulator stopped"):
        backend.execute(move, EmergencyStop())
    assert fake_clock.now == pytest.approx(10.0, abs=0.02)
    assert len(published[-1][1]) == 0
