"""Fakes of the robot's hardware: a PGE-50-26 emulator, a fake clock and a simulated trajectory controller.

The PGE-50-26 emulator is a pymodbus server that plays the gripper's registers (gripper.py's map).

Transport: pymodbus's RTU framer over TCP on 127.0.0.1 (the same RTU frames, CRC included, that
the gripper speaks on RS-485; no serial port or pyserial needed). Every read of a state register is
one tick of the gripper: the position moves ``step`` units toward the target, stops on an object
lying at ``object_at`` (grip state 2, caught), reaches the target (1, arrived), or, with
``drop_after_catch``, loses a caught object on the next tick (3, dropped). ``silent`` makes it stop
answering (a gripper that is off or unplugged).
"""

from __future__ import annotations

import asyncio
import socket
import threading

import numpy as np
import pytest
from pymodbus.client import ModbusTcpClient
from pymodbus.framer import FramerType
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from defnet_core.robot import gripper as reg
from defnet_core.robot.backends import TrajectoryTopicBackend
from defnet_core.robot.config import UR_JOINT_NAMES, TopicBackendConfig


class Pge50Emulator:
    def __init__(self, step: int = 250, start_position: int = 500):
        self.step = step
        self.object_at: int | None = None
        self.drop_after_catch = False
        self.silent = False
        self.writes: list[tuple[int, int]] = []
        self._start_position = start_position
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            self.port = probe.getsockname()[1]
        registers = [
            SimData(reg.REG_INITIALISE, count=5, values=0, datatype=DataType.REGISTERS),
            SimData(reg.REG_INIT_STATE, values=[0, int(reg.GripState.ARRIVED), start_position],
                    datatype=DataType.REGISTERS),
        ]
        self._device = SimDevice(1, simdata=registers, action=self._action)
        self._server: ModbusTcpServer | None = None

    async def _serve(self) -> None:
        # pymodbus servers must be made inside the event loop that runs them.
        self._server = ModbusTcpServer(self._device, framer=FramerType.RTU, address=("127.0.0.1", self.port))
        await self._server.serve_forever(background=True)

    def start(self) -> None:
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self._serve(), self._loop).result(5)

    async def _shutdown(self) -> None:
        await self._server.shutdown()
        for task in asyncio.all_tasks():
            if task is not asyncio.current_task():
                task.cancel()  # a request held by ``silent``

    def stop(self) -> None:
        asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop).result(5)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5)

    async def _action(self, function_code, start_address, address, count, registers, set_values):
        if self.silent:
            await asyncio.sleep(1.0)  # longer than the client waits: no answer
            return None

        def at(register):
            return register - start_address

        if set_values:  # a write (0x06): the value lands in the register after this returns
            self.writes.append((address, int(set_values[0])))
            if address == reg.REG_INITIALISE and set_values[0] == reg.FULL_INITIALISATION:
                registers[at(reg.REG_INIT_STATE)] = 2  # running
            elif address == reg.REG_TARGET_POSITION:
                registers[at(reg.REG_GRIP_STATE)] = int(reg.GripState.MOVING)
            return None
        if address in (reg.REG_INIT_STATE, reg.REG_GRIP_STATE, reg.REG_POSITION):
            self._tick(registers, at)
        return None

    def _tick(self, registers, at) -> None:
        if registers[at(reg.REG_INIT_STATE)] == 2:
            registers[at(reg.REG_INIT_STATE)] = reg.INIT_DONE
            return
        state = registers[at(reg.REG_GRIP_STATE)]
        if state == reg.GripState.CAUGHT_OBJECT and self.drop_after_catch:
            registers[at(reg.REG_GRIP_STATE)] = int(reg.GripState.OBJECT_DROPPED)
            return
        if state != reg.GripState.MOVING:
            return
        position, target = registers[at(reg.REG_POSITION)], registers[at(reg.REG_TARGET_POSITION)]
        moved = position + max(-self.step, min(self.step, target - position))
        blocked = self.object_at is not None and position != self.object_at and \
            (position - self.object_at) * (moved - self.object_at) <= 0
        if blocked:
            registers[at(reg.REG_POSITION)] = self.object_at
            registers[at(reg.REG_GRIP_STATE)] = int(reg.GripState.CAUGHT_OBJECT)
        else:
            registers[at(reg.REG_POSITION)] = moved
            if moved == target:
                registers[at(reg.REG_GRIP_STATE)] = int(reg.GripState.ARRIVED)


@pytest.fixture
def pge50_emulator():
    emulator = Pge50Emulator()
    emulator.start()
    yield emulator
    emulator.stop()


@pytest.fixture
def pge50_client(pge50_emulator):
    client = ModbusTcpClient("127.0.0.1", port=pge50_emulator.port, framer=FramerType.RTU, timeout=0.3, retries=0)
    assert client.connect()
    yield client
    client.close()


class FakeClock:
    """Seconds that move only when the code under test sleeps; ``on_sleep`` hooks run after each."""

    def __init__(self):
        self.now = 0.0
        self.on_sleep = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds
        for hook in self.on_sleep:
            hook()


class SimulatedController:
    """Plays the joint trajectory controller and /joint_states on a FakeClock, linearly between
    points: a new trajectory replaces the running one, starting from where the joints are (the JTC's
    spline from the current state, when the first point is later than 0); an empty trajectory is
    refused and recorded in ``refused`` (the JTC's "Empty trajectory received."), the arm going on.
    Trajectory time runs at ``speed_scaling``. ``silent_after`` (s) stops the joint states;
    ``stuck_after`` (s of trajectory time) freezes the arm there."""

    def __init__(self, clock: FakeClock, joints, silent_after: float | None = None, stuck_after: float | None = None):
        self.clock = clock
        self.joints = np.array(joints, dtype=np.float64)
        self.silent_after = silent_after
        self.stuck_after = stuck_after
        self.speed_scaling = 1.0
        self.published = []
        self.refused = []
        self._trajectory = None
        self._elapsed = 0.0
        self._last_tick = clock.now
        self.backend = None

    def publish(self, names, times, positions, velocities) -> None:
        self.published.append((tuple(names), np.array(times), np.array(positions), np.array(velocities)))
        if len(times) == 0:
            self.refused.append("Empty trajectory received.")
            return
        times, positions = np.array(times, dtype=np.float64), np.array(positions, dtype=np.float64)
        if times[0] > 0:
            times, positions = np.concatenate([[0.0], times]), np.vstack([self.joints, positions])
        self._trajectory = (times, positions)
        self._elapsed = 0.0

    def tick(self) -> None:
        self._elapsed += (self.clock.now - self._last_tick) * self.speed_scaling
        self._last_tick = self.clock.now
        if self._trajectory is not None:
            times, positions = self._trajectory
            t = self._elapsed if self.stuck_after is None else min(self._elapsed, self.stuck_after)
            self.joints = np.array([np.interp(t, times, positions[:, j]) for j in range(6)])
        if self.silent_after is None or self.clock.now < self.silent_after:
            # The driver publishes its joints in its own (alphabetical) order.
            order = np.argsort(UR_JOINT_NAMES)
            self.backend.on_joint_state([UR_JOINT_NAMES[i] for i in order], self.joints[order].tolist(), self.clock.now)


@pytest.fixture
def topic_rig():
    """make(joints, silent_after=None, stuck_after=None) -> (TrajectoryTopicBackend, SimulatedController, FakeClock)."""

    def make(joints, silent_after=None, stuck_after=None, config=TopicBackendConfig()):
        clock = FakeClock()
        controller = SimulatedController(clock, joints, silent_after, stuck_after)
        backend = TrajectoryTopicBackend(controller.publish, config, clock=clock, sleep=clock.sleep)
        controller.backend = backend
        backend.on_program_running(True)   # ur_robot_driver's External Control program runs
        clock.on_sleep.append(controller.tick)
        controller.tick()
        return backend, controller, clock

    return make


@pytest.fixture
def fake_clock():
    return FakeClock()
