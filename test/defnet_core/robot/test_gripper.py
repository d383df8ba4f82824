import pytest

from defnet_core.robot import gripper as reg
from defnet_core.robot.config import GripperConfig
from defnet_core.robot.errors import GripperError
from defnet_core.robot.gripper import GripState, Pge50Gripper, TopicGripper

FAST = GripperConfig(poll_period_s=0.001, timeout_s=2.0)


@pytest.fixture
def pge50(pge50_client):
    return Pge50Gripper(pge50_client, FAST)


def test_initialise_writes_the_full_init_then_force_and_speed(pge50, pge50_emulator):
    pge50.initialise()
    assert pge50_emulator.writes == [(reg.REG_INITIALISE, 0xA5), (reg.REG_FORCE, 30), (reg.REG_SPEED, 50)]
    assert pge50.fault is None


def test_open_and_close_move_to_the_configured_ends(pge50, pge50_emulator):
    pge50.initialise()
    assert pge50.close() is GripState.ARRIVED and pge50.position() == 0
    assert pge50.open() is GripState.ARRIVED and pge50.position() == 1000
    assert (reg.REG_TARGET_POSITION, 0) in pge50_emulator.writes
    assert (reg.REG_TARGET_POSITION, 1000) in pge50_emulator.writes


def test_which_end_is_open_is_a_parameter(pge50_client, pge50_emulator):
    gripper = Pge50Gripper(pge50_client, GripperConfig(open_position=0, closed_position=1000, poll_period_s=0.001))
    gripper.initialise()
    gripper.close()
    assert gripper.position() == 1000


def test_close_on_an_object_reports_caught(pge50, pge50_emulator):
    pge50.initialise()
    pge50.open()
    pge50_emulator.object_at = 300
    assert pge50.close() is GripState.CAUGHT_OBJECT
    assert pge50.position() == 300
    pge50.check_holding()  # still held: no error


def test_object_dropped_is_an_error_and_faults_the_gripper(pge50, pge50_emulator):
    pge50.initialise()
    pge50.open()
    pge50_emulator.object_at = 300
    pge50.close()
    pge50_emulator.drop_after_catch = True
    with pytest.raises(GripperError, match="object dropped"):
        pge50.check_holding()
    # Safe state: nothing more is commanded until it is initialised again.
    with pytest.raises(GripperError, match="faulted .*object dropped.*initialise it again"):
        pge50.open()
    pge50_emulator.drop_after_catch = False
    pge50_emulator.object_at = None
    pge50.initialise()
    assert pge50.open() is GripState.ARRIVED


def test_a_gripper_that_does_not_answer_is_an_error(pge50, pge50_emulator):
    pge50.initialise()
    pge50_emulator.silent = True
    writes = len(pge50_emulator.writes)
    with pytest.raises(GripperError, match=r"\(unit 1\) did not answer write 1000 to register 0x0103"):
        pge50.open()
    assert pge50.fault is not None
    with pytest.raises(GripperError, match="faulted"):
        pge50.close()
    assert len(pge50_emulator.writes) == writes  # the refused close never reached the bus


def test_a_target_outside_the_register_range_is_refused(pge50):
    pge50.initialise()
    with pytest.raises(ValueError, match="1001"):
        pge50.move_to(1001)


def test_gripper_config_names_the_bad_field():
    with pytest.raises(ValueError, match="force_percent must be an int in \\[20, 100\\], got 5"):
        GripperConfig(force_percent=5)
    with pytest.raises(ValueError, match="open_position and closed_position must differ"):
        GripperConfig(open_position=0, closed_position=0)


# --- the topic gripper (the simulated gripper's interface) ------------------------------------------
def test_topic_gripper_waits_for_a_settled_state_after_the_command(fake_clock):
    sent = []
    gripper = TopicGripper(sent.append, timeout_s=1.0, clock=fake_clock, sleep=fake_clock.sleep)
    gripper.on_state(GripState.ARRIVED)  # a stale state from before the command does not count
    fake_clock.on_sleep.append(lambda: fake_clock.now >= 0.2 and gripper.on_state(GripState.CAUGHT_OBJECT))
    assert gripper.close() is GripState.CAUGHT_OBJECT
    assert sent == [True] and fake_clock.now == pytest.approx(0.2, abs=0.011)


def test_topic_gripper_times_out_and_reports_a_drop(fake_clock):
    gripper = TopicGripper(lambda close: None, timeout_s=0.5, clock=fake_clock, sleep=fake_clock.sleep)
    with pytest.raises(GripperError, match="within 0.5 s of the open command"):
        gripper.open()
    gripper.on_state(GripState.OBJECT_DROPPED)
    with pytest.raises(GripperError, match="dropped"):
        gripper.check_holding()


def test_a_serial_port_that_cannot_be_opened_is_an_error():
    # pyserial (pymodbus[serial]) opens serial ports; this one does not exist.
    with pytest.raises(GripperError, match="/dev/no-such-gripper"):
        Pge50Gripper.over_serial(GripperConfig(port="/dev/no-such-gripper"))


def test_no_command_reaches_the_bus_before_initialisation(pge50, pge50_emulator):
    with pytest.raises(GripperError, match="not initialised: activate the gripper first"):
        pge50.close()
    with pytest.raises(GripperError, match="not initialised"):
        pge50.check_ready()
    assert pge50_emulator.writes == []


def test_for_port_sends_nothing_until_activate_and_reports_every_state_change(pge50_emulator):
    port = f"tcp://127.0.0.1:{pge50_emulator.port}"   # RTU frames over TCP, as an RS-485 gateway
    gripper = Pge50Gripper.for_port(GripperConfig(port=port, poll_period_s=0.001))
    assert not gripper.client.connected and pge50_emulator.writes == []
    seen = []
    gripper.state_listener = seen.append
    try:
        assert gripper.activate() is GripState.ARRIVED
        assert pge50_emulator.writes == [(reg.REG_INITIALISE, 0xA5), (reg.REG_FORCE, 30), (reg.REG_SPEED, 50)]
        gripper.check_ready()
        assert gripper.close() is GripState.ARRIVED   # nothing between the fingers: shut fully
        assert gripper.position() == 0
        # the emulator moves 250 units per read from 500: moving, then arrived at 0
        assert seen == [GripState.ARRIVED, GripState.MOVING, GripState.ARRIVED]
    finally:
        gripper.client.close()


def test_a_malformed_tcp_port_is_an_error():
    with pytest.raises(GripperError, match="expected tcp://host:port"):
        Pge50Gripper.for_port(GripperConfig(port="tcp://localhost"))
