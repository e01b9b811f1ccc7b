"""The bridge's realtime loop (ehs_episodes.rt_bridge): the device's readings answered by the
twin's own code, through the C receiver and packer, from the thread that never takes the GIL.

The device here is a script on loopback that speaks the protocol through the Python side
(rig_protocol: a different implementation from the C one the loop uses). It sends the readings
of a twin episode one by one and sends the next only once the command answering the last one
came, so the pace is the script's and no result depends on how fast the machine is; the
measurement watchdog is set long where a test does not judge it.
"""
from __future__ import annotations

import dataclasses
import math
import socket
import threading
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import pytest

from ehs_common.parameters import replace_validated
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.rt_bridge import BridgeLoop, LinkWord
from ehs_episodes.rt_loop import Word
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_batch import BatchEpisode, End
from ehs_observer.sources import MODES
from ehs_rig import rig_protocol as rp
from ehs_rig.rig_driver import UdpDriver

pytestmark = pytest.mark.pure

KEY = b'k' * 32
RIG = GraphRecords.for_graph(GraphOptions(plant='rig'))
TRUTH = ('true_force_n', 'true_x2_n_per_s', 'true_x3_n')
PATIENT = 1_000_000  # periods of silence before the watchdog (a test that does not judge it)


def _records(timeout_periods: int = PATIENT, base: GraphRecords = RIG) -> GraphRecords:
    return dataclasses.replace(base, safety=replace_validated(
        base.safety, measurement_timeout_periods=timeout_periods))


def _driver(device: tuple[str, int]) -> tuple[UdpDriver, tuple[str, int]]:
    """A driver on a free loopback port, connected to ``device``, and its address (the port
    found free may be taken before the driver binds it: another one then)."""
    for _ in range(20):
        port = rp.kernel_udp_port()
        try:
            return UdpDriver(KEY, ('127.0.0.1', port), device, max_age_s=math.inf), \
                ('127.0.0.1', port)
        except OSError:
            continue
    raise RuntimeError('no free loopback port for the driver')


class Answer(NamedTuple):
    """A command the device got: the sample it answers, its voltage [V], its flags."""

    ref: int
    voltage_v: float
    flags: int


class ScriptedDevice:
    """Sends ``readings`` (force, P1, P2, the valve's voltage) one at a time, each after the
    command answering the one before; ``extra(k, send)`` may send more datagrams before
    reading k. Stops after ``stop_after`` readings (silence), or when a SAFE_HOLD came."""

    def __init__(self, readings: np.ndarray, extra: Callable | None = None,
                 stop_after: int | None = None, refs: np.ndarray | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(('127.0.0.1', 0))
        self.address = self.sock.getsockname()
        self.readings, self.extra, self.stop_after = readings, extra, stop_after
        # the device's own counter at each reading
        self.refs = 1000 + np.arange(len(readings)) if refs is None else refs
        self.answers: list[Answer] = []
        self.sent = 0
        self._sender = rp.Sender(KEY)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def connect(self, bridge: tuple[str, int]) -> None:
        """To the bridge's address: only its packets are taken."""
        self.sock.connect(bridge)
        self._filter = rp.PacketFilter(KEY, bridge)

    def start(self) -> None:
        """Send the readings (on a thread of its own)."""
        self._thread.start()

    def measurement(self, k: int) -> bytes:
        f, p1, p2, valve = self.readings[k]
        return self._sender.packet(rp.MEASUREMENT, _now(), ref=int(self.refs[k]), a=f, b=p1,
                                   c=p2, d=valve)

    def _run(self) -> None:
        n = len(self.readings) if self.stop_after is None else self.stop_after
        for k in range(n):
            if self.extra is not None:
                self.extra(k, self)
            self.sock.send(self.measurement(k))
            self.sent = k + 1
            if not self._answer_to(int(self.refs[k])):
                return
        if self.stop_after is not None:
            self._answer_to(-1)  # the loop's last word (0 V), after the silence

    def _answer_to(self, ref: int) -> bool:
        """Wait for the command answering ``ref``; False after a SAFE_HOLD or 30 s."""
        self.sock.settimeout(30.0)
        while True:
            try:
                data = self.sock.recv(2048)
            except TimeoutError:
                return False
            p = self._filter.accept(data, self._filter.peer, _now())
            if p is None or p.kind != rp.COMMAND:
                continue
            self.answers.append(Answer(p.ref, p.a, p.flags))
            if p.flags & rp.SAFE_HOLD or ref < 0:
                return False
            if p.ref == ref:
                return True

    def join(self) -> None:
        self._thread.join(60.0)
        self.sock.close()


def _now() -> int:
    import time
    return time.monotonic_ns()


def _readings(data: EpisodeData) -> np.ndarray:
    """What a device would report at each sample: the episode's readings, and the voltage
    its valve held over the period before."""
    return np.column_stack([data.force_n, data.p1_pa, data.p2_pa, data.applied_v])


def _episode(spec: EpisodeSpec, records: GraphRecords, driver: UdpDriver,
             device: ScriptedDevice) -> BridgeLoop:
    """One loop episode against the (connected) device, its link given back to the driver."""
    device.start()
    loop = BridgeLoop(BatchEpisode(spec, records), driver)
    loop.start()
    loop.go()
    assert loop.join(60.0)
    loop.give_back()
    device.join()
    return loop


def _run(spec: EpisodeSpec, records: GraphRecords, device: ScriptedDevice) -> BridgeLoop:
    driver, bridge = _driver(device.address)
    device.connect(bridge)
    loop = _episode(spec, records, driver, device)
    driver.close()
    return loop


@pytest.mark.parametrize('mode', MODES)
def test_the_loop_answers_the_devices_readings_with_the_twins_numbers(mode: str) -> None:
    """Fed a twin episode's readings, the loop's every column is the twin's to the last bit
    (the true states are unknown: NaN), and the device got each sample's command: the twin's
    valve drive of the next period. A copy of the last packet and a forged one before every
    tenth reading are dropped and counted; the numbering carries over to the driver."""
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), mode=mode, duration_s=0.3, seed=3,
                       reference='square:200:1000:5')
    records = _records()
    want = run_twin(spec, records)
    last: list[bytes] = []

    def noise(k: int, device: ScriptedDevice) -> None:
        if k and k % 10 == 0:
            device.sock.send(last[0])  # a duplicate
            device.sock.send(last[0][:-1] + bytes([last[0][-1] ^ 1]))  # forged

    device = ScriptedDevice(_readings(want), extra=noise)
    original = device.measurement

    def remembered(k: int) -> bytes:
        last[:] = [original(k)]
        return last[0]

    device.measurement = remembered  # type: ignore[method-assign]
    loop = _run(spec, records, device)
    got = loop.result()
    for column in EpisodeData.COLUMNS:
        if column in TRUTH:
            assert np.isnan(getattr(got, column)).all(), column
        elif column == 'rig_sample':  # the device's own counter
            np.testing.assert_array_equal(got.rig_sample, 1000 + want.rig_sample)
        else:
            np.testing.assert_array_equal(getattr(got, column), getattr(want, column),
                                          err_msg=column)
    assert (got.end, got.notes) == (want.end, want.notes)
    n = spec.samples
    commands = [a for a in device.answers if a.ref != 1000 + n - 1]
    assert [a.ref for a in commands] == [1000 + k for k in range(n - 1)]
    np.testing.assert_array_equal([a.voltage_v for a in commands], want.applied_v[1:])
    assert device.answers[-1] == Answer(1000 + n - 1, 0.0, 0)  # the end: 0 V, no fault
    link = loop.driver.link
    assert (link.accepted, link.duplicated, link.forged) == (n, (n - 1) // 10, (n - 1) // 10)
    assert loop.driver.hand_over().sequence == loop.link.words[LinkWord.SEQUENCE]


def test_a_continuous_episode_answers_with_the_twins_numbers_past_its_tables() -> None:
    """A continuous episode whose tables (64 rows) Python tops up, here before each reading
    (the publisher thread does it every few ms): 300 readings of a twin episode answered
    with the twin's numbers, the tables wrapped four times; stopped after them, the loop
    ends STOPPED with 0 V."""
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), mode='kalman', duration_s=0.299,
                       seed=3, reference='sine:600:300:7')
    records = _records()
    want = run_twin(spec, records)
    rows: list[np.ndarray] = []
    loops: list[BridgeLoop] = []

    def top_up(_k: int, _device: ScriptedDevice) -> None:
        rows.append(loops[0].take())
        loops[0].fill()

    device = ScriptedDevice(_readings(want), extra=top_up)
    driver, bridge = _driver(device.address)
    device.connect(bridge)
    loops.append(BridgeLoop(BatchEpisode(spec, records), driver, continuous=True,
                            table_rows=64))
    loop = loops[0]
    loop.start()
    loop.go()
    device.start()
    device.join()  # (all 300 answered)
    loop.stop()
    assert loop.join(60.0)
    loop.give_back()
    driver.close()
    got = np.concatenate([*rows, loop.take()])
    assert len(got) == spec.samples and loop.end is End.STOPPED and loop.valve[0] == 0.0
    for i, column in enumerate(EpisodeData.COLUMNS):
        if column not in TRUTH and column != 'rig_sample':
            np.testing.assert_array_equal(got[:, i], getattr(want, column), err_msg=column)


def test_a_reading_beyond_the_limits_gets_0_v_with_safe_hold_in_its_period() -> None:
    """A force beyond the supervisor's bound at sample 40: that reading is answered by 0 V
    with SAFE_HOLD (no other command answers it), and the loop ends on the fault."""
    spec = EpisodeSpec(duration_s=0.2, mode='kalman', reference='step:500:1000:0.01')
    records = _records()
    readings = _readings(run_twin(spec, records))
    readings[40, 0] = 10 * records.safety.force_limit_n
    device = ScriptedDevice(readings)
    loop = _run(spec, records, device)
    assert loop.end is End.SAFETY_MEASUREMENT
    assert [a for a in device.answers if a.ref == 1040] == [Answer(1040, 0.0, rp.SAFE_HOLD)]
    assert int(loop.ctl[Word.ZERO_SAMPLE]) == 40
    assert loop.fault() is not None


def test_a_silent_device_ends_the_episode_on_the_watchdog_with_0_v() -> None:
    """The device stops after 30 readings: the loop ends on the measurement watchdog, at the
    sample it waited for, and sends 0 V with SAFE_HOLD."""
    spec = EpisodeSpec(duration_s=0.2, mode='eso', reference='step:500:1000:0.01')
    records = _records(timeout_periods=20)
    device = ScriptedDevice(_readings(run_twin(spec, records)), stop_after=30)
    loop = _run(spec, records, device)
    assert loop.end is End.WATCHDOG
    # (a stalled script may have gone quiet sooner: the loop ends at the reading it waited for)
    assert int(loop.ctl[Word.ZERO_SAMPLE]) == device.sent
    assert device.answers[-1].voltage_v == 0.0
    assert device.answers[-1].flags == rp.SAFE_HOLD


def test_readings_before_the_resets_acknowledgement_are_not_samples() -> None:
    """A RESET awaited when the episode starts: the loop takes no reading as a sample (nor as
    a sign of life) until one acknowledges it (RESET_DONE, its number in ack); then the
    driver awaits it no more. Each row's valve drive is what the device said its valve
    held."""
    spec = EpisodeSpec(duration_s=0.05, mode='measured', reference='step:500')
    records = _records()
    want = run_twin(spec, records)
    readings = _readings(want)
    readings[5:8, 3] = -0.5  # the device says its valve held -0.5 V there (not the command)
    device = ScriptedDevice(readings)
    driver, bridge = _driver(device.address)
    device.connect(bridge)
    driver.reset(0.0)
    reset = device._filter.accept(device.sock.recv(2048), device._filter.peer, _now())
    assert reset is not None and reset.kind == rp.RESET
    original = device.measurement
    for k in range(3):  # before the device has come to rest: no acknowledgement yet
        device.sock.send(original(k))

    def acknowledged(k: int) -> bytes:
        if k:
            return original(k)
        f, p1, p2, valve = device.readings[0]
        return device._sender.packet(rp.MEASUREMENT, _now(), ref=1000, a=f, b=p1, c=p2,
                                     d=valve, flags=rp.RESET_DONE, ack=reset.ref)

    device.measurement = acknowledged  # type: ignore[method-assign]
    got = _episode(spec, records, driver, device).result()
    np.testing.assert_array_equal(got.force_n, want.force_n)
    np.testing.assert_array_equal(got.applied_v, readings[:, 3])  # what the device reported
    assert driver.hand_over().expect_reset == 0
    assert driver.link.accepted == 3 + spec.samples  # (the early ones passed the receiver)
    driver.close()


def test_the_force_rate_is_judged_on_the_devices_own_count() -> None:
    """The device's counter jumps by 100 at reading 50 (it dropped 99) and the force by
    2000 N: over the 109 periods since the oldest reading of the rate's window that is
    within the limit (5e4 N/s), so the episode goes on; over the 10 readings received it
    would not be."""
    spec = EpisodeSpec(duration_s=0.1, mode='measured', reference='step:1000')
    records = _records()
    readings = _readings(run_twin(spec, records))
    readings[50:, 0] += 2000.0
    refs = 1000 + np.arange(len(readings))
    refs[50:] += 99
    limit = records.safety.force_rate_limit_n_per_s * spec.period_s
    assert 2000.0 > limit * 10 and 2000.0 < limit * 100  # (what the test judges)
    device = ScriptedDevice(readings, refs=refs)
    loop = _run(spec, records, device)
    assert loop.end is End.COMPLETED, loop.end
    np.testing.assert_array_equal(loop.result().rig_sample, refs)
