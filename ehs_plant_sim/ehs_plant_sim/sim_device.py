"""A simulated rig I/O box: the plant model behind the UDP protocol, in real time, on loopback.

It does what the microcontroller of a real rig does: every period it samples force and both
pressures and sends them, and it holds the latest authenticated valve command (zero-order
hold, applied from the next period). Its own watchdog puts the valve at 0 V when no command
comes for ``watchdog_s``: that is what holds the valve when the bridge process dies.
For tests it can impair its own stream (drop, duplicate, swap, delay packets). No rclpy.

Run it alone: ``ros2 run ehs_plant_sim sim_device --key-file KEY`` (``--help`` for more; the
command line is ``ehs_plant_sim.device_main``, which also runs the C device).
"""
from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from ehs_common.parameters import PlantParameters, SimulationSettings
from ehs_plant_sim.rig_effects import PAPER, RigEffects
from ehs_plant_sim.simulator import PlantFault, PlantSimulator
from ehs_rig import rig_protocol as rp

DEVICE_ADDRESS, BRIDGE_ADDRESS = rp.DEVICE_ADDRESS, rp.BRIDGE_ADDRESS


@dataclass(frozen=True)
class Impairments:
    """Deterministic faults on the device's own measurement stream (0 = off)."""

    drop_every: int = 0       # never send every Nth measurement (lost)
    duplicate_every: int = 0  # send every Nth measurement twice (duplicated)
    swap_every: int = 0       # send every Nth measurement after the next one (out of order)
    late_every: int = 0       # stamp every Nth measurement 5 periods in the past (late)


class SimulatedDevice:
    """The plant simulator behind the protocol; :meth:`run` blocks until :meth:`stop`."""

    def __init__(self, key: bytes, bind: tuple[str, int] = DEVICE_ADDRESS,
                 bridge: tuple[str, int] = BRIDGE_ADDRESS, watchdog_s: float = 0.02,
                 params: PlantParameters | None = None,
                 settings: SimulationSettings | None = None,
                 impairments: Impairments = Impairments(),
                 effects: RigEffects = PAPER, clock_ppm: float = 0.0) -> None:
        self.sim = PlantSimulator(params or PlantParameters(), settings or SimulationSettings(),
                                  effects)
        self.period_s = self.sim.settings.period_s
        self.watchdog_s = watchdog_s
        self.impairments = impairments
        # The device's own clock runs this many parts per million fast (negative: slow) of the
        # host's: what it stamps and dates packets with, as a crystal off its nominal does.
        self.clock_ppm = clock_ppm
        self._bridge = rp.check_endpoint(*bridge, 'bridge')
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(rp.check_endpoint(*bind, 'device'))
        self._sock.setblocking(False)
        self._filter = rp.PacketFilter(key, self._bridge, max_age_s=0.5)
        self._sender = rp.Sender(key)
        self._stop = threading.Event()
        self.voltage_v = 0.0           # what the valve holds now [V]
        self._command_v = 0.0
        self._last_command_s = -math.inf
        self._reset_done = False
        self._reset_ack = 0     # the number of the RESET the next measurement acknowledges
        self._last_reset = 0    # the number of the RESET last obeyed
        self._watchdog_on = False
        self._safe_hold_on = False
        self._held: bytes | None = None
        self.sample = 0
        # (monotonic time [s], reason) each time the valve is put at 0 V by a safety path.
        self.zero_events: list[tuple[float, str]] = []
        # Told when the valve goes to 0 V (monotonic time [s], why) and when commands release
        # it again (a test compares these times with the moment it killed a process).
        self.on_zero: Callable[[float, str], None] | None = None
        self.on_release: Callable[[float], None] | None = None
        self.plant_faults = 0
        self.commands = 0
        # -1: a miswired valve (the plant gets the command's negative, the box reports the
        # command): what `rig check`'s polarity test must refuse.
        self.valve_sign = 1.0

    @property
    def counters(self) -> rp.LinkCounters:
        """What the device's receiver saw from the bridge."""
        return self._filter.counters

    def stop(self) -> None:
        """Make :meth:`run` return after the current period."""
        self._stop.set()

    def close(self) -> None:
        """Release the socket."""
        self._sock.close()

    def run(self, duration_s: float = math.inf) -> None:
        """Sample, send and apply commands every period until stopped (or ``duration_s``)."""
        start = next_tick = time.monotonic()
        while not self._stop.is_set() and time.monotonic() - start < duration_s:
            self.tick(time.monotonic())
            next_tick += self.period_s
            delay = next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -10 * self.period_s:
                next_tick = time.monotonic()  # fell far behind (machine stalled): resync

    def tick(self, now_s: float) -> None:
        """One period: read commands, run the watchdog, advance the plant, send a sample."""
        self._receive(now_s)
        safe = self._last_command_s + self.watchdog_s < now_s
        v = 0.0 if safe else self._command_v
        if safe and not self._watchdog_on and self._last_command_s > -math.inf:
            self._zeroed(now_s, 'device watchdog')
        elif self._watchdog_on and not safe and self.on_release is not None:
            self.on_release(now_s)
        self._watchdog_on = safe
        self.voltage_v = v
        try:
            self.sim.advance(self.valve_sign * v)
        except PlantFault:
            self.plant_faults += 1  # the piston hit an end stop: put it back at rest, go on
            self.sim.reset(0.0)
        self.sample += 1
        s = self.sim.measure()
        flags = (rp.DEVICE_WATCHDOG if safe else 0) | (rp.RESET_DONE if self._reset_done else 0)
        ack = self._reset_ack if self._reset_done else 0
        self._reset_done = False
        self._send_measurement(now_s, s.force_n, s.p1_pa, s.p2_pa, flags, ack)

    def _receive(self, now_s: float) -> None:
        while True:
            try:
                data, source = self._sock.recvfrom(2048)
            except BlockingIOError:
                return
            except OSError:
                return  # e.g. ICMP port unreachable reported on a connected path
            p = self._filter.accept(data, source, self._stamp_ns(now_s))
            if p is None:
                continue
            if p.kind == rp.COMMAND:
                self.commands += 1
                v = p.a if math.isfinite(p.a) else 0.0
                limit = self.sim.settings.voltage_limit_v
                self._command_v = min(max(v, -limit), limit)
                self._last_command_s = now_s
                hold = bool(p.flags & rp.SAFE_HOLD)
                if hold and not self._safe_hold_on:
                    self._zeroed(now_s, 'bridge safe hold')
                self._safe_hold_on = hold
            elif p.kind == rp.HEARTBEAT:
                self._command_v, self._last_command_s = 0.0, now_s
            elif p.kind == rp.RESET and math.isfinite(p.a) and \
                    abs(p.a) < self.sim.params.max_force_n:
                # A retry of the RESET last obeyed is acknowledged again, not obeyed again.
                if p.ref == 0 or p.ref != self._last_reset:
                    self.sim.reset(p.a)
                    self._command_v = self.voltage_v = 0.0
                    self._last_reset = p.ref
                self._reset_done, self._reset_ack = True, p.ref

    def _stamp_ns(self, now_s: float) -> int:
        """``now_s`` [s] on the device's own clock [ns]."""
        return round(now_s * 1e9 * (1.0 + self.clock_ppm * 1e-6))

    def _zeroed(self, now_s: float, reason: str) -> None:
        self.zero_events.append((now_s, reason))
        if self.on_zero is not None:
            self.on_zero(now_s, reason)

    def _send_measurement(self, now_s: float, force: float, p1: float, p2: float,
                          flags: int, ack: int = 0) -> None:
        imp, k = self.impairments, self.sample
        stamp = self._stamp_ns(now_s)  # the tick's time: the caller's clock (tests inject it)
        if imp.late_every and k % imp.late_every == 0:
            stamp -= int(5 * self.period_s * 1e9)
        data = self._sender.packet(rp.MEASUREMENT, stamp, k, force, p1, p2, self.voltage_v,
                                   flags, ack)
        if imp.drop_every and k % imp.drop_every == 0:
            return
        if imp.swap_every and k % imp.swap_every == 0:
            self._held = data
            return
        self._sendto(data)
        if imp.duplicate_every and k % imp.duplicate_every == 0:
            self._sendto(data)
        if self._held is not None:
            self._sendto(self._held)
            self._held = None

    def _sendto(self, data: bytes) -> None:
        try:
            self._sock.sendto(data, self._bridge)
        except OSError:
            pass  # nobody listens yet: a UDP box keeps sending regardless
