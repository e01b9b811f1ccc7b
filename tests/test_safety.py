"""The supervisor, the UDP protocol and the simulated device, without ROS."""
from __future__ import annotations

import math
import os
import socket
from pathlib import Path

import pytest

from ehs_common.parameters import ParameterError, validated
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_plant_sim.sim_device import Impairments, SimulatedDevice
from ehs_rig import rig_protocol as rp
from ehs_rig.safety import SafetyLimits, Supervisor

KEY = b'0123456789abcdef0123456789abcdef'
PEER = ('127.0.0.1', 40000)


# -- supervisor --------------------------------------------------------------------------------
@pytest.mark.parametrize(('kind', 'sample'), [
    ('force', (3900.0, 1e6, 1e6)), ('force', (-3900.0, 1e6, 1e6)),
    ('p1', (0.0, 4e7, 1e6)), ('p1', (0.0, -2.5e7, 1e6)), ('p2', (0.0, 1e6, 3.6e7)),
    ('measurement', (math.nan, 1e6, 1e6)), ('measurement', (0.0, math.inf, 1e6))])
def test_each_limit_latches_a_fault_and_zeroes_the_valve(kind: str, sample: tuple) -> None:
    sup = Supervisor(SafetyLimits(), 1e-3)
    assert sup.measurement(0, 100.0, 1e6, 1e6, 0.0) and sup.command(3.0, 0.0) == 3.0
    assert not sup.measurement(1, *sample, 0.001)
    assert sup.fault.kind == kind and sup.fault.sample == 1
    # Latched: good values later do not unlatch it, every command becomes 0 V.
    assert not sup.measurement(2, 100.0, 1e6, 1e6, 0.002)
    assert sup.command(3.0, 0.002) == 0.0 and sup.fault.kind == kind
    assert sup.clear().kind == kind and sup.ok and sup.command(3.0, 0.003) == 3.0


@pytest.mark.parametrize('voltage', [10.5, -11.0, math.nan, math.inf])
def test_a_command_beyond_the_valve_rating_is_a_fault(voltage: float) -> None:
    sup = Supervisor(SafetyLimits(), 1e-3)
    assert sup.command(10.0, 0.0) == 10.0  # at the rating: passes
    assert sup.command(voltage, 0.0) == 0.0 and sup.fault.kind == 'command'


def test_force_rate_limit_passes_the_valve_limited_ramp_with_noise_and_trips_on_a_jump() -> None:
    import numpy as np
    rng = np.random.default_rng(1)
    sup = Supervisor(SafetyLimits(), 1e-3)
    # The fastest the Table 1 valve can drive the force: 10 V * Kv / A1 * ks = 5.9 kN/s,
    # for 10 s with the rig's 10 N load-cell noise: no false trip.
    for k in range(10_000):
        f = -3000.0 + 0.59 * k + 10.0 * rng.standard_normal()
        assert sup.measurement(k, f, 1e6, 1e6, k * 1e-3), sup.fault
    # A 600 N jump in one sample (a loose sensor) is 60 kN/s over the 10-sample window.
    assert not sup.measurement(10_000, f + 600.0, 1e6, 1e6, 10.0)
    assert sup.fault.kind == 'force_rate'


@pytest.mark.parametrize('period_s', [1e-3, 5e-4, 1e-4])
def test_the_force_rate_window_is_a_time_so_noise_alone_never_trips_it(period_s: float) -> None:
    import numpy as np
    rng = np.random.default_rng(2)
    sup = Supervisor(SafetyLimits(), period_s)
    n = round(2.0 / period_s)  # 2 s of the 10 N load-cell noise at rest, at any period
    for k in range(n):
        assert sup.measurement(k, 10.0 * rng.standard_normal(), 1e6, 1e6, k * period_s), \
            sup.fault
    # A ramp at 60 kN/s trips within the 10 ms window (plus a sample), whatever the period.
    for j in range(1, n):
        if not sup.measurement(n + j, 60e3 * j * period_s, 1e6, 1e6, (n + j) * period_s):
            break
    assert sup.fault.kind == 'force_rate' and j * period_s <= 0.01 + 1.5 * period_s


def test_watchdogs_trip_after_their_periods_only_when_armed() -> None:
    lim = SafetyLimits(measurement_timeout_periods=5, command_timeout_periods=8)
    sup = Supervisor(lim, 1e-3)
    assert sup.watchdog(100.0) is None  # disarmed: silence between episodes is fine
    sup.arm(0.0)
    for k in range(7):
        sup.measurement(k, 0.0, 1e6, 1e6, k * 1e-3)
        assert sup.watchdog(k * 1e-3 + 0.0005) is None
    assert sup.watchdog(0.0085).kind == 'command_watchdog'
    sup.clear()
    sup.arm(1.0)
    sup.command(0.0, 1.004)
    assert sup.watchdog(1.0049) is None and sup.watchdog(1.0051).kind == 'measurement_watchdog'


def test_limits_are_validated() -> None:
    with pytest.raises(ParameterError, match='p1_min_pa must be < p1_max_pa'):
        validated(SafetyLimits(p1_min_pa=1e7, p1_max_pa=1e6))
    with pytest.raises(ParameterError, match='command_timeout_periods'):
        validated(SafetyLimits(command_timeout_periods=0))


def test_the_twin_runs_the_same_supervisor() -> None:
    spec = EpisodeSpec(gains=Gains(), duration_s=0.5, reference='step:1000', noise=False)
    assert not run_twin(spec).notes  # a good step never comes near a limit
    data = run_twin(spec, GraphRecords(safety=SafetyLimits(force_limit_n=800.0)))
    assert data.notes and 'safety: force' in data.notes[0]
    assert abs(data.force_n).max() <= 800.0 < 1000.0


# -- protocol ----------------------------------------------------------------------------------
def _packet(seq: int, stamp_ns: int = 1_000_000, key: bytes = KEY, kind: int = rp.MEASUREMENT,
            force: float = 1.0) -> bytes:
    return rp.encode(rp.Packet(kind, 0, seq, stamp_ns, seq, force, 2.0, 3.0, 4.0), key)


def test_packets_round_trip_with_units_in_place() -> None:
    f = rp.PacketFilter(KEY, PEER)
    data = _packet(1, force=1234.5)
    assert len(data) == rp.PACKET_SIZE == 120
    p = f.accept(data, PEER, 1_000_100)
    assert (p.kind, p.sequence, p.ref, p.a, p.b, p.c, p.d) == (rp.MEASUREMENT, 1, 1, 1234.5,
                                                               2.0, 3.0, 4.0)


def test_hostile_packets_are_dropped_and_counted_by_kind() -> None:
    f = rp.PacketFilter(KEY, PEER)
    now = 10_000_000
    assert f.accept(_packet(1), PEER, now) is not None
    captured = _packet(2)
    assert f.accept(captured, PEER, now) is not None
    assert f.accept(captured, PEER, now) is None                       # duplicate
    assert f.accept(_packet(3), ('127.0.0.2', PEER[1]), now) is None   # another host
    assert f.accept(_packet(3), ('127.0.0.1', PEER[1] + 1), now) is None  # another port
    assert f.accept(_packet(3)[:rp.BODY_SIZE], PEER, now) is None      # no MAC
    assert f.accept(_packet(3, key=b'x' * 32), PEER, now) is None      # wrong key
    tampered = bytearray(_packet(3))
    tampered[33] ^= 1                                                  # force changed in flight
    assert f.accept(bytes(tampered), PEER, now) is None
    assert f.accept(b'EHS1 short', PEER, now) is None                  # malformed
    for seq in range(3, 3 + rp.WINDOW + 1):
        assert f.accept(_packet(seq), PEER, now) is not None
    assert f.accept(captured, PEER, now) is None                       # replayed, much later
    c = f.counters
    assert (c.duplicated, c.wrong_source, c.unauthenticated, c.forged, c.malformed,
            c.replayed, c.lost) == (1, 2, 1, 2, 1, 1, 0)
    assert c.accepted == 2 + rp.WINDOW + 1 and c.dropped() == 8


def test_lost_out_of_order_and_late_packets() -> None:
    f = rp.PacketFilter(KEY, PEER, max_age_s=1e-3)
    assert f.accept(_packet(1, 0), PEER, 100_000)       # sets the clock offset (100 us)
    assert f.accept(_packet(4, 3_000_000), PEER, 3_100_000)
    assert f.counters.lost == 2
    assert f.accept(_packet(3, 2_000_000), PEER, 3_200_000) is None   # after a newer: stale
    assert (f.counters.lost, f.counters.out_of_order) == (1, 1)
    assert f.accept(_packet(5, 4_000_000), PEER, 6_000_000) is None   # 1.9 ms old: late
    assert f.counters.late == 1 and f.counters.accepted == 2


def test_a_receiver_goes_on_from_the_numbering_and_offset_another_left() -> None:
    """What a loop that took the link over hands back: the next receiver drops what the first
    passed, counts only the real gap lost, and judges lateness on the first one's offset."""
    first = rp.PacketFilter(KEY, PEER, max_age_s=1e-3)
    assert first.numbering() == (-1, 0, None)
    for seq in (1, 2, 4):
        assert first.accept(_packet(seq, seq * 1_000_000), PEER, seq * 1_000_000 + 100_000)
    highest, seen, offset = first.numbering()
    assert (highest, offset) == (4, 100_000)
    second = rp.PacketFilter(KEY, PEER, max_age_s=1e-3)
    second.go_on_from(highest, seen, offset, 4_100_000)
    assert second.accept(_packet(2, 2_000_000), PEER, 4_200_000) is None   # passed already
    assert second.counters.duplicated == 1
    assert second.accept(_packet(3, 3_000_000), PEER, 4_300_000) is None   # came after 4
    assert second.counters.out_of_order == 1
    assert second.accept(_packet(6, 6_000_000), PEER, 7_600_000) is None   # 1.5 ms late
    # (3, counted lost by the first, came: -1 here; 5 is lost: +1)
    assert (second.counters.late, second.counters.lost) == (1, 0)
    assert second.accept(_packet(7, 7_000_000), PEER, 7_150_000) is not None
    assert second.numbering()[0] == 7


@pytest.mark.parametrize('ppm', [300.0, -300.0])
def test_a_device_clock_300_ppm_off_runs_an_hour_with_no_packet_late(ppm: float) -> None:
    """The clock offset follows the drift: an hour of measurements (one every 10 ms; the
    filter does not care how often) from a device whose crystal is 300 ppm off, each with up
    to 0.3 ms of link jitter, and the bridge's max age of one 1 ms period: none is late; a
    packet 2 ms later than the rest still is. (With the all-time minimum delay, as before:
    the slow clock's packets late from 2.5 s on, 35 697 of the first 36 000.)"""
    import random
    f = rp.PacketFilter(KEY, PEER, max_age_s=1e-3)
    sender = rp.Sender(KEY, sequence=0)
    jitter = random.Random(1)
    step_ns = 10_000_000
    n = 3600 * 100
    for k in range(n):
        host_ns = k * step_ns
        stamp = round(host_ns * (1.0 + ppm * 1e-6))
        arrival = host_ns + 50_000 + jitter.randrange(300_000)
        assert f.accept(sender.packet(rp.MEASUREMENT, stamp, k), PEER, arrival) is not None, k
    assert f.counters.accepted == n and f.counters.late == 0
    host_ns = n * step_ns
    late = sender.packet(rp.MEASUREMENT, round(host_ns * (1.0 + ppm * 1e-6)), n)
    assert f.accept(late, PEER, host_ns + 2_400_000) is None and f.counters.late == 1


def test_keys_and_addresses_are_checked(tmp_path: Path) -> None:
    with pytest.raises(rp.ProtocolError, match='does not exist'):
        rp.load_key(tmp_path / 'none')
    key = tmp_path / 'key'
    key.write_bytes(b'short')
    os.chmod(key, 0o600)
    with pytest.raises(rp.ProtocolError, match='need >= 16'):
        rp.load_key(key)
    key.write_bytes(KEY + b'\n')
    os.chmod(key, 0o644)
    with pytest.raises(rp.ProtocolError, match='chmod 600'):
        rp.load_key(key)
    os.chmod(key, 0o600)
    assert rp.load_key(key) == KEY
    with pytest.raises(rp.ProtocolError, match='wildcard'):
        rp.check_endpoint('0.0.0.0', 4000, 'bind')
    with pytest.raises(rp.ProtocolError, match='IPv4'):
        rp.check_endpoint('rig.local', 4000, 'device')


# -- the simulated device, ticked by hand --------------------------------------------------------
def _listener() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(('127.0.0.1', 0))
    s.settimeout(1.0)
    return s


def test_device_impairments_are_each_detected_by_the_filter() -> None:
    bridge = _listener()
    dev_addr = ('127.0.0.1', rp.kernel_udp_port())
    dev = SimulatedDevice(KEY, dev_addr, bridge.getsockname(), impairments=Impairments(
        drop_every=7, duplicate_every=11, swap_every=13, late_every=17))
    f = rp.PacketFilter(KEY, dev_addr, max_age_s=1e-3)
    try:
        n = 300
        accepted = []
        bridge.setblocking(False)
        for k in range(n):
            dev.tick(k * 1e-3)
            # Read as it comes: a loopback socket buffers only ~256 datagrams.
            while True:
                try:
                    data, src = bridge.recvfrom(2048)
                except BlockingIOError:
                    break
                # Read at the tick's own time: only the late stamps are old.
                if (p := f.accept(data, src, k * 1_000_000)) is not None:
                    accepted.append(p.ref)
        c = f.counters
        ks = range(1, n + 1)  # the device's sample counter of each measurement sent
        sent = [k for k in ks if k % 7]
        assert c.lost == n - len(sent)
        assert c.duplicated == sum(1 for k in sent if k % 11 == 0 and k % 13)  # held: not doubled
        assert c.out_of_order == sum(1 for k in sent if k % 13 == 0)
        assert c.late == sum(1 for k in sent if k % 17 == 0 and k % 13)  # a held one is dropped
        assert accepted == sorted(accepted) and len(set(accepted)) == len(accepted)
    finally:
        dev.close()
        bridge.close()


def test_device_watchdog_zeroes_the_valve_without_commands() -> None:
    bridge = _listener()
    dev_addr = ('127.0.0.1', rp.kernel_udp_port())
    dev = SimulatedDevice(KEY, dev_addr, bridge.getsockname(), watchdog_s=0.02)
    sender = rp.Sender(KEY)
    try:
        bridge.sendto(sender.packet(rp.COMMAND, 0, 0, 2.5), dev_addr)
        dev.tick(0.0)
        dev.tick(0.001)
        assert dev.voltage_v == 2.5
        bridge.sendto(sender.packet(rp.COMMAND, 0, 0, 99.0), dev_addr)   # clamped to 10 V
        forged = bytearray(sender.packet(rp.COMMAND, 0, 0, -5.0))
        forged[-1] ^= 1
        bridge.sendto(bytes(forged), dev_addr)
        dev.tick(0.002)
        assert dev.voltage_v == 10.0 and dev.counters.forged == 1
        for k in range(3, 40):
            dev.tick(k * 1e-3)
        assert dev.voltage_v == 0.0
        assert dev.zero_events == [(0.023, 'device watchdog')]
    finally:
        dev.close()
        bridge.close()


def test_a_restarted_sender_is_accepted_and_its_old_packets_stay_replays(
        monkeypatch: pytest.MonkeyPatch) -> None:
    f = rp.PacketFilter(KEY, PEER)
    wall_ns = [1_800_000_000 * 10**9]  # the sender numbers from the wall clock [ns]
    monkeypatch.setattr(rp.time, 'time_ns', lambda: wall_ns[0])
    old = rp.Sender(KEY)
    captured = old.packet(rp.COMMAND, 0, 0, 1.0)
    assert f.accept(captured, PEER, 0) is not None
    for _ in range(100):
        assert f.accept(old.packet(rp.COMMAND, 0, 0, 1.0), PEER, 0) is not None
    wall_ns[0] += 200_000_000  # 0.2 s later the process restarts: a new sender, same key
    new = rp.Sender(KEY)
    assert new.sequence > old.sequence
    assert f.accept(new.packet(rp.COMMAND, 0, 0, 2.0), PEER, 0).a == 2.0
    assert f.accept(captured, PEER, 0) is None and f.counters.replayed == 1
    assert (f.counters.restarts, f.counters.lost) == (1, 0)  # a restart, not 200 000 losses


def test_stage_times_name_the_stage_that_made_a_period_late() -> None:
    """A fused loop's period: start, then each stage's end [s]; late past one period."""
    from ehs_rig.safety import SIM_STAGES, StageTimes
    st = StageTimes(SIM_STAGES, 0.001)
    valve = SIM_STAGES.index('valve')
    st.period([0.0, 0.0001, 0.0002, 0.0003, 0.0004, 0.0005, 0.0090], valve)  # publish slow: ok
    assert st.late_note() == '' and st.summary()['late_periods'] == '0'
    st.period([1.0, 1.0030, 1.0031, 1.0032, 1.0033, 1.0034, 1.0035], valve)  # woke 3 ms late
    assert st.late_by_stage['wake-up'] == 1
    assert st.late_note() == 'the late stage: wake-up (3.0 ms in one period of 1 ms)'
    st.period([2.0, 2.0001, 2.0002, 2.0020, 2.0021, 2.0022, 2.0023], valve)  # observer slow
    summary = st.summary()
    assert (summary['late_by_observer'], summary['late_periods']) == ('1', '2')
    assert float(summary['stage_publish_max_ms']) == pytest.approx(8.5)
