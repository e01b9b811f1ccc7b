"""ROS node bridging the graph to a real rig's I/O over the UDP protocol of :mod:`.rig_protocol`.

Same topics, services and parameters as ``plant_sim`` in ``realtime`` mode (it has no ground
truth). The device sets the pace: each fresh, authentic measurement packet becomes one
``ehs/measurement`` sample of the episode; the valve command that answers it goes back at
once. Stale data never reaches the controller: lost, late, duplicated, out-of-order, forged,
replayed, unauthenticated and foreign packets are dropped and counted on ``diagnostics``.
The supervisor's watchdogs run in the receiver thread: a silent device, or a graph that stops
answering, closes the valve within ``safety.*_timeout_periods``. Between episodes the bridge
sends 0 V every ``heartbeat_s`` so the device's own watchdog, which holds the valve if this
process dies, stays quiet.

``ros2 run ehs_plant_sim rig_bridge --ros-args -p key_file:=KEY`` (and ``sim_device`` for a
simulated rig behind the same protocol).
"""
from __future__ import annotations

import dataclasses
import math
import socket
import sys
import threading
import time
from dataclasses import dataclass

from ehs_interfaces.msg import EpisodeStatus, ValveCommand

from . import rig_protocol as rp
from . import topics
from .parameters import ParameterError, positive, setting
from .rig_node import RigNode
from .ros_common import RecordParameters, run_nodes, unmatched_links
from .sim_device import BRIDGE_ADDRESS, DEVICE_ADDRESS


@dataclass(frozen=True)
class BridgeOptions:
    """Where the device is, how packets are authenticated, and what is stale."""

    clock_mode: str = setting('realtime', 'realtime only: a rig cannot wait for the graph')
    bind_host: str = setting(BRIDGE_ADDRESS[0], 'IPv4 address the bridge binds to: the '
                             'interface facing the rig (the wildcard 0.0.0.0 is refused)')
    bind_port: int = setting(BRIDGE_ADDRESS[1], 'UDP port the bridge binds to', 1, 65535)
    device_host: str = setting(DEVICE_ADDRESS[0], 'IPv4 address of the rig I/O box; packets '
                               'from any other address are dropped')
    device_port: int = setting(DEVICE_ADDRESS[1], 'UDP port of the rig I/O box', 1, 65535)
    key_file: str = setting('', 'file holding the shared HMAC-SHA256 key (>= 16 bytes, '
                            'chmod 600); required')
    max_age_periods: float = positive(1.0, 'a measurement older than this (by the device '
                                      'clock, offset-corrected) is stale and dropped [periods]',
                                      1000.0)
    device_silent_s: float = positive(0.5, 'reset refused when the device was not heard for '
                                      'this long [s]', 60.0)
    heartbeat_s: float = positive(0.01, 'between episodes, send 0 V this often [s]', 1.0)

    def cross_checks(self) -> list[str]:
        """Realtime only, explicit addresses, and a key file."""
        out = []
        if self.clock_mode != 'realtime':
            out.append(f"clock_mode must be 'realtime' for a bridge, got {self.clock_mode!r}")
        for what, host, port in (('bind', self.bind_host, self.bind_port),
                                 ('device', self.device_host, self.device_port)):
            try:
                rp.check_endpoint(host, port, what)
            except rp.ProtocolError as exc:
                out.append(str(exc))
        if not self.key_file:
            out.append('key_file is required: every packet is authenticated')
        return out


class BridgeNode(RigNode):
    """The rig's I/O behind the same topic contract as the simulator."""

    def __init__(self, **kwargs) -> None:
        super().__init__(topics.BRIDGE_NODE, **kwargs)
        self._opts = RecordParameters(self, BridgeOptions())
        o = self._opts.value
        period = self._sim_params.value.period_s
        try:
            key = rp.load_key(o.key_file)
        except rp.ProtocolError as exc:
            raise ParameterError(f'{self.get_name()}: {exc}') from None
        self.device = (o.device_host, o.device_port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((o.bind_host, o.bind_port))
        except OSError as exc:
            self._sock.close()
            raise ParameterError(f'{self.get_name()}: cannot bind {o.bind_host}:{o.bind_port}: '
                                 f'{exc}') from None
        self._sock.settimeout(period)
        self._filter = rp.PacketFilter(key, self.device, max_age_s=o.max_age_periods * period)
        self._sender = rp.Sender(key)
        self._last_heard = -math.inf
        self._awaiting_reset = False
        self._pending: tuple[int, int] | None = None  # (sample, device's sample counter)
        self._answered = -1
        self.counts.update({'commands_rejected': 0, 'device_watchdog_reports': 0,
                            'packets_sent': 0})
        self.create_timer(o.heartbeat_s, self._heartbeat)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive_loop, name='rig-udp', daemon=True)
        self._thread.start()

    @property
    def link(self) -> rp.LinkCounters:
        """What the bridge's receiver saw from the device."""
        return self._filter.counters

    def destroy_node(self) -> None:
        """Stop the receiver, hold 0 V one last time, close the socket."""
        self._stop.set()
        self._thread.join(1.0)
        self._send(0.0, 0, rp.SAFE_HOLD)
        self._sock.close()
        super().destroy_node()

    # -- RigNode ----------------------------------------------------------------------------
    def _extra_diagnostics(self) -> dict:
        quiet = time.monotonic() - self._last_heard
        return {**dataclasses.asdict(self.link), 'device': '%s:%d' % self.device,
                'device_quiet_s': f'{quiet:.3f}'}

    def _extra_links(self, expect_recorder: bool) -> str | None:
        quiet = time.monotonic() - self._last_heard
        if quiet > self._opts.value.device_silent_s:
            return (f'waiting for the device at {self.device[0]}:{self.device[1]}: nothing '
                    f'authentic heard for {quiet:.3g} s (dropped so far: {self.link.dropped()})')
        rec = int(expect_recorder)
        return unmatched_links({self._pub_meas: 1 + rec, self._pub_clock: rec},
                               {self._sub_cmd: 1})

    def _reset_rig(self, initial_force_n: float) -> str | None:
        # A simulated device rests at the force; a real one may run a homing routine. Either
        # way samples are forwarded only from its acknowledgement (RESET_DONE) on.
        self._awaiting_reset = True
        self._pending, self._answered = None, -1
        self._sock.sendto(self._sender.packet(rp.RESET, time.monotonic_ns(), 0,
                                              initial_force_n), self.device)
        return None

    def _begin(self) -> None:
        self.supervisor.arm(time.monotonic())

    def _valve_zero(self) -> None:
        self._send(0.0, 0, rp.SAFE_HOLD if self.supervisor.fault else 0)

    # -- the device -------------------------------------------------------------------------
    def _send(self, voltage_v: float, ref: int, flags: int = 0) -> None:
        try:
            self._sock.sendto(self._sender.packet(rp.COMMAND, time.monotonic_ns(), ref,
                                                  voltage_v, flags=flags), self.device)
            self.counts['packets_sent'] += 1
        except OSError:
            pass  # closed at shutdown, or nobody listens: the device's watchdog holds

    def _heartbeat(self) -> None:
        with self._lock:
            if not self._running:
                self._valve_zero()

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, source = self._sock.recvfrom(2048)
            except (TimeoutError, socket.timeout):
                data = None
            except OSError:
                return  # socket closed
            now = time.monotonic()
            with self._lock:
                if data is not None:
                    p = self._filter.accept(data, source, time.monotonic_ns())
                    if p is not None and p.kind == rp.MEASUREMENT:
                        self._on_measurement(p, now)
                if self._running and self.supervisor.watchdog(now) is not None:
                    self._fault_detected()

    def _on_measurement(self, p: rp.Packet, now: float) -> None:
        self._last_heard = now
        if p.flags & rp.DEVICE_WATCHDOG and self._running:
            self.counts['device_watchdog_reports'] += 1
        if self._awaiting_reset:
            if not p.flags & rp.RESET_DONE:
                return
            self._awaiting_reset = False
        if not self._running:
            return
        k = self._episode_samples
        if not self.supervisor.measurement(k, p.a, p.b, p.c, now):
            self._fault_detected()
            return
        self._flush_deferred()  # the previous sample's clock, if its command never came
        self._pending = (k, p.ref)
        self.latency.sent(k, now)
        self._publish_measurement(k, self.get_clock().now().nanoseconds, p.a, p.b, p.c,
                                  defer=True)
        if self._episode_samples >= self._samples:
            self._finish(EpisodeStatus.COMPLETED, '')

    def _on_command(self, msg: ValveCommand) -> None:
        now = time.monotonic()
        with self._lock:
            v = self.supervisor.command(msg.voltage_v, now)
            if not self.supervisor.ok:
                self.counts['commands_rejected'] += 1
                self._fault_detected()
                return
            pending = self._pending
            if self._running:
                self.latency.answered(msg.sample, now)
            if not self._running or pending is None or msg.sample != pending[0] \
                    or msg.sample <= self._answered:
                # Late (a newer sample is out) or repeated: never sent, the valve would get
                # a command computed from stale data.
                self.counts['commands_unexpected'] += 1
                return
            self._answered = msg.sample
            self._send(v, pending[1])
            self.counts['commands_applied'] += 1
            self._flush_deferred()


def main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_plant_sim rig_bridge --ros-args -p key_file:=KEY``."""
    sys.exit(run_nodes([BridgeNode], args))
