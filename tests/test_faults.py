"""Kill -9 of each node of a realtime graph mid-episode: the valve goes to 0 V in bounded time.

Each fault's safety path, and the bound the test holds it to (the benchmark ``fault_to_zero``
prints the measured times):

- observer or controller killed: the rig's command watchdog (20 periods);
- recorder killed: the tuner sees its process die and aborts the episode (~20 ms poll);
- bridge killed: the device's own watchdog (20 ms);
- device killed (falls silent): the bridge's measurement watchdog;
- tuner killed: its graph dies with it (PR_SET_PDEATHSIG), the device's watchdog holds; the
  session resumes with every logged evaluation kept.

The bound asserted here is 250 ms, loose for a loaded 2-core CI machine; every time comes from
CLOCK_MONOTONIC, which all processes share.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from ehs_controller.backstepping import Gains
from ehs_plant_sim import topics
from ehs_pso_tuner.episode import EpisodeSpec
from ehs_pso_tuner.fault_drills import (
    VICTIMS,
    device_zero_events,
    kill_mid_episode,
    start_realtime_graph,
)
from ehs_pso_tuner.graph import executable, free_udp_port
from ehs_pso_tuner.session import read_log

# 500 Hz: a loaded 2-core CI machine keeps up with the realtime graph in separate processes
# (at 1 kHz it falls behind without SCHED_FIFO; see bench/realtime_latency.py). The fault
# paths do not depend on the rate. Without SCHED_FIFO a process on a busy 2-core machine
# stalls for tens of milliseconds now and then, so the rig's watchdogs get 50 periods
# (100 ms) here, as a rig's parameter file would set them; the device's stays at 20 ms.
SPEC = EpisodeSpec(gains=Gains(2681.0, 500.0, 100.0), duration_s=3.0, period_s=2e-3,
                   mode='kalman', reference='sine:1000:300:2', noise=True)
WATCHDOG_PERIODS = 50
BOUND_S = 0.25


@pytest.fixture(scope='module')
def rig_params(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp('params') / 'rig.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'safety': {
        'command_timeout_periods': WATCHDOG_PERIODS,
        'measurement_timeout_periods': WATCHDOG_PERIODS}}}}))
    return str(path)


@pytest.mark.parametrize('victim', list(VICTIMS))
def test_a_killed_node_puts_the_valve_at_zero_within_the_bound(ros, tmp_path: Path, rig_params,
                                                               victim: str) -> None:
    rig, watch, path = VICTIMS[victim]
    procs, runner = start_realtime_graph(f'/kill_{victim}', SPEC, rig, watch_processes=watch,
                                         params_file=rig_params)
    try:
        drill = kill_mid_episode(procs, runner, SPEC, victim, tmp_path / 'bag',
                                 timeout_s=SPEC.duration_s + 3.0)
        assert drill.path == path, drill
        assert 0.0 <= drill.to_zero_s < BOUND_S, drill
        if victim in (topics.OBSERVER_NODE, topics.CONTROLLER_NODE):
            assert 'safety: no valve command for' in drill.error
            assert runner.diagnostics[topics.PLANT_NODE]['valve_v'] == '0.0'
        if victim == topics.RECORDER_NODE:
            assert 'recorder exited with code' in drill.error
    finally:
        runner.close()
        procs.stop()


def test_a_killed_tuner_leaves_the_valve_safe_and_its_session_resumes(ros, tmp_path: Path,
                                                                       rig_params) -> None:
    """The tuner on the bridge to an external device; SIGKILL it mid-episode; resume."""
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
    args = [sys.executable, '-m', 'ehs_pso_tuner.cli', 'tune', '--particles', '2',
            '--iterations', '2', '--duration', '1.0', '--period', '0.002', '--mode', 'kalman',
            '--rig', 'bridge',
            '--device', f'127.0.0.1:{device_port}', '--key-file', str(key),
            '--bridge-port', str(bridge_port), '--params', rig_params, '--session', str(session)]
    env = {**os.environ, 'ROS_DOMAIN_ID': str((int(os.environ['ROS_DOMAIN_ID']) + 13) % 90 + 10)}
    try:
        tuner = subprocess.Popen(args, env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:  # one logged evaluation, the second one running
            if len(read_log(session)) >= 1 and (session / 'episodes' / 'it0000_p1').exists():
                break
            assert tuner.poll() is None, tuner.stdout.read().decode()
            time.sleep(0.01)
        else:
            pytest.fail('the session never reached its second episode')
        time.sleep(0.3)  # into the episode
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
        assert 0.0 < events[0][0] - t_kill < BOUND_S
        out = subprocess.run([*args[:4], '--resume', str(session)], env=env,
                             capture_output=True, text=True, timeout=300)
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
