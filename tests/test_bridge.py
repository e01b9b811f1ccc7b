"""The hardware bridge node in this process, with a hand-driven "device" socket on loopback:
what it binds to, which packets it takes, what it passes on, and its watchdog."""
from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
from ehs_interfaces.msg import EpisodeStatus
from ehs_interfaces.srv import StartEpisode
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rig_probe import ManualClock, rig_probe
from rig_probe import spin_until as _spin_until

from ehs_common.parameters import ParameterError
from ehs_episodes.node_parameters import ROS_BUILTIN, declared
from ehs_rig import rig_protocol as rp
from ehs_rig.bridge_node import BridgeNode
from ehs_rig.rig_driver import UdpDriver

KEY = b'a-shared-key-of-32-bytes-length!'


def _free_port() -> int:
    from ehs_episodes.processes import free_udp_port
    return free_udp_port()


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / 'rig.key'
    path.write_bytes(KEY)
    os.chmod(path, 0o600)
    return path



def _params(key_file: Path, bridge_port: int, device_port: int, **more) -> list[Parameter]:
    return [Parameter('key_file', value=str(key_file)), Parameter('bind_port', value=bridge_port),
            Parameter('device_port', value=device_port),
            *(Parameter(k, value=v) for k, v in more.items())]


def test_the_bridge_refuses_the_wildcard_address_and_a_missing_key(context, key_file) -> None:
    with pytest.raises(ParameterError, match='wildcard'):
        BridgeNode(context=context, parameter_overrides=_params(
            key_file, _free_port(), _free_port(), bind_host='0.0.0.0'))
    with pytest.raises(ParameterError, match='does not exist'):
        BridgeNode(context=context, parameter_overrides=_params(
            key_file.with_name('none'), _free_port(), _free_port()))
    with pytest.raises(ParameterError, match="clock_mode must be 'realtime'"):
        BridgeNode(context=context, parameter_overrides=_params(
            key_file, _free_port(), _free_port(), clock_mode='lockstep'))


class Device:
    """A hand-driven device: a socket at the bridge's configured device address, stamping its
    packets from ``clock`` (the test's, so that what is late does not depend on load)."""

    def __init__(self, bridge: tuple[str, int], host: str = '127.0.0.1', port: int = 0,
                 clock: ManualClock | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.bridge = bridge
        self.sender = rp.Sender(KEY)
        self.clock = clock or ManualClock()
        self.k = 0

    def measurement(self, force: float = 100.0, stamp_ns: int | None = None, flags: int = 0,
                    key: bytes = KEY, ack: int = 0) -> bytes:
        self.k += 1
        sender = self.sender if key == KEY else rp.Sender(key)
        return sender.packet(rp.MEASUREMENT, self.clock.ns() if stamp_ns is None
                             else stamp_ns, self.k, force, 1e6, 1e6, 0.0, flags, ack)

    def resets(self, ex: SingleThreadedExecutor, count: int = 1) -> list[rp.Packet]:
        """The RESETs the bridge sent, once ``count`` of them have come (spinning meanwhile)."""
        got: list[rp.Packet] = []
        _spin_until(ex, lambda: len(got.__iadd__(
            [p for p in self.commands() if p.kind == rp.RESET])) >= count)
        return got

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.bridge)

    def commands(self) -> list[rp.Packet]:
        f = rp.PacketFilter(KEY, self.bridge)
        out = []
        while True:
            try:
                data, src = self.sock.recvfrom(2048)
            except BlockingIOError:
                return out
            if (p := f.accept(data, src, self.clock.ns())) is not None:
                out.append(p)


def _bridge(context, key_file: Path, clock: ManualClock, bridge_port: int, device_port: int,
            **more) -> BridgeNode:
    """A bridge whose link and supervisor run on ``clock``."""
    driver = UdpDriver(KEY, ('127.0.0.1', bridge_port), ('127.0.0.1', device_port),
                       max_age_s=1e-3, clock_ns=clock.ns)  # the default: one 1 ms period
    return BridgeNode(driver=driver, clock=clock, context=context,
                      parameter_overrides=_params(key_file, bridge_port, device_port, **more))


def test_each_kind_of_hostile_packet_is_dropped_and_counted(context, key_file) -> None:
    bridge_port, device_port = _free_port(), _free_port()
    clock = ManualClock()  # still: nothing is ever late here
    dev = Device(('127.0.0.1', bridge_port), port=device_port, clock=clock)
    intruder = Device(('127.0.0.1', bridge_port), host='127.0.0.2', clock=clock)
    node = _bridge(context, key_file, clock, bridge_port, device_port)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    link = node.driver.link
    try:
        assert set(node._parameters) - ROS_BUILTIN == set(declared(node.get_name()))
        first = dev.measurement()
        dev.send(first)
        _spin_until(ex, lambda: link.accepted == 1)
        dev.send(first)                                   # duplicate
        dev.send(dev.measurement(key=b'an-attacker-guessed-this-key-xx!'))  # forged
        dev.send(dev.measurement()[:rp.BODY_SIZE])        # unauthenticated
        # Right key, wrong address, and a flood of large datagrams: the bridge's socket is
        # connected to the device, so the kernel drops them all before they take its buffer.
        intruder.send(intruder.measurement())
        for _ in range(200):
            intruder.send(os.urandom(60_000))
        dev.send(b'\x00' * 40)                            # malformed
        for _ in range(rp.WINDOW + 1):
            dev.send(dev.measurement())
        dev.send(first)                                   # replayed, much later
        _spin_until(ex, lambda: link.replayed == 1)
        assert (link.duplicated, link.forged, link.unauthenticated, link.wrong_source,
                link.malformed, link.replayed) == (1, 1, 1, 0, 1, 1)
        assert link.accepted == 1 + rp.WINDOW + 1
        # Between episodes the bridge holds 0 V towards the device, authenticated.
        heard: list[rp.Packet] = []
        _spin_until(ex, lambda: bool(heard.extend(dev.commands()) or heard), 2.0)
        assert all(p.kind == rp.COMMAND and p.a == 0.0 for p in heard)
    finally:
        node.destroy_node()
        dev.sock.close()
        intruder.sock.close()


def _answered_bridge(context, key_file: Path, answer_v: float) -> tuple:
    """A bridge on a still clock with 300-period watchdogs, its hand-driven device, and a
    probe answering each measurement with ``answer_v`` [V]: (clock, device, bridge, probe,
    executor, measurements, statuses)."""
    bridge_port, device_port = _free_port(), _free_port()
    clock = ManualClock()
    dev = Device(('127.0.0.1', bridge_port), port=device_port, clock=clock)
    node = _bridge(context, key_file, clock, bridge_port, device_port,
                   **{'safety.measurement_timeout_periods': 300,
                      'safety.command_timeout_periods': 300})
    probe, ex, got, status, _ = rig_probe(context, node, answer_v=answer_v)
    return clock, dev, node, probe, ex, got, status


def test_stale_samples_are_not_passed_on_and_a_silent_device_trips_the_watchdog(
        context, key_file) -> None:
    clock, dev, node, probe, ex, got, status = _answered_bridge(context, key_file, 1.5)
    link = node.driver.link
    try:
        assert node._on_start(StartEpisode.Request(duration_s=1.0),
                              StartEpisode.Response()).success
        dev.send(dev.measurement(force=10.0))
        # Answered before anything newer goes out (else its command would be too late).
        _spin_until(ex, lambda: len(got) == 1 and node.counts['commands_applied'] == 1)
        late = dev.measurement(force=20.0, stamp_ns=clock.ns() - 5_000_000)
        swapped_a, swapped_b = dev.measurement(force=30.0), dev.measurement(force=40.0)
        dev.send(late)        # 5 ms old by the device's clock, 1 ms allowed: stale
        dev.send(swapped_b)   # fresh
        dev.send(swapped_a)   # older than the one before: stale
        # Every packet read, and the fresh one answered.
        _spin_until(ex, lambda: link.accepted + link.dropped() == 4
                    and node.counts['commands_applied'] == 2)
        assert [m.force_n for m in got] == [10.0, 40.0]
        assert [m.sample for m in got] == [0, 1]
        assert (link.accepted, link.late, link.out_of_order) == (2, 1, 1)
        cmds = [p for p in dev.commands() if p.a == 1.5]
        assert [p.ref for p in cmds] == [1, 4]  # each command names the sample it answers
        # The device falls silent: 300 periods of the bridge's clock later it closes the valve.
        assert node.supervisor.fault is None
        clock.advance(0.3005)
        _spin_until(ex, lambda: any(s.status == EpisodeStatus.FAILED for s in status))
        fault = node.supervisor.fault
        assert fault.kind == 'measurement_watchdog' and 'no measurement' in status[-1].reason
        assert fault.time_s == clock()
        assert 'no measurement for 300.5 ms' in fault.reason
        zero = [p for p in dev.commands() if p.a == 0.0 and p.flags & rp.SAFE_HOLD]
        assert zero, 'the bridge did not send the safe 0 V'
    finally:
        node.destroy_node()
        probe.destroy_node()
        dev.sock.close()


def test_the_force_rate_is_taken_over_the_devices_samples_not_those_forwarded(
        context, key_file) -> None:
    """20 of the device's readings never reach the bridge (a stalled PC: dropped as late),
    then the force is 600 N higher: 600 N over the 30 device periods the rate window spans is
    20 kN/s, inside 50 kN/s; counted on the 10 samples forwarded it was 60 kN/s and the
    episode ended in a force-rate fault."""
    _clock, dev, node, probe, ex, got, status = _answered_bridge(context, key_file, 0.5)
    window = node.supervisor.window_samples
    try:
        assert node._on_start(StartEpisode.Request(duration_s=1.0),
                              StartEpisode.Response()).success
        for n in range(window + 2):
            dev.send(dev.measurement(force=100.0))
            _spin_until(ex, lambda n=n: node.counts['commands_applied'] == n + 1)
        dev.k += 20  # 20 of the device's readings that never came
        dev.send(dev.measurement(force=700.0))
        _spin_until(ex, lambda: node.counts['commands_applied'] == window + 3)
        assert [m.force_n for m in got][-1] == 700.0
        assert node.supervisor.fault is None, node.supervisor.fault
        assert not any(s.status == EpisodeStatus.FAILED for s in status)
    finally:
        node.destroy_node()
        probe.destroy_node()
        dev.sock.close()


def test_a_reset_acknowledgement_read_late_still_counts(context, key_file) -> None:
    """The device's first sample after a reset carries RESET_DONE; read too late to forward, it
    still ends the wait, so the episode's fresh samples flow (they did not, once)."""
    bridge_port, device_port = _free_port(), _free_port()
    clock = ManualClock()
    dev = Device(('127.0.0.1', bridge_port), port=device_port, clock=clock)
    node = _bridge(context, key_file, clock, bridge_port, device_port)
    probe, ex, got, _status, _ = rig_probe(context, node, answer_v=1.0)
    link = node.driver.link
    try:
        dev.send(dev.measurement())  # heard: the link's clock offset is learnt here
        _spin_until(ex, lambda: link.accepted == 1)
        assert node._reset_rig(0.0) is None
        (reset,) = dev.resets(ex)
        assert node._on_start(StartEpisode.Request(duration_s=1.0),
                              StartEpisode.Response()).success
        dev.send(dev.measurement(force=5.0, flags=rp.RESET_DONE, stamp_ns=clock.ns() - 10**7,
                                 ack=reset.ref))
        dev.send(dev.measurement(force=6.0))
        _spin_until(ex, lambda: len(got) == 1)
        assert link.late == 1 and [m.force_n for m in got] == [6.0]
    finally:
        node.destroy_node()
        probe.destroy_node()
        dev.sock.close()


def test_a_lost_reset_is_sent_again_as_the_same_request_until_acknowledged(context,
                                                                           key_file) -> None:
    """The device missed the RESET (or its acknowledgement was lost): every reset_retry_s of
    the bridge's clock it comes again, the same number each time; an acknowledgement of an
    older RESET does not count; the right one lets the episode's samples through and ends
    the retries."""
    bridge_port, device_port = _free_port(), _free_port()
    clock = ManualClock()
    dev = Device(('127.0.0.1', bridge_port), port=device_port, clock=clock)
    node = _bridge(context, key_file, clock, bridge_port, device_port)
    probe, ex, got, _status, _ = rig_probe(context, node, answer_v=1.0)
    try:
        dev.send(dev.measurement())
        _spin_until(ex, lambda: node.driver.link.accepted == 1)
        assert node._reset_rig(0.0) is None
        (first,) = dev.resets(ex)
        assert first.ref and first.a == 0.0
        step = node._opts.value.reset_retry_s * 1.01
        for n in (1, 2):  # lost: each retry_s of the bridge's clock, the same request again
            clock.advance(step)
            node._heartbeat()  # (the timer's callback, on the injected clock)
            (again,) = dev.resets(ex)
            assert (again.ref, node.counts['reset_retries']) == (first.ref, n)
        assert node._on_start(StartEpisode.Request(duration_s=1.0),
                              StartEpisode.Response()).success
        dev.send(dev.measurement(force=4.0, flags=rp.RESET_DONE, ack=first.ref - 1))  # older
        dev.send(dev.measurement(force=5.0, flags=rp.RESET_DONE, ack=first.ref))
        dev.send(dev.measurement(force=6.0))
        _spin_until(ex, lambda: len(got) == 2)
        assert [m.force_n for m in got] == [5.0, 6.0]
        clock.advance(step)  # acknowledged: no more
        node._heartbeat()
        assert node.counts['reset_retries'] == 2
    finally:
        node.destroy_node()
        probe.destroy_node()
        dev.sock.close()


def test_a_restarted_device_numbering_from_zero_is_taken_once_it_acknowledges_the_reset(
        context, key_file) -> None:
    """A box without a clock restarts and numbers from 1: its packets are replays to the
    bridge, until one acknowledges the RESET the bridge awaits; from then on its numbering is
    the device's (a restart, counted), and an old packet replayed is still refused: a replay,
    as its number belongs to the numbering left behind (were it taken for the device's next
    restart, the device's own packets would all be replays after it)."""
    bridge_port, device_port = _free_port(), _free_port()
    clock = ManualClock()
    dev = Device(('127.0.0.1', bridge_port), port=device_port, clock=clock)
    node = _bridge(context, key_file, clock, bridge_port, device_port)
    probe, ex, got, _status, _ = rig_probe(context, node, answer_v=1.0)
    link = node.driver.link
    try:
        old = dev.measurement()
        dev.send(old)
        _spin_until(ex, lambda: link.accepted == 1)
        dev.sender = rp.Sender(KEY, sequence=0)  # restarted without a clock
        dev.send(dev.measurement())
        _spin_until(ex, lambda: link.replayed == 1)
        assert node._reset_rig(0.0) is None
        (reset,) = dev.resets(ex)
        assert node._on_start(StartEpisode.Request(duration_s=1.0),
                              StartEpisode.Response()).success
        dev.send(dev.measurement(force=4.0, flags=rp.RESET_DONE, ack=reset.ref + 1))  # not it
        dev.send(dev.measurement(force=5.0, flags=rp.RESET_DONE, ack=reset.ref))
        dev.send(dev.measurement(force=6.0))
        dev.send(old)
        dev.send(dev.measurement(force=7.0))
        _spin_until(ex, lambda: len(got) == 3 and link.replayed == 3)
        assert [m.force_n for m in got] == [5.0, 6.0, 7.0]
        assert link.restarts == 1
    finally:
        node.destroy_node()
        probe.destroy_node()
        dev.sock.close()


def test_a_reset_never_acknowledged_refuses_the_start_naming_it(context, key_file) -> None:
    bridge_port, device_port = _free_port(), _free_port()
    clock = ManualClock()
    dev = Device(('127.0.0.1', bridge_port), port=device_port, clock=clock)
    node = _bridge(context, key_file, clock, bridge_port, device_port)
    probe, ex, _got, _status, _ = rig_probe(context, node, answer_v=1.0)
    try:
        dev.send(dev.measurement())
        _spin_until(ex, lambda: node.driver.link.accepted == 1)
        o = node._opts.value
        t0, step, n = clock(), o.reset_retry_s * 1.01, 0
        assert node._reset_rig(0.0) is None
        while clock() - t0 + step <= o.reset_timeout_s:
            clock.advance(step)
            node._heartbeat()  # (the timer's callback, on the injected clock)
            n += 1
            assert node.counts['reset_retries'] == n
        clock.advance(step)  # past the deadline: no more
        node._heartbeat()
        assert node.counts['reset_retries'] == n == int(o.reset_timeout_s / step)
        res = node._on_start(StartEpisode.Request(duration_s=1.0), StartEpisode.Response())
        assert not res.success and 'never acknowledged the RESET' in res.message, res.message
        # A new reset starts over.
        assert node._reset_rig(0.0) is None
        assert node._on_start(StartEpisode.Request(duration_s=1.0),
                              StartEpisode.Response()).success
    finally:
        node.destroy_node()
        probe.destroy_node()
        dev.sock.close()
