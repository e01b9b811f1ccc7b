"""A rig owner's first day: ``rig key``, ``rig init``'s rig file and ``rig check`` (the checks
on a scripted rig whose every fault is known, then the command against the simulated I/O box
over the bridge's own UDP link)."""
from __future__ import annotations

import base64
import dataclasses
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from ehs_app.cli import main
from ehs_common import topics
from ehs_common.parameter_files import record_for, values_for
from ehs_common.parameters import PlantParameters
from ehs_episodes.node_parameters import load_checked
from ehs_episodes.processes import executable, free_udp_port
from ehs_rig import rig_protocol as rp
from ehs_rig.rig_check import (
    CheckReport,
    CheckSettings,
    Finding,
    RigCheckError,
    device_period_s,
    run_check,
)
from ehs_rig.rig_driver import RigSample
from ehs_rig.safety import SafetyLimits

PERIOD_S = 1e-3
NOISE = {'force_n': 10.0, 'p1_pa': 4e4, 'p2_pa': 4e4}


class ScriptedRig:
    """A :class:`~ehs_rig.rig_driver.RigDriver` whose channels integrate the valve command
    (applied from the next sample on, as a device does) with a chosen sign and gain each, with
    white noise, on a clock of its own that runs ``ppm`` fast or slow."""

    def __init__(self, signs: tuple[int, int, int] = (1, 1, -1), gain: float = 1.0,
                 noise: float = 1.0, ppm: float = 0.0, silent: bool = False,
                 force_offset_n: float = 50.0) -> None:
        self.gain = gain * np.array(signs) * np.array([0.5, 500.0, 500.0])  # per V per sample
        self.noise = noise * np.array(list(NOISE.values()))
        self.period_s = PERIOD_S * (1 + ppm * 1e-6)
        self.silent = silent
        self.x = np.array([force_offset_n, 4e6, 4e6])
        self.rng = np.random.default_rng(3)
        self.t = 0.0
        self.k = 0
        self.pending = self.valve = 0.0
        self.sent: list[tuple[float, bool]] = []

    def clock(self) -> float:
        return self.t

    def receive(self, timeout_s: float) -> RigSample | None:
        if self.silent:
            self.t += timeout_s
            return None
        self.t += self.period_s
        self.k += 1
        self.valve = self.pending
        self.x = self.x + self.gain * self.valve
        y = self.x + self.noise * self.rng.standard_normal(3)
        return RigSample(self.k, *map(float, y), self.valve, False, False)

    def command(self, voltage_v: float, device_sample: int, safe_hold: bool = False) -> None:
        assert device_sample == self.k
        self.pending = 0.0 if safe_hold else voltage_v
        self.sent.append((self.pending, safe_hold))

    def reset(self, initial_force_n: float) -> None:
        raise AssertionError('a check never resets the rig')

    def retry_reset(self) -> None:
        raise AssertionError('a check never resets the rig')

    def counters(self) -> dict[str, int]:
        return {}

    def close(self) -> None:
        pass


def check(rig: ScriptedRig, **changes: float) -> CheckReport:
    return run_check(rig, SafetyLimits(), PERIOD_S, NOISE,
                     dataclasses.replace(CheckSettings(), **changes), clock=rig.clock)


def test_a_rig_wired_as_the_model_passes_and_the_valve_ends_at_0_v() -> None:
    rig = ScriptedRig(ppm=300.0)
    report = check(rig)
    assert report.verdicts == {'force_n': 'ok', 'p1_pa': 'ok', 'p2_pa': 'ok'}
    assert report.moves['force_n'][0] > 0 > report.moves['p2_pa'][0]
    assert report.period_error_ppm == pytest.approx(300.0, abs=5.0)
    assert report.idle['force_n'].mean == pytest.approx(50.0, abs=3.0)
    assert report.idle['p1_pa'].std == pytest.approx(4e4, rel=0.2)
    # A command goes out answering a measurement and shows in the one after the next.
    assert report.round_trip_s == pytest.approx(2 * PERIOD_S, rel=0.01)
    # Both signs were pulsed, at the pulse voltage, then 0 V to the end.
    assert {v for v, _ in rig.sent} == {0.0, 2.0, -2.0}
    assert rig.sent[-20:] == [(0.0, False)] * 20
    assert any('polarity' in line for line in report.lines())


@pytest.mark.parametrize(('signs', 'finding'), [
    ((-1, -1, 1), Finding.VALVE_REVERSED),
    ((-1, 1, -1), Finding.FORCE_REVERSED),
    ((1, -1, 1), Finding.PRESSURES_SWAPPED),
])
def test_each_miswiring_is_refused_by_its_own_finding(signs: tuple[int, int, int],
                                                      finding: Finding) -> None:
    rig = ScriptedRig(signs)
    with pytest.raises(RigCheckError) as refused:
        check(rig)
    assert refused.value.finding is finding
    assert refused.value.report is not None and refused.value.report.moves
    assert rig.sent[-1] == (0.0, False)


def test_a_force_that_does_not_move_is_no_response_and_a_pulse_stops_at_the_force_step(
        ) -> None:
    with pytest.raises(RigCheckError) as refused:
        check(ScriptedRig(gain=0.0))
    assert refused.value.finding is Finding.NO_RESPONSE
    rig = ScriptedRig(gain=10.0)  # 10 N a sample at 2 V: 300 N in 15 samples
    check(rig, pulse_s=1.0)
    held = [v for v, _ in rig.sent if v == 2.0]
    assert 20 <= len(held) < 40  # not the 1000 samples of pulse_s


def test_noise_a_period_off_the_files_silence_and_a_reading_out_of_limits_are_refused(
        ) -> None:
    cases = [(ScriptedRig(noise=4.0), Finding.NOISY),
             (ScriptedRig(ppm=20000.0), Finding.PERIOD_MISMATCH),
             (ScriptedRig(silent=True), Finding.NO_DEVICE),
             (ScriptedRig(force_offset_n=SafetyLimits().force_limit_n + 100),
              Finding.OUT_OF_LIMITS)]
    for rig, finding in cases:
        with pytest.raises(RigCheckError) as refused:
            check(rig)
        assert refused.value.finding is finding, finding
        if finding is Finding.OUT_OF_LIMITS:
            assert rig.sent and set(rig.sent) == {(0.0, True)}  # held at once, no pulse
        else:
            assert all(v == 0.0 for v, _ in rig.sent)  # refused before any pulse


def test_the_device_period_is_the_lower_envelope_not_the_mean_delay() -> None:
    rng = np.random.default_rng(0)
    k = np.arange(1, 2001)
    # 1 ms +100 ppm, with delays of 0-3 ms (mostly small) and a 40 ms stall in the middle.
    delay = rng.exponential(3e-4, k.size)
    delay[900:940] += np.linspace(0.04, 0.0, 40)
    arrivals = list(zip(k.tolist(), (k * 1.0001e-3 + delay).tolist(), strict=True))
    assert device_period_s(arrivals, 1e-3) == pytest.approx(1.0001e-3, rel=2e-5)
    # A box that stalled 30 ms and resynchronised (its counter 30 samples behind from there
    # on, as the simulated box does): the same period, not one 5 % slow.
    resynced = list(zip(k.tolist(), (k * 1.0001e-3 + delay + np.where(k > 1200, 0.03, 0.0)
                                     ).tolist(), strict=True))
    assert device_period_s(resynced, 1e-3) == pytest.approx(1.0001e-3, rel=2e-5)
    assert np.isnan(device_period_s(arrivals[:50], 1e-3))


# --- the commands ---------------------------------------------------------------------------

def test_rig_key_makes_a_private_key_and_never_overwrites_one(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]
                                                              ) -> None:
    key = tmp_path / 'rig.key'
    assert main(['rig', 'key', '--out', str(key)]) == 0
    assert key.stat().st_mode & 0o777 == 0o600
    assert len(base64.b64decode(key.read_bytes())) == 32
    assert rp.load_key(key) == key.read_bytes().strip()  # the key is the text's bytes
    before = key.read_bytes()
    assert main(['rig', 'key', '--out', str(key)]) == 2
    assert key.read_bytes() == before and 'exists' in capsys.readouterr().err


def _safety(path: Path) -> SafetyLimits:
    values = values_for(load_checked(path), topics.BRIDGE_NODE)
    return record_for(SafetyLimits(), values, 'safety.', topics.BRIDGE_NODE)


def test_rig_init_writes_a_file_every_node_loads_with_limits_from_its_geometry(
        tmp_path: Path) -> None:
    rig, key = tmp_path / 'rig.yaml', tmp_path / 'rig.key'
    assert main(['rig', 'init', '--out', str(rig), '--key-file', str(key),
                 '--device', '192.168.10.2:4100', '--bind', '192.168.10.1:4101']) == 0
    assert key.stat().st_mode & 0o777 == 0o600  # made, since it did not exist
    text = rig.read_text()
    body = [ln.strip() for ln in text.splitlines() if ln.startswith('    ')
            and not ln.strip().startswith('#')]
    assert len(body) > 30 and all(len(ln.partition('  # ')[2]) > 20 for ln in body)
    with_units = [ln for ln in body if ln.split(':')[0].endswith(
        ('_pa', '_n', '_s', '_v', '_m', '_m2', '_m3', '_kg', '_per_m', '_per_s', '_s_v'))]
    assert len(with_units) > 20 and all('[' in ln.partition('  # ')[2] for ln in with_units)
    values = values_for(load_checked(rig), topics.BRIDGE_NODE)
    assert (values['device_host'], values['device_port'], values['bind_port']) == (
        '192.168.10.2', 4100, 4101)
    assert values['key_file'] == str(key.resolve())
    table1 = PlantParameters()
    assert _safety(rig).force_limit_n == pytest.approx(0.95 * table1.max_force_n)
    # From a file with a stiffer specimen: the limits follow it, the rest stays.
    geometry = tmp_path / 'geometry.yaml'
    geometry.write_text('/**:\n  ros__parameters:\n    spring_stiffness_n_per_m: 2.0e6\n'
                        '    voltage_limit_v: 5.0\n')
    stiff = tmp_path / 'stiff.yaml'
    assert main(['rig', 'init', '--out', str(stiff), '--key-file', str(key),
                 '--from', str(geometry)]) == 0
    limits = _safety(stiff)
    assert limits.force_limit_n == pytest.approx(0.95 * 2.0e6 * table1.stroke_m)
    assert limits.command_limit_v == 5.0
    assert 'spring_stiffness_n_per_m: 2000000.0' in stiff.read_text()
    assert main(['rig', 'init', '--out', str(stiff), '--key-file', str(key)]) == 2


@pytest.fixture
def rig_file(tmp_path: Path) -> tuple[Path, int, int]:
    rig, key = tmp_path / 'rig.yaml', tmp_path / 'rig.key'
    bridge_port, device_port = free_udp_port(), free_udp_port()
    assert main(['rig', 'init', '--out', str(rig), '--key-file', str(key),
                 '--device', f'127.0.0.1:{device_port}',
                 '--bind', f'127.0.0.1:{bridge_port}']) == 0
    return rig, bridge_port, device_port


@pytest.mark.parametrize('reversed_valve', [False, True], ids=['as_wired', 'reversed_valve'])
def test_rig_check_passes_the_simulated_box_and_refuses_it_with_a_reversed_valve(
        rig_file: tuple[Path, int, int], reversed_valve: bool, tmp_path: Path) -> None:
    rig, bridge_port, device_port = rig_file
    key = values_for(load_checked(rig), topics.BRIDGE_NODE)['key_file']
    log = tmp_path / 'device.log'
    device = subprocess.Popen(
        [executable('ehs_plant_sim', 'sim_device'), '--key-file', key,
         '--bind', f'127.0.0.1:{device_port}', '--bridge', f'127.0.0.1:{bridge_port}',
         *(['--reversed-valve'] if reversed_valve else [])],
        stdout=log.open('wb'), stderr=subprocess.STDOUT, start_new_session=True)
    report = tmp_path / 'check.txt'
    try:
        # A rig owner checks a box that is already on: wait for this one to be.
        deadline = time.monotonic() + 120
        while 'simulated device' not in log.read_text():
            assert device.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.01)
        rc = main(['rig', 'check', '--params', str(rig), '--report', str(report),
                   '--pulse-v', '2', '--pulse-s', '0.2', '--max-force-step', '300'])
    finally:
        device.terminate()
        device.wait(10)
    text = report.read_text()
    if reversed_valve:
        assert rc == 1 and f'refused ({Finding.VALVE_REVERSED.value})' in text, text
    else:
        assert rc == 0 and text.count(': ok') == 3 and 'passed' in text, text


def test_rig_check_refuses_a_pulse_above_the_files_command_limit(
        rig_file: tuple[Path, int, int], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['rig', 'check', '--params', str(rig_file[0]), '--pulse-v', '50']) == 2
    assert 'safety.command_limit_v' in capsys.readouterr().err


def test_a_rig_files_link_reaches_the_bridge_the_graph_would_start(tmp_path: Path) -> None:
    """The bridge's values as rcl merges its parameter files (the rig file, then the
    episode's): the file's port stands unless --bridge-port is given."""
    import shutil

    from ehs_episodes.episode import EpisodeSpec
    from ehs_episodes.processes import GraphProcesses
    rig, key = tmp_path / 'rig.yaml', tmp_path / 'rig.key'
    assert main(['rig', 'init', '--out', str(rig), '--key-file', str(key),
                 '--device', '192.168.10.2:4100', '--bind', '192.168.10.1:4101']) == 0
    for bridge_port, expected in ((0, 4101), (5000, 5000)):
        procs = GraphProcesses(rig='bridge', device='192.168.10.2:4100', key_file=str(key),
                               params_file=str(rig), bridge_port=bridge_port)
        try:
            episode = procs._node_values(EpisodeSpec())[f'/**/{topics.BRIDGE_NODE}']
        finally:
            shutil.rmtree(procs.log_dir)
        values = {**values_for(load_checked(rig), topics.BRIDGE_NODE),
                  **episode['ros__parameters']}
        assert (values['bind_host'], values['bind_port'], values['device_port']) == (
            '192.168.10.1', expected, 4100)


def test_the_runbook_names_every_finding_and_every_fault_kind() -> None:
    """docs/rig.md's two tables: what a rig owner reads when a check refuses or a limit
    trips, one row per kind the code can give."""
    from ehs_common.outcomes import FaultKind
    doc = (Path(__file__).resolve().parents[1] / 'docs' / 'rig.md').read_text()
    rows = {cell.strip().strip('`') for line in doc.splitlines() if line.startswith('| `')
            for cell in line.split('|')[1].split(',')}
    assert {f.value for f in Finding} <= rows
    assert {k.value for k in FaultKind} <= rows
