"""The I/O box's side of the protocol in C99 (ehs_device/): its HMAC and packing byte for byte
against Python's, its receiver's verdicts against the bridge's, the simulated device on the C
library against the Python one to the last byte of every measurement, the POSIX example
device on a real socket, and a bridge episode against the C device."""
from __future__ import annotations

import hashlib
import hmac
import math
import select
import signal
import socket
import subprocess
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from ehs_episodes.processes import free_udp_port
from ehs_plant_sim import c_device as cd
from ehs_plant_sim.sim_device import SimulatedDevice
from ehs_rig import rig_protocol as rp

KEY = b'0123456789abcdef0123456789abcdef'  # the key file's text bytes, as load_key gives them
PERIOD_S = 1e-3
u64 = st.integers(0, 2**64 - 1)
f64 = st.floats(allow_nan=True, allow_infinity=True, width=64)


@pytest.mark.parametrize('key_bytes', [1, 16, 32, 63, 64, 65, 100, 200])
def test_hmac_sha256_is_pythons_for_every_padding_case(key_bytes: int) -> None:
    # Lengths either side of each SHA-256 padding boundary (55/56, 63/64 bytes in a block) and
    # keys longer than a block (hashed first).
    key = bytes(range(256))[:key_bytes]
    for n in (0, 1, 55, 56, 57, 63, 64, 65, 88, 119, 120, 128, 1000):
        data = bytes((7 * i + key_bytes) % 256 for i in range(n))
        assert cd.hmac_sha256(key, data) == hmac.new(key, data, hashlib.sha256).digest(), n


@settings(max_examples=300, deadline=None)
@given(kind=st.sampled_from(rp.KINDS), flags=st.integers(0, 2**16 - 1), seq=u64, stamp=u64,
       ref=u64, a=f64, b=f64, c=f64, d=f64)
def test_every_packet_kind_packs_to_the_same_bytes_in_c_and_python(
        kind: int, flags: int, seq: int, stamp: int, ref: int, a: float, b: float, c: float,
        d: float) -> None:
    p = rp.Packet(kind, flags, seq, stamp, ref, a, b, c, d)
    assert cd.pack(p, KEY) == rp.encode(p, KEY)


def _filters() -> tuple[cd.Filter, rp.PacketFilter]:
    f = cd.Filter()
    cd.library().ehs_filter_init(f)
    return f, rp.PacketFilter(KEY, ('127.0.0.1', 1), max_age_s=0.5)


def test_the_c_receiver_gives_the_bridges_verdict_on_every_kind_of_bad_packet() -> None:
    """Forged, unauthenticated, oversized, truncated, foreign, duplicated, replayed, out of
    order, late and restarted: the same outcome and the same counts as rig_protocol's."""
    c_filter, py_filter = _filters()
    peer, stranger = ('127.0.0.1', 1), ('127.0.0.1', 2)
    t0 = 10**12

    def packet(seq: int, stamp: int, a: float = 1.0, key: bytes = KEY) -> bytes:
        return rp.encode(rp.Packet(rp.COMMAND, 0, seq, stamp, seq, a), key)

    good = packet(1000, t0)
    wrong_kind = bytearray(packet(1001, t0))
    wrong_kind[5] = 9
    wrong_kind[88:] = hmac.new(KEY, bytes(wrong_kind[:88]), hashlib.sha256).digest()
    cases = [  # (datagram, source, arrival [ns], outcome)
        (good, peer, t0 + 50_000, 'accepted'),
        (good, stranger, t0 + 60_000, 'wrong_source'),
        (packet(1001, t0, key=b'another key of 32 bytes, wrong!!'), peer, t0, 'forged'),
        (good[:rp.BODY_SIZE], peer, t0, 'unauthenticated'),
        (good + b'\0', peer, t0, 'malformed'),        # oversized
        (good[:100], peer, t0, 'malformed'),          # truncated
        (b'XXXX' + good[4:], peer, t0, 'malformed'),  # no magic
        (bytes(wrong_kind), peer, t0, 'malformed'),   # authentic, unknown kind
        (good, peer, t0 + 70_000, 'duplicated'),
        (packet(1003, t0 + 2_000_000), peer, t0 + 2_050_000, 'accepted'),  # 1002 lost
        (packet(1003, t0 + 2_000_000), peer, t0 + 2_055_000, 'duplicated'),  # (beside a gap)
        (packet(1002, t0 + 1_000_000), peer, t0 + 2_060_000, 'out_of_order'),
        (packet(1004, t0 + 3_000_000), peer, t0 + 603_050_000, 'late'),  # 0.6 s on the way
        (packet(900, t0), peer, t0 + 4_000_000, 'replayed'),
        (packet(1005 + 200_000, t0 + 5_000_000), peer, t0 + 5_050_000, 'accepted'),  # restart
        # (the new numbering's packet before it, late: seen, not a loss taken back)
        (packet(1004 + 200_000, t0 + 5_000_000), peer, t0 + 5_060_000, 'duplicated'),
    ]
    for i, (data, source, now, outcome) in enumerate(cases):
        got, packet_c = cd.c_filter_accept(c_filter, KEY, data, source == peer, now, 0.5)
        packet_py = py_filter.accept(data, source, now)
        assert got == outcome, (i, got, outcome)
        assert packet_c == packet_py, i
    assert cd.counters_of(c_filter.counters) == py_filter.counters
    # (1001 came only forged or unreadable: lost; 1002 came, out of order)
    assert py_filter.counters.lost == 1 and py_filter.counters.restarts == 1


class _Bench:
    """A bridge's socket in front of devices on loopback, the test's clock in its hands."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(('127.0.0.1', 0))
        self.sender = rp.Sender(KEY)
        self.address = self.sock.getsockname()

    def send(self, devices: list[SimulatedDevice], kind: int, now_ns: int, a: float = 0.0,
             flags: int = 0, key: bytes = KEY, ref: int = 0) -> None:
        seq = self.sender.sequence + 1
        data = rp.encode(rp.Packet(kind, flags, seq, now_ns, ref, a), key)
        self.sender.sequence = seq
        for dev in devices:
            self.sock.sendto(data, dev._sock.getsockname())
            # (loopback delivers at once; wait for it all the same: a condition, no sleep)
            assert select.select([dev._sock], [], [], 10.0)[0]

    def measurements(self, n: int) -> dict[int, bytes]:
        """The next ``n`` datagrams, by the device port that sent them."""
        out = {}
        for _ in range(n):
            assert select.select([self.sock], [], [], 10.0)[0]
            data, source = self.sock.recvfrom(2048)
            out[source[1]] = data
        return out


# 20.5 ms: commands come on the period's edges, so no period ends exactly at the watchdog's
# time (where the Python device's float seconds and the C device's integer nanoseconds may
# round either way).
WATCHDOG_S = 0.0205


def _devices(bench: _Bench) -> list[SimulatedDevice]:
    """A Python and a C device with the same plant, noise seed and first sequence number, on
    ports the kernel picks. A fresh clone's run once counted a datagram from elsewhere on one
    device alone (``wrong_source``): every test of the process shares this domain's slice of
    ports (free_udp_port goes round 19 of them), so a sender an earlier test left behind is
    the likely source; the kernel never hands those ports out itself."""
    devs = [kind(KEY, ('127.0.0.1', rp.kernel_udp_port()), bench.address, WATCHDOG_S)
            for kind in (SimulatedDevice, cd.CDevice)]
    first = devs[0]._sender.sequence
    devs[1]._dev.sequence = first
    for dev in devs:
        dev.sim.reset(0.0)
    return devs


def test_the_c_device_sends_what_the_python_device_sends_to_the_last_byte() -> None:
    """The same datagrams in, the same periods on an injected clock: commands, a voltage
    beyond the rating, a NaN, a forged command, SAFE_HOLD, a heartbeat, a RESET, and a silence
    the watchdog ends. Every measurement is byte-identical, the watchdog puts 0 V on the
    valve at the first period more than 20.5 ms after the last command (21 periods at 1 kHz),
    and both devices log the same 0 V events."""
    bench = _Bench()
    devs = _devices(bench)
    script = {5: (rp.COMMAND, 2.5, 0), 6: (rp.COMMAND, 30.0, 0), 7: (rp.COMMAND, math.nan, 0),
              8: (rp.COMMAND, 1.5, 0), 9: ('forged', 9.0, 0), 12: (rp.COMMAND, 0.0, rp.SAFE_HOLD),
              13: (rp.COMMAND, -1.0, 0), 14: (rp.HEARTBEAT, 0.0, 0), 15: (rp.COMMAND, 0.75, 0),
              40: (rp.RESET, 400.0, 7), 41: (rp.COMMAND, 0.5, 0),  # silent from 42 on
              50: (rp.RESET, 1500.0, 7)}  # (a retry of RESET 7: acknowledged, not obeyed)
    flagged, acknowledged = [], {}
    try:
        for k in range(90):
            now_s = 100.0 + k * PERIOD_S
            if k in script:
                kind, a, flags = script[k]
                forged, ref = kind == 'forged', flags if kind == rp.RESET else 0
                bench.send(devs, rp.COMMAND if forged else kind, round(now_s * 1e9), a,
                           0 if ref else flags, b'not the key, but 32 bytes long..' if forged
                           else KEY, ref)
            for dev in devs:
                dev.tick(now_s)
            got = bench.measurements(2)
            py, c = (got[d._sock.getsockname()[1]] for d in devs)
            assert c == py, k
            m = rp.Packet(*struct_fields(py))
            if m.flags & rp.DEVICE_WATCHDOG:
                flagged.append(k)
                assert m.d == 0.0
            if m.flags & rp.RESET_DONE:
                acknowledged[k] = (m.ack, m.a)
        assert all(dev.voltage_v == 0.0 for dev in devs)
        # RESET 7 acknowledged twice, obeyed once: the rig rests at 400 N, not 1500 N.
        assert {k: ack for k, (ack, _) in acknowledged.items()} == {40: 7, 50: 7}
        assert all(abs(force - 400.0) < 200.0 for _, force in acknowledged.values()), acknowledged
        assert devs[0].zero_events == devs[1].zero_events
        assert [(round((t - 100.0) / PERIOD_S), why) for t, why in devs[0].zero_events] == \
            [(12, 'bridge safe hold'), (36, 'device watchdog'), (62, 'device watchdog')]
        assert devs[0].counters == devs[1].counters and devs[1].counters.forged == 1
        # 0 V before the first command, and from 21 periods after a command to the next one
        # (15 to 40, and after the last one, at 41).
        assert flagged == [*range(5), *range(36, 41), *range(62, 90)], flagged
    finally:
        for dev in devs:
            dev.close()
        bench.sock.close()


def struct_fields(data: bytes) -> tuple:
    """A datagram's packet fields (kind, flags, sequence, timestamp, ref, a, b, c, d, ack)."""
    import struct
    return struct.unpack('<5xBHQQQddddQ', data[:72])


def test_a_c_device_refuses_what_it_cannot_hold() -> None:
    bench = _Bench()
    try:
        with pytest.raises(rp.ProtocolError, match='16 to 64 bytes'):
            cd.CDevice(KEY * 3, ('127.0.0.1', free_udp_port()), bench.address)
        from ehs_plant_sim.sim_device import Impairments
        with pytest.raises(ValueError, match='--impl python'):
            cd.CDevice(KEY, ('127.0.0.1', free_udp_port()), bench.address,
                       impairments=Impairments(2))
    finally:
        bench.sock.close()


def _posix_device() -> Path:
    from ehs_plant_sim.c_device import library_path
    return library_path().parent / 'ehs_device' / 'ehs_device_posix'


def test_the_posix_example_device_obeys_commands_ignores_forgeries_and_watches_the_link(
        tmp_path: Path) -> None:
    key_file = tmp_path / 'rig.key'
    key_file.write_bytes(KEY + b'\n')
    key_file.chmod(0o600)
    bench = _Bench()
    port = free_udp_port()
    device = subprocess.Popen(
        [str(_posix_device()), '--key-file', str(key_file), '--bind', f'127.0.0.1:{port}',
         '--bridge', f'127.0.0.1:{bench.address[1]}', '--period-us', '1000'],
        stdout=subprocess.PIPE, text=True)
    receiver = rp.PacketFilter(KEY, ('127.0.0.1', port))
    try:
        def next_measurement() -> rp.Packet:
            while True:
                assert select.select([bench.sock], [], [], 30.0)[0], 'the device went silent'
                data, source = bench.sock.recvfrom(2048)
                p = receiver.accept(data, source, 0)
                if p is not None:
                    return p

        def command(volts: float, key: bytes = KEY) -> None:
            bench.sender.sequence += 1
            bench.sock.sendto(rp.encode(rp.Packet(rp.COMMAND, 0, bench.sender.sequence, 0, 0,
                                                  volts), key), ('127.0.0.1', port))

        first = next_measurement()
        assert first.kind == rp.MEASUREMENT and first.flags & rp.DEVICE_WATCHDOG
        # Commands drive the valve; a forged one among them never does.
        for i in range(2000):
            command(1.25)
            if i == 50:
                command(7.0, key=b'a forger does not have the key!!')
            m = next_measurement()
            assert m.d != 7.0
            if i > 100 and m.d == 1.25:
                break
        else:
            pytest.fail('the device never held the commanded 1.25 V')
        # Silence: the watchdog puts the valve at 0 V, says so, and clears on the next command.
        while not (m := next_measurement()).flags & rp.DEVICE_WATCHDOG:
            assert m.d == 1.25
        assert m.d == 0.0
        assert device.stdout is not None
        assert device.stdout.readline().startswith('C device on')
        assert device.stdout.readline().startswith('valve released at monotonic')
        assert device.stdout.readline().startswith('valve at 0 V at monotonic')
        assert receiver.counters.dropped() == 0 and receiver.counters.lost == 0
    finally:
        device.send_signal(signal.SIGINT)
        out, _ = device.communicate(timeout=10)
        bench.sock.close()
    assert device.returncode == 0 and 'stopped after' in out, out


def test_the_posix_example_device_refuses_a_key_others_can_read(tmp_path: Path) -> None:
    key_file = tmp_path / 'rig.key'
    key_file.write_bytes(KEY)
    key_file.chmod(0o644)
    out = subprocess.run([str(_posix_device()), '--key-file', str(key_file)],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and 'chmod 600' in out.stderr, out


@pytest.mark.graph
@pytest.mark.parametrize('impl', ['c', 'compiled'])
def test_a_bridge_episode_runs_against_the_c_device(ros, tmp_path: Path, impl: str) -> None:
    """The bridge's episode with the C library on the device's side of the link, paced by
    Python or by compiled code: every sample recorded, every packet accepted by both ends, and
    the valve held only the controller's commands."""
    from ehs_controller.backstepping import Gains
    from ehs_episodes.episode import EpisodeSpec
    from ehs_episodes.graph import EpisodeRunner
    from ehs_episodes.processes import GraphProcesses
    params = tmp_path / 'watchdogs.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'safety': {
        'command_timeout_periods': 100, 'measurement_timeout_periods': 100}}}}))
    spec = EpisodeSpec(gains=Gains(2681.0, 500.0, 100.0), duration_s=1.0, period_s=2e-3,
                       mode='measured', derivative_cutoff_hz=50.0, reference='step:1000')
    procs = GraphProcesses(namespace='/cdev', rig='bridge', deployment='fused',
                           params_file=str(params), rt_priority=20, device_impl=impl)
    try:
        procs.start(spec)
        runner = EpisodeRunner(procs, '/cdev')
        try:
            runner.wait_ready(120.0)
            res = runner.run_episode(spec, tmp_path / 'bag')
        finally:
            runner.close()
        assert f'simulated device ({impl}) on' in procs.log_tail('sim_device', 50)
    finally:
        procs.stop()
    d = res.data
    assert d.end.ok and len(d) == spec.samples, d.notes
    assert res.rig['forged'] == '0' and res.rig['malformed'] == '0', res.rig
    sent = set(d.voltage_v.tolist()) | {0.0}
    assert set(d.applied_v.tolist()) <= sent  # the valve held what the controller sent
    assert d.force_n.max() > 0.5 * d.reference_n.max()
