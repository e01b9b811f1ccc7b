"""Kill -9 of each node of a realtime graph mid-episode: the valve goes to 0 V by its path.

Each fault's safety path (the benchmark ``fault_to_zero`` prints how long each takes):

- observer or controller killed: the rig's command watchdog;
- recorder killed: the tuner sees its process die and aborts the episode;
- bridge killed: the device's own watchdog (20 ms);
- device killed (falls silent): the bridge's measurement watchdog;
- tuner killed: its graph dies with it (PR_SET_PDEATHSIG), the device's watchdog holds; the
  session resumes with every logged evaluation kept.

Each kill strikes a loop that demonstrably runs (commands answering measurements), and the
test checks the path and the order (0 V after the kill; every time is CLOCK_MONOTONIC, which
all processes share), not how long it took: that depends on the machine's load.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cli_process
import pytest
import yaml

from ehs_app.fault_drills import (
    VICTIMS,
    device_valve_at,
    device_zero_events,
    kill_mid_episode,
    start_realtime_graph,
)
from ehs_common import topics
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.processes import executable, free_udp_port
from ehs_pso_tuner.session_log import read_log

# 500 Hz: a loaded 2-core CI machine keeps up with the realtime graph in separate processes
# (at 1 kHz it falls behind without SCHED_FIFO; see bench/realtime_latency.py). The fault
# paths do not depend on the rate. On a busy 2-core machine the loop stalls now and then,
# even under SCHED_FIFO: for ~100 ms each time with two processes keeping the cores busy
# (docs/live.md; 100.9 ms ended an observer drill before its kill once), so the rig's
# watchdogs get 250 periods (0.5 s) here, as a rig's parameter file would set them; the
# device's stays at 20 ms.
SPEC = EpisodeSpec(gains=Gains(2681.0, 500.0, 100.0), duration_s=3.0, period_s=2e-3,
                   mode='kalman', reference='sine:1000:300:2', noise=True)
WATCHDOG_PERIODS = 250
RT_PRIORITY = 20
DRILL_ATTEMPTS = 3  # fresh graphs tried for a kill that strikes a running loop


def _watchdog_file(directory: Path, periods: int) -> str:
    path = directory / f'watchdogs{periods}.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'safety': {
        'command_timeout_periods': periods, 'measurement_timeout_periods': periods}}}}))
    return str(path)


@pytest.fixture(scope='module')
def rig_params(tmp_path_factory) -> str:
    return _watchdog_file(tmp_path_factory.mktemp('params'), WATCHDOG_PERIODS)


def _drill_once(victim: str, tmp_path: Path, params: str, attempt: int) -> tuple:
    """Kill ``victim`` on a fresh graph once its loop demonstrably runs (commands answering
    measurements); the loop's processes under SCHED_FIFO, as a rig runs them."""
    rig, watch, _ = VICTIMS[victim]
    procs, runner = start_realtime_graph(f'/kill_{victim}_{attempt}', SPEC, rig,
                                         watch_processes=watch, params_file=params,
                                         rt_priority=RT_PRIORITY)
    try:
        drill = kill_mid_episode(procs, runner, SPEC, victim, tmp_path / f'bag{attempt}',
                                 timeout_s=SPEC.duration_s + 3.0)
        rig_diagnostics = dict(runner.diagnostics.get(procs.plant_node, {}))
    finally:
        runner.close()
        procs.stop()
    # A process died: its graph's logs stay for whoever must find out why.
    assert (procs.log_dir / f'{victim}.log').exists()
    shutil.rmtree(procs.log_dir)
    return drill, rig_diagnostics


def _drill(victim: str, tmp_path: Path, params: str) -> tuple:
    """A drill whose kill struck a running loop, on up to DRILL_ATTEMPTS fresh graphs.

    A loaded 2-core machine can stall the loop by itself just before the kill (a vCPU taken
    for ~100 ms; the Kalman observer then sees the jump as a divergence and the controller
    holds 0 V: CI, 2026-12-20). Such a kill tests no path, so the drill is run again; a
    drill that never strikes a running loop fails the test with every attempt's reason.
    """
    stalled: list = []
    for attempt in range(DRILL_ATTEMPTS):
        drill, rig_diagnostics = _drill_once(victim, tmp_path, params, attempt)
        if not drill.before_kill:
            return drill, rig_diagnostics
        print(f'drill {attempt}: the loop had stopped before the kill: {drill.path}',
              file=sys.stderr)
        stalled.append(drill)
    raise AssertionError(f'no kill of {victim} struck a running loop in {DRILL_ATTEMPTS} '
                         f'attempts: {stalled}')


@pytest.mark.pure
def test_the_device_log_says_what_the_valve_held_at_each_moment(tmp_path: Path) -> None:
    """What the drills read off the simulated device's log: the last 0 V or release at or
    before a moment, '' before the first."""
    log = tmp_path / 'sim_device.log'
    log.write_text('simulated device on ...\n'
                   'valve at 0 V at monotonic 10.000000 s (device watchdog)\n'
                   'valve released at monotonic 10.500000 s (released: commands again)\n'
                   'valve at 0 V at monotonic 12.000000 s (bridge safe hold)\n')
    assert [device_valve_at(log, t) for t in (9.0, 10.0, 10.4, 10.5, 11.9, 12.0, 99.0)] == \
        ['', 'at 0 V', 'at 0 V', 'released', 'released', 'at 0 V', 'at 0 V']
    assert device_zero_events(log) == [(10.0, 'device watchdog'), (12.0, 'bridge safe hold')]


@pytest.mark.parametrize('victim', list(VICTIMS))
def test_a_killed_node_puts_the_valve_at_zero_by_the_path_it_names(ros, tmp_path: Path,
                                                                   rig_params, victim: str
                                                                   ) -> None:
    """Each kill, from a running loop, ends at 0 V after the kill by its own safety path
    (bench/fault_to_zero.py measures how long each takes)."""
    params = rig_params
    if victim == topics.RECORDER_NODE:
        # The path under test is the tuner's abort; the rig's watchdogs get 1 s, so that a
        # stall of the loop as the recorder dies is not taken for it.
        params = _watchdog_file(tmp_path, 500)
    drill, rig = _drill(victim, tmp_path, params)
    assert drill.path == VICTIMS[victim][2], drill
    assert drill.zero_s > drill.killed_s, drill  # after the kill, not before it
    if victim == topics.RECORDER_NODE:
        assert 'recorder exited with code' in drill.error
    if victim in (topics.OBSERVER_NODE, topics.CONTROLLER_NODE):
        assert 'safety: no valve command for' in drill.error
        assert rig['valve_v'] == '0.0'


def test_a_killed_tuner_leaves_the_valve_safe_and_its_session_resumes(ros, tmp_path: Path
                                                                       ) -> None:
    """The tuner on the bridge to an external device; SIGKILL it mid-episode; resume.

    What holds the valve here is the device's own 20 ms watchdog; the bridge's watchdogs get
    5 s, since a latched fault on an external rig stops the session (by design), and a stall
    of a loaded CI machine (0.5 s seen once) must not be taken for one.
    """
    rig_params = _watchdog_file(tmp_path, 2500)
    key = tmp_path / 'rig.key'
    key.write_bytes(os.urandom(24).hex().encode())
    key.chmod(0o600)
    bridge_port, device_port = free_udp_port(), free_udp_port()
    device_log = tmp_path / 'device.log'
    device = subprocess.Popen(
        [executable('ehs_plant_sim', 'sim_device'), '--key-file', str(key),
         '--bind', f'127.0.0.1:{device_port}', '--bridge', f'127.0.0.1:{bridge_port}',
         '--period-ms', '2'],
        stdout=device_log.open('wb'), stderr=subprocess.STDOUT, start_new_session=True)
    session = tmp_path / 'session'
    args = [sys.executable, '-m', 'ehs_app.cli', 'tune', '--particles', '2',
            '--iterations', '2', '--duration', '1.0', '--period', '0.002', '--mode', 'kalman',
            '--rig', 'bridge',
            '--device', f'127.0.0.1:{device_port}', '--key-file', str(key),
            '--bridge-port', str(bridge_port), '--params', rig_params, '--session', str(session)]
    env = {**os.environ, 'ROS_DOMAIN_ID': str((int(os.environ['ROS_DOMAIN_ID']) + 13) % 90 + 10)}
    try:
        tuner = subprocess.Popen(args, env=env, stdout=(tmp_path / 'tuner.log').open('wb'),
                                 stderr=subprocess.STDOUT)  # a file: a full pipe would block
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:  # one logged evaluation, the second one running
            if len(read_log(session)) >= 1 and (session / 'episodes' / 'it0000_p1').exists():
                break
            assert tuner.poll() is None, (tmp_path / 'tuner.log').read_text()
            time.sleep(0.01)
        else:
            pytest.fail('the session never reached its second episode')
        # Into the episode: its bag holds a chunk of samples (the loop runs).
        episode = session / 'episodes' / 'it0000_p1'
        while not any(f.stat().st_size > 8192 for f in episode.glob('*.mcap')):
            assert time.monotonic() < deadline and tuner.poll() is None
            time.sleep(0.01)
        while device_valve_at(device_log, time.monotonic()) == 'at 0 V':
            # A stall of the machine let the device's watchdog close the valve just now: the
            # kill is to strike a valve that commands drive, so wait for them to come back.
            assert time.monotonic() < deadline and tuner.poll() is None
            time.sleep(0.001)
        t_kill = time.monotonic()
        tuner.send_signal(signal.SIGKILL)
        tuner.wait(10)
        before = read_log(session)
        deadline = time.monotonic() + 5
        events: list[tuple[float, str]] = []
        while time.monotonic() < deadline and not events:
            events = [e for e in device_zero_events(device_log) if e[0] > t_kill]
            time.sleep(0.02)
        assert events and events[0][1] == 'device watchdog'
        assert events[0][0] > t_kill  # held at 0 V by the device, after the kill
        # ... and not before it: at the kill the valve followed the tuner's graph.
        assert device_valve_at(device_log, t_kill) != 'at 0 V', device_log.read_text()
        out = cli_process.run('tune', '--resume', str(session), env=env, timeout=300)
        assert out.returncode == 0, out.stdout + out.stderr
        after = read_log(session)
        assert len(after) == 4
        assert [(e.iteration, e.particle, e.fitness) for e in after[:len(before)]] == \
            [(e.iteration, e.particle, e.fitness) for e in before]
        assert json.loads((session / 'summary.json').read_text())['evaluations'] == 4
    finally:
        if tuner.poll() is None:
            tuner.kill()
        device.send_signal(signal.SIGINT)
        try:
            device.wait(5)
        except subprocess.TimeoutExpired:
            device.kill()


def test_a_killed_recorder_loses_at_most_50_ms_of_samples(ros, tmp_path: Path,
                                                         rig_params) -> None:
    """SIGKILL of the recorder at several moments of a realtime episode (500 Hz, the loop
    under SCHED_FIFO): the bag still holds every sample up to at most 50 ms before the kill,
    counted by the samples' own stamps."""
    import numpy as np

    from ehs_app.fault_drills import kill_recorder_at
    # Measured states: the kill stalls the loop for tens of ms (bench/kill_stall.py), and the
    # Kalman observer, whose prediction assumes each command held one period, can call that
    # a divergence and end the episode (seen once in a full run); what is counted here is
    # what the bag keeps, not how the loop rides out the stall.
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=2.0, period_s=2e-3,
                       mode='measured', derivative_cutoff_hz=50.0)
    procs, runner = start_realtime_graph('/reckill', spec, params_file=rig_params,
                                         rt_priority=RT_PRIORITY)
    try:
        for i, at in enumerate(np.random.default_rng(7).integers(100, 900, 3)):
            published, kept = kill_recorder_at(procs, runner, spec, tmp_path / f'k{i}', int(at))
            assert published >= at and (published - kept) * spec.period_s <= 0.050, \
                (at, published, kept)
    finally:
        runner.close()
        procs.stop()
