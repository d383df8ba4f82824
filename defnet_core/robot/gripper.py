"""Grippers behind one interface: the DH-Robotics PGE-50-26 over Modbus RTU, and a topic gripper.

PGE-50-26 register map (DH-Robotics/dh_gripper_ros): Modbus RTU, unit 1, 115200 baud,
function 0x06 write / 0x03 read; 0x0100 initialise (0xA5 full), 0x0101 force 20-100 %, 0x0103 target
position 0-1000, 0x0104 speed 1-100 %, 0x0200 init state (0 no, 1 done, 2 running), 0x0201 grip
state (0 moving, 1 arrived, 2 caught object, 3 object dropped), 0x0202 current position. Which end
of 0-1000 is open is a parameter (GripperConfig.open_position / closed_position).
"""

from __future__ import annotations

import abc
import enum
import threading
import time
from collections.abc import Callable

from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.exceptions import ModbusException
from pymodbus.framer import FramerType

from defnet_core.robot.config import GripperConfig
from defnet_core.robot.errors import GripperError

REG_INITIALISE = 0x0100
REG_FORCE = 0x0101
REG_TARGET_POSITION = 0x0103
REG_SPEED = 0x0104
REG_INIT_STATE = 0x0200
REG_GRIP_STATE = 0x0201
REG_POSITION = 0x0202
FULL_INITIALISATION = 0xA5
INIT_DONE = 1
# "Arrived" counts only this close (register units, of 1000) to the target: a state register that
# still says "arrived" from the last move must not end the next one.
_ARRIVED_TOLERANCE = 20


class GripState(enum.IntEnum):
    MOVING = 0
    ARRIVED = 1
    CAUGHT_OBJECT = 2
    OBJECT_DROPPED = 3


class Gripper(abc.ABC):
    """Open / close a gripper and confirm it holds. Faults raise GripperError."""

    @abc.abstractmethod
    def open(self) -> GripState:
        """Open fully; returns the final state."""

    @abc.abstractmethod
    def close(self) -> GripState:
        """Close on the object; returns CAUGHT_OBJECT (stopped on something) or ARRIVED (the jaws
        shut fully: nothing between the fingers)."""

    @abc.abstractmethod
    def check_holding(self) -> None:
        """Raise GripperError if the gripper reports the object dropped."""

    def check_ready(self) -> None:
        """Raise GripperError with the reason when the gripper cannot take commands now."""


class Pge50Gripper(Gripper):
    """The PGE-50-26 over a pymodbus synchronous client (RTU framing).

    Use :meth:`for_port` on the robot (nothing is sent until :meth:`activate`); tests pass a
    client of their own (e.g. a ModbusTcpClient with the RTU framer). It refuses every command until
    :meth:`initialise` (which moves the jaws through their stroke) has succeeded; after a fault (no
    answer, object dropped, a timeout) it is *faulted* and refuses them again until the next
    initialisation, so nothing acts on a gripper whose state is unknown. ``state_listener`` is
    called with every grip state read that differs from the last one (the node publishes it).
    """

    def __init__(self, client, config: GripperConfig = GripperConfig(),
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        self.client = client
        self.config = config
        self.clock = clock
        self.sleep = sleep
        self.fault: str | None = None
        self.initialised = False
        self.last_state: GripState | None = None
        self.state_listener: Callable[[GripState], None] | None = None
        self._lock = threading.Lock()  # one Modbus transaction at a time (RS-485 is half duplex)

    @classmethod
    def for_port(cls, config: GripperConfig = GripperConfig()) -> "Pge50Gripper":
        """A gripper on ``config.port``, not yet connected: a serial device (RTU, ``config.baudrate``,
        8N1; pyserial must be installed) or ``tcp://host:port`` (RTU frames over TCP)."""
        if config.port.startswith("tcp://"):
            host, _, port = config.port[len("tcp://"):].rpartition(":")
            if not host or not port.isdigit():
                raise GripperError(f"gripper port {config.port!r}: expected tcp://host:port")
            client = ModbusTcpClient(host, port=int(port), framer=FramerType.RTU,
                                     timeout=config.response_timeout_s, retries=1)
        else:
            try:
                client = ModbusSerialClient(config.port, framer=FramerType.RTU, baudrate=config.baudrate,
                                            timeout=config.response_timeout_s, retries=1)
            except RuntimeError as exc:  # pymodbus raises this when pyserial is missing
                raise GripperError(f"cannot open the PGE-50 on {config.port}: {exc}") from exc
        return cls(client, config)

    @classmethod
    def over_serial(cls, config: GripperConfig = GripperConfig()) -> "Pge50Gripper":
        """:meth:`for_port`, connected (no command sent)."""
        gripper = cls.for_port(config)
        gripper.connect()
        return gripper

    def connect(self) -> None:
        if not self.client.connected and not self.client.connect():
            raise GripperError(f"cannot open {self.config.port!r} for the PGE-50")

    def activate(self) -> GripState:
        """Connect if need be and :meth:`initialise` (the jaws move through their stroke); returns
        the grip state after it."""
        self.connect()
        self.initialise()
        return self.state()

    # --- Modbus -----------------------------------------------------------------------------------
    def _fail(self, message: str) -> GripperError:
        self.fault = message
        return GripperError(message)

    def _transaction(self, what: str, call):
        with self._lock:
            try:
                response = call()
            except ModbusException as exc:
                raise self._fail(f"PGE-50 (unit {self.config.unit_id}) did not answer {what}: {exc}") from exc
        if response.isError():
            raise self._fail(f"PGE-50 (unit {self.config.unit_id}) refused {what}: {response}")
        return response

    def _write(self, register: int, value: int) -> None:
        self._transaction(f"write {value} to register 0x{register:04X}",
                          lambda: self.client.write_register(register, value, device_id=self.config.unit_id))

    def _read(self, register: int) -> int:
        response = self._transaction(f"read of register 0x{register:04X}",
                                     lambda: self.client.read_holding_registers(register, count=1,
                                                                                device_id=self.config.unit_id))
        return int(response.registers[0])

    def _require_ready(self) -> None:
        if self.fault is not None:
            raise GripperError(f"PGE-50 is faulted ({self.fault}); initialise it again first")
        if not self.initialised:
            raise GripperError("PGE-50 is not initialised: activate the gripper first")

    def check_ready(self) -> None:
        self._require_ready()

    # --- commands ---------------------------------------------------------------------------------
    def initialise(self) -> None:
        """Full initialisation (0xA5), wait until done, then set force and speed."""
        self.fault = None
        self.initialised = False
        self._write(REG_INITIALISE, FULL_INITIALISATION)
        deadline = self.clock() + self.config.timeout_s
        while (state := self._read(REG_INIT_STATE)) != INIT_DONE:
            if self.clock() > deadline:
                raise self._fail(f"PGE-50 initialisation not done within {self.config.timeout_s} s (init state {state})")
            self.sleep(self.config.poll_period_s)
        self._write(REG_FORCE, self.config.force_percent)
        self._write(REG_SPEED, self.config.speed_percent)
        self.initialised = True

    def state(self) -> GripState:
        value = self._read(REG_GRIP_STATE)
        try:
            state = GripState(value)
        except ValueError:
            raise self._fail(f"PGE-50 reported an unknown grip state {value}") from None
        if state is not self.last_state:
            self.last_state = state
            if self.state_listener is not None:
                self.state_listener(state)
        return state

    def position(self) -> int:
        """The current opening, register units 0-1000."""
        return self._read(REG_POSITION)

    def move_to(self, target: int) -> GripState:
        """Move to ``target`` (0-1000) and wait until the gripper arrives, catches or drops."""
        self._require_ready()
        if not isinstance(target, int) or not 0 <= target <= 1000:
            raise ValueError(f"target must be an int in [0, 1000], got {target!r}")
        self._write(REG_TARGET_POSITION, target)
        deadline = self.clock() + self.config.timeout_s
        while True:
            state = self.state()
            if state is GripState.OBJECT_DROPPED:
                raise self._fail("PGE-50 reports the object dropped")
            if state is GripState.CAUGHT_OBJECT:
                return state
            if state is GripState.ARRIVED and abs(self.position() - target) <= _ARRIVED_TOLERANCE:
                return state
            if self.clock() > deadline:
                raise self._fail(f"PGE-50 did not reach {target} within {self.config.timeout_s} s "
                                 f"(state {state.name}, position {self.position()})")
            self.sleep(self.config.poll_period_s)

    def open(self) -> GripState:
        return self.move_to(self.config.open_position)

    def close(self) -> GripState:
        return self.move_to(self.config.closed_position)

    def check_holding(self) -> None:
        self._require_ready()
        if self.state() is GripState.OBJECT_DROPPED:
            raise self._fail("PGE-50 reports the object dropped")


class TopicGripper(Gripper):
    """A gripper behind a command topic and a state topic (the simulated gripper), without ROS.

    ``publish(close: bool)`` sends a command; ``on_state(state)`` is fed the gripper's reported
    GripState (any thread). A command completes on the first settled state (not MOVING) received
    after it was sent, within ``timeout_s`` on ``clock``.
    """

    def __init__(self, publish: Callable[[bool], None], timeout_s: float = 3.0, poll_period_s: float = 0.01,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        if not 0 < timeout_s <= 60:
            raise ValueError(f"timeout_s must be in (0, 60], got {timeout_s!r}")
        self.publish = publish
        self.timeout_s = timeout_s
        self.poll_period_s = poll_period_s
        self.clock = clock
        self.sleep = sleep
        self._lock = threading.Lock()
        self._state: GripState | None = None
        self._received = 0

    def on_state(self, state) -> None:
        state = GripState(int(state))
        with self._lock:
            self._state = state
            self._received += 1

    def _command(self, close: bool) -> GripState:
        with self._lock:
            received_before = self._received
        sent = self.clock()
        self.publish(close)
        while True:
            with self._lock:
                state, received = self._state, self._received
            if received > received_before and state is not GripState.MOVING:
                if state is GripState.OBJECT_DROPPED:
                    raise GripperError("the gripper reports the object dropped")
                return state
            if self.clock() - sent > self.timeout_s:
                raise GripperError(f"the gripper did not report a settled state within {self.timeout_s} s "
                                   f"of the {'close' if close else 'open'} command")
            self.sleep(self.poll_period_s)

    def open(self) -> GripState:
        return self._command(False)

    def close(self) -> GripState:
        return self._command(True)

    def check_holding(self) -> None:
        with self._lock:
            state = self._state
        if state is GripState.OBJECT_DROPPED:
            raise GripperError("the gripper reports the object dropped")
