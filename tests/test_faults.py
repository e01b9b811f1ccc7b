"""Kill -9 of each node of a realtime graph mid-episode: the valve goes to 0 V in bounded time.

Each fault's safety path, and the bound the test holds it to (the benchmark ``fault_to_zero``
prints the measured times):

- observer or controller killed: the rig's command watchdog (20 periods);
- recorder killed: the tuner sees its process die and aborts the episode (~20 ms poll);
- bridge killed: the device's own watchdog (20 ms);
- tuner killed: its graph dies with it (PR_SET_PDEATHSIG), the device's watchdog holds; the
  session resumes with every logged evaluation kept.

The bound asserted here is 250 ms, loose for a loaded 2-core CI machine; every time comes from
CLOCK_MONOTONIC, which all processes share.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ehs_controller.backstepping import Gains
from ehs_plant_sim import topics
from ehs_pso_tuner.episode import EpisodeSpec
from ehs_pso_tuner.graph import EpisodeRunner, GraphError, GraphProcesses, executable
from ehs_pso_tuner.session import read_log

# 500 Hz: a loaded 2-core CI machine keeps up with the realtime graph in separate processes
# (at 1 kHz it falls behind without SCHED_FIFO; see bench/realtime_latency.py). The fault
# paths do not depend on the rate; the watchdogs are 20 periods = 40 ms here.
SPEC = EpisodeSpec(gains=Gains(2681.0, 500.0, 100.0), duration_s=3.0, period_s=2e-3,
                   mode='kalman', reference='sine:1000:300:2', noise=True)
BOUND_S = 0.25
KILL_AFTER_S = 0.4
ZERO_LINE = re.compile(r'valve at 0 V at monotonic ([0-9.]+) s \((.+)\)')


def _start(namespace: str, rig: str, watch: bool) -> tuple[GraphProcesses, EpisodeRunner]:
    procs = GraphProcesses(namespace=namespace, rig=rig, clock_mode='realtime')
    procs.start(SPEC)
    # watch=False: the runner does not look at the processes, so only the rig's own
    # watchdogs act, as when the tuner itself is gone.
    runner = EpisodeRunner(procs, namespace, watch_processes=watch)
    runner.wait_ready(120.0)
    return procs, runner


def _kill_mid_episode(procs: GraphProcesses, runner: EpisodeRunner, victim: str,
                      bag: Path) -> tuple[float, str]:
    """Run an episode, SIGKILL ``victim`` 0.4 s into it; return (kill time, the error)."""
    killed: list[float] = []

    def kill() -> None:
        killed.append(time.monotonic())
        os.kill(procs.procs[victim].pid, signal.SIGKILL)

    def started(_: int) -> None:
        threading.Timer(KILL_AFTER_S, kill).start()

    with pytest.raises(GraphError) as err:
        runner.run_episode(SPEC, bag, on_started=started)
    assert killed, 'the episode ended before the kill'
    return killed[0], str(err.value)


def _stop(procs: GraphProcesses, runner: EpisodeRunner) -> None:
    runner.close()
    procs.stop()


@pytest.mark.parametrize('victim', [topics.OBSERVER_NODE, topics.CONTROLLER_NODE])
def test_a_dead_loop_node_trips_the_rigs_command_watchdog(ros, tmp_path: Path,
                                                          victim: str) -> None:
    procs, runner = _start(f'/kill_{victim}', 'sim', watch=False)
    try:
        t_kill, error = _kill_mid_episode(procs, runner, victim, tmp_path / 'bag')
        assert 'safety: no valve command for' in error
        rig = runner.diagnostics[topics.PLANT_NODE]
        assert rig['fault'] == 'command_watchdog' and rig['valve_v'] == '0.0'
        t_zero = float(rig['valve_zero_time_s'])
        assert 0.0 < t_zero - t_kill < BOUND_S, (t_zero - t_kill, rig)
    finally:
        _stop(procs, runner)


def test_a_dead_recorder_makes_the_tuner_abort_the_episode(ros, tmp_path: Path) -> None:
    procs, runner = _start('/kill_recorder', 'sim', watch=True)
    try:
        t_kill, error = _kill_mid_episode(procs, runner, topics.RECORDER_NODE, tmp_path / 'bag')
        assert 'recorder exited with code' in error
        # The abort's diagnostics come back after the error: wait for the rig to report 0 V.
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and runner.diagnostics.get(
                topics.PLANT_NODE, {}).get('running') != 'False':
            runner._executor.spin_once(timeout_sec=0.05)
        rig = runner.diagnostics[topics.PLANT_NODE]
        assert rig['running'] == 'False' and 'aborted' in rig['message']
        assert 0.0 < float(rig['valve_zero_time_s']) - t_kill < BOUND_S
    finally:
        _stop(procs, runner)


def _device_zero_events(log: Path) -> list[tuple[float, str]]:
    return [(float(m[1]), m[2]) for m in ZERO_LINE.finditer(log.read_text())]


def test_a_dead_bridge_leaves_the_valve_to_the_devices_watchdog(ros, tmp_path: Path) -> None:
    procs, runner = _start('/kill_bridge', 'bridge', watch=False)
    try:
        before = _device_zero_events(procs.log_dir / 'sim_device.log')
        killed: list[float] = []

        def started(_: int) -> None:
            def kill() -> None:
                killed.append(time.monotonic())
                os.kill(procs.procs[topics.BRIDGE_NODE].pid, signal.SIGKILL)
            threading.Timer(KILL_AFTER_S, kill).start()

        with pytest.raises(GraphError, match='timed out'):
            runner.run_episode(SPEC, tmp_path / 'bag', on_started=started, timeout_s=5.0)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            events = [e for e in _device_zero_events(procs.log_dir / 'sim_device.log')
                      if e not in before and e[0] > killed[0]]
            if events:
                break
            time.sleep(0.02)
        assert events and events[0][1] == 'device watchdog'
        assert 0.0 < events[0][0] - killed[0] < BOUND_S
    finally:
        _stop(procs, runner)


def test_a_killed_tuner_leaves_the_valve_safe_and_its_session_resumes(ros,
                                                                       tmp_path: Path) -> None:
    """The tuner on the bridge to an external device; SIGKILL it mid-episode; resume."""
    key = tmp_path / 'rig.key'
    key.write_bytes(os.urandom(24).hex().encode())
    key.chmod(0o600)
    from ehs_pso_tuner.graph import free_udp_port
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
            '--bridge-port', str(bridge_port), '--session', str(session)]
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
            events = [e for e in _device_zero_events(device_log) if e[0] > t_kill]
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
