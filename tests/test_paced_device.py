"""The simulated device paced by compiled code (``sim_device --impl compiled``): each reading it
sends is the simulator's for the voltage it reports having applied, to the last bit, across
noise blocks, a RESET, the device's watchdog and a plant fault; what it cannot hold is refused.

The device ticks on its own clock in a thread; the test answers each reading and checks what
came, so no result depends on whether an answer arrived in its period."""
from __future__ import annotations

import copy
import itertools
import math
import select
import socket
import threading
import time
from collections.abc import Callable

import pytest

from ehs_common.parameters import SimulationSettings
from ehs_plant_sim.paced_device import NOISE_BLOCK, PacedDevice
from ehs_plant_sim.rig_effects import PROFILES, profile_defaults
from ehs_plant_sim.simulator import PlantFault, PlantSimulator
from ehs_rig import rig_protocol as rp

pytestmark = pytest.mark.pure

KEY = b'0123456789abcdef0123456789abcdef'
REST_FORCE_N, RESET_NUMBER = 300.0, 5


class _Bridge:
    """The bridge's end of the link: answers readings, keeps every one."""

    def __init__(self, device: tuple[str, int]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(('127.0.0.1', 0))
        self.address = self.sock.getsockname()
        self.device = device
        self.filter = rp.PacketFilter(KEY, device)
        self.sender = rp.Sender(KEY)
        self.readings: list[rp.Packet] = []

    def reading(self) -> rp.Packet:
        assert select.select([self.sock], [], [], 30.0)[0], 'the device fell silent'
        data, source = self.sock.recvfrom(2048)
        p = self.filter.accept(data, source, time.monotonic_ns())
        assert p is not None and p.kind == rp.MEASUREMENT, self.filter.counters
        self.readings.append(p)
        return p

    def send(self, kind: int, a: float = 0.0, ref: int = 0) -> None:
        self.sock.sendto(self.sender.packet(kind, time.monotonic_ns(), ref, a), self.device)

    def until(self, done: Callable[[rp.Packet], bool], answer: Callable[[int], float | None]
              ) -> None:
        """Readings answered with ``answer(k)`` V (None: no answer) until ``done`` (within
        5000 of them)."""
        start = len(self.readings)
        while not done(self.reading()):
            assert len(self.readings) - start < 5000, 'the device never got there'
            if (v := answer(len(self.readings))) is not None:
                self.send(rp.COMMAND, v)


def test_the_compiled_device_reads_what_the_simulator_reads_for_the_voltages_it_applied() -> None:
    settings = SimulationSettings(seed=3)  # (noise on: the noise rows are checked too)
    port = rp.kernel_udp_port()
    bridge = _Bridge(('127.0.0.1', port))
    dev = PacedDevice(KEY, ('127.0.0.1', port), bridge.address, 0.02, settings=settings)
    dev.sim.reset(0.0)
    twin = copy.deepcopy(dev.sim)
    runner = threading.Thread(target=dev.run)
    runner.start()
    try:
        sine = lambda k: 3.0 * math.sin(k / 40.0)  # noqa: E731
        bridge.until(lambda p: len(bridge.readings) > NOISE_BLOCK + 100, sine)  # two blocks
        bridge.send(rp.RESET, REST_FORCE_N, RESET_NUMBER)
        bridge.until(lambda p: bool(p.flags & rp.RESET_DONE), sine)
        bridge.until(lambda p: bool(p.flags & rp.DEVICE_WATCHDOG), lambda k: None)
        bridge.until(lambda p: not p.flags & rp.DEVICE_WATCHDOG, sine)
        bridge.until(lambda p: dev.plant_faults > 0, lambda k: -10.0)  # to the stroke's end
        bridge.until(lambda p: len(bridge.readings) % 50 == 0, sine)
    finally:
        dev.stop()
        runner.join(60.0)
        dev.close()
        bridge.sock.close()
    assert not runner.is_alive()
    faults = _replay(twin, bridge.readings)
    assert faults == dev.plant_faults >= 1  # (more, if this process stalled at -10 V)
    # One 0 V event for each time the device's watchdog took the valve (a command held up
    # more than 20 ms, as the silence does; so may a stall of this process).
    flagged = [bool(m.flags & rp.DEVICE_WATCHDOG) for m in bridge.readings]
    onsets = sum(1 for a, b in itertools.pairwise(flagged) if b and not a)
    assert [why for _, why in dev.zero_events] == ['device watchdog'] * onsets and onsets
    assert dev.commands > NOISE_BLOCK and dev.counters.dropped() == 0, dev.counters


def _replay(sim: PlantSimulator, readings: list[rp.Packet]) -> int:
    """Each reading against the simulator's, advanced by the voltage the reading says the
    valve held (a plant fault rests it at 0 N, as the devices do); the faults seen."""
    faults = 0
    for k, m in enumerate(readings):
        assert m.ref == readings[0].ref + k, 'a reading was lost'  # (no gap to replay over)
        if m.flags & rp.RESET_DONE:
            assert m.ack == RESET_NUMBER
            sim.reset(REST_FORCE_N)
        try:
            sim.advance(m.d)
        except PlantFault:
            faults += 1
            sim.reset(0.0)
        assert (m.a, m.b, m.c) == tuple(sim.measure()), k
    return faults


def test_the_compiled_device_refuses_sensors_it_does_not_model() -> None:
    rig = next(p for p in PROFILES if p != 'paper')
    with pytest.raises(ValueError, match='plain sensors'):
        PacedDevice(KEY, ('127.0.0.1', rp.kernel_udp_port()), ('127.0.0.1', 9),
                    effects=profile_defaults(rig)[1])
