"""Fault drills on a running graph: kill a node mid-episode and time the valve's way to 0 V.

Used by the fault tests and by ``bench/fault_to_zero.py``. Every time is CLOCK_MONOTONIC,
which all processes of the machine share: the kill time here, the rig's ``valve_zero_time_s``
on ``diagnostics``, and the simulated device's "valve at 0 V at monotonic T s" log lines.
"""
from __future__ import annotations

import os
import re
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ehs_common import topics
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import EpisodeRunner
from ehs_episodes.processes import GraphError, GraphProcesses

ZERO_LINE = re.compile(r'valve at 0 V at monotonic ([0-9.]+) s \((.+)\)')
VALVE_LINE = re.compile(r'valve (at 0 V|released) at monotonic ([0-9.]+) s')


@dataclass
class Drill:
    """What one kill did."""

    victim: str
    killed_s: float        # monotonic time of the SIGKILL [s]
    zero_s: float          # monotonic time the valve was put at 0 V [s] (nan: never seen)
    path: str              # which safety path did it
    error: str             # what the runner reported
    # The valve was at 0 V already at the kill: the loop had stopped by itself (a stall of the
    # machine into a watchdog or an observer's divergence), so the kill tested no path.
    before_kill: bool = False

    @property
    def to_zero_s(self) -> float:
        """From the kill to 0 V at the valve [s]."""
        return self.zero_s - self.killed_s


class LoopWatch:
    """Watches the loop from a node on a thread of its own (a DDS hop behind the rig, not the
    runner's work): the newest measurement and valve command, by sample index. ``fire`` is
    called once, from the watching thread, the first time ``when(measurement, command)``
    holds: the moment to strike is chosen by the loop's own progress, not by a clock."""

    def __init__(self, namespace: str, when, fire) -> None:  # noqa: ANN001
        import rclpy
        from ehs_interfaces.msg import Measurement, ValveCommand

        from ehs_common.ros_shell import LOOP_QOS, SpinThread
        self.measurement = self.command = -1
        self.fired: list[tuple[int, int]] = []  # (measurement, command) when it fired
        self.stamps_ns: dict[int, int] = {}       # every measurement's header stamp
        self._when, self._fire = when, fire
        self._node = rclpy.create_node('loop_watch', namespace=namespace or '/')
        # Deep enough that a watcher far behind still gets every sample (its stamps count).
        subs = [self._node.create_subscription(
                    Measurement, topics.MEASUREMENT, self._on_measurement,
                    LOOP_QOS.__class__(depth=100_000, reliability=LOOP_QOS.reliability)),
                self._node.create_subscription(ValveCommand, topics.VALVE_COMMAND,
                                               self._on_command, LOOP_QOS)]
        self._spinner = SpinThread(self._node)
        # Matched before the episode starts, so that it hears the episode from sample 0.
        deadline = time.monotonic() + 30.0
        while any(sub.get_publisher_count() < 1 for sub in subs):
            if time.monotonic() > deadline:
                self.close()
                raise GraphError('the loop watcher never matched the loop topics')
            time.sleep(0.01)

    def _check(self) -> None:
        if not self.fired and self._when(self.measurement, self.command):
            self._fire()
            self.fired.append((self.measurement, self.command))

    def _on_measurement(self, m) -> None:  # noqa: ANN001
        self.stamps_ns.setdefault(m.sample, m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)
        self.measurement = max(self.measurement, m.sample)
        self._check()

    def _on_command(self, c) -> None:  # noqa: ANN001
        self.command = max(self.command, c.sample)
        self._check()

    def close(self) -> None:
        """Stop watching."""
        self._spinner.stop()
        self._node.destroy_node()


def device_zero_events(log: Path) -> list[tuple[float, str]]:
    """(monotonic time [s], reason) of every 0 V the simulated device logged."""
    return [(float(m[1]), m[2]) for m in ZERO_LINE.finditer(log.read_text(errors='replace'))]


def device_valve_at(log: Path, t_s: float) -> str:
    """What the simulated device's log says of its valve at monotonic ``t_s`` [s]: 'at 0 V'
    (its watchdog or a safe hold had closed it), 'released' (commands reached it) or '' (no
    event yet: the valve follows commands from the start)."""
    states = [(float(m[2]), m[1]) for m in VALVE_LINE.finditer(log.read_text(errors='replace'))]
    held = [st for t, st in states if t <= t_s]
    return held[-1] if held else ''


def kill_mid_episode(procs: GraphProcesses, runner: EpisodeRunner, spec: EpisodeSpec,
                     victim: str, bag: Path, after_samples: int = 200,
                     timeout_s: float = 10.0) -> Drill:
    """Run an episode and SIGKILL the process ``victim`` once the loop demonstrably runs:
    ``after_samples`` commands answered, the newest within 2 samples of the newest
    measurement.

    The 0 V time is the device's (bridge: the device is the valve) or the rig's own report
    (the simulator; or the bridge when the device itself was killed). A valve already at 0 V
    at the kill (the loop had stalled into a watchdog by itself) is reported as such, with the
    path 'before the kill: ...', never as the path under test.
    """
    killed: list[float] = []
    seen: list[int] = []  # diagnostics messages from the rig before the kill
    device_log = procs.log_dir / 'sim_device.log'
    before = set(device_zero_events(device_log)) if device_log.exists() else set()

    def kill() -> None:
        seen.append(runner.diagnostics_count(runner.plant_node))
        killed.append(time.monotonic())
        os.kill(procs.procs[victim].pid, signal.SIGKILL)

    watch = LoopWatch(procs.namespace, lambda m, c: c >= after_samples and m - c <= 2, kill)
    error = ''
    try:
        runner.run_episode(spec, bag, timeout_s=timeout_s)
    except GraphError as exc:
        error = str(exc)
    finally:
        watch.close()
    if not killed:
        raise GraphError(f'the episode ended before {victim} was killed: {error or "ok"}')
    t_kill = killed[0]
    if procs.rig == 'bridge' and victim != 'sim_device':
        # The device is the valve: its log says whether commands still reached it at the kill.
        if device_valve_at(device_log, t_kill) == 'at 0 V':
            return Drill(victim, t_kill, t_kill, 'before the kill: device watchdog (commands '
                         'had stopped reaching the valve)', error, before_kill=True)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            new = sorted(e for e in device_zero_events(device_log)
                         if e not in before and e[0] > t_kill)
            if new:
                return Drill(victim, t_kill, new[0][0], new[0][1], error)
            time.sleep(0.02)
        return Drill(victim, t_kill, float('nan'), 'none seen', error)
    rig = _wait_rig_stopped(runner, seen[0])
    path = rig.get('fault') or ('abort by the tuner' if 'aborted' in rig.get('message', '')
                                else rig.get('message', '?'))
    zero = float(rig.get('valve_zero_time_s', 'nan'))
    if zero < t_kill:
        return Drill(victim, t_kill, zero, f'before the kill: {path} (the loop stalled)', error,
                     before_kill=True)
    return Drill(victim, t_kill, zero, path, error)


def kill_recorder_at(procs: GraphProcesses, runner: EpisodeRunner, spec: EpisodeSpec,
                     bag: Path, at_sample: int) -> tuple[int, int]:
    """SIGKILL the recorder of a realtime graph once the rig has published about sample
    ``at_sample``; then start a new one. Returns (samples the rig had published at the kill,
    complete samples in the bag).

    What the rig had published is counted from the samples' stamps (the rig's wall clock in
    realtime) against the kill's time, so a watcher that lags behind does not blur it. The
    runner must watch the processes: it sees the recorder die and aborts the episode.
    """
    from ehs_episodes.bag_io import BagError, read_episode
    if not procs.realtime:
        raise GraphError('the recorder drill needs a realtime graph (stamps on the wall clock)')
    killed_ns: list[int] = []

    def kill() -> None:
        os.kill(procs.procs[topics.RECORDER_NODE].pid, signal.SIGKILL)
        killed_ns.append(time.time_ns())  # ROS time in realtime is the system clock
    watch = LoopWatch(procs.namespace, lambda m, _c: m >= at_sample, kill)
    error = 'ok'
    try:
        try:
            runner.run_episode(spec, bag)
        except GraphError as exc:
            error = str(exc)  # the recorder died: the runner aborted the episode
        # The watcher may lag: let it hear every sample the rig published in the episode.
        sent = _episode_samples(runner)
        deadline = time.monotonic() + 30.0
        while len(watch.stamps_ns) < sent and time.monotonic() < deadline:
            time.sleep(0.01)
        if len(watch.stamps_ns) < sent:
            raise GraphError(f'the watcher heard {len(watch.stamps_ns)} of {sent} samples')
    finally:
        watch.close()
    if not killed_ns:
        raise GraphError(f'the episode ended before sample {at_sample}: {error}')
    procs.procs[topics.RECORDER_NODE].wait(10)
    procs.respawn(topics.RECORDER_NODE)
    try:
        runner.wait_ready(60.0)
    except GraphError as exc:
        raise GraphError(f'the restarted recorder: {exc}; its log:\n'
                         f'{procs.log_tail(topics.RECORDER_NODE)}') from exc
    try:
        kept = len(read_episode(bag))
    except BagError:
        kept = 0  # not even one chunk was finished
    published = sum(1 for t in watch.stamps_ns.values() if t <= killed_ns[0])
    return published, kept


def _episode_samples(runner: EpisodeRunner, timeout_s: float = 5.0) -> int:
    """Samples the rig published in the episode that just ended (its final status)."""
    from ehs_interfaces.msg import EpisodeStatus
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = runner.status
        if st is not None and st.status != EpisodeStatus.RUNNING:
            return int(st.samples)
        runner.spin_once(0.02)
    raise GraphError('the rig never reported the end of the episode')


def _wait_rig_stopped(runner: EpisodeRunner, seen: int, timeout_s: float = 5.0
                      ) -> dict[str, str]:
    """The rig's first diagnostics after the kill that report the episode over (an abort
    reports after the runner's error)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        rig = runner.diagnostics.get(runner.plant_node, {})
        if runner.diagnostics_count(runner.plant_node) > seen and rig.get('running') == 'False':
            return rig
        runner.spin_once(0.05)
    return runner.diagnostics.get(runner.plant_node, {})


def start_realtime_graph(namespace: str, spec: EpisodeSpec, rig: str = 'sim',
                         watch_processes: bool = True, **graph: Any) -> tuple[GraphProcesses,
                                                                       EpisodeRunner]:
    """A realtime graph (one process per node) and its runner, ready.

    ``watch_processes=False``: the runner leaves dead nodes to the rig's own watchdogs.
    """
    procs = GraphProcesses(namespace=namespace, rig=rig, clock_mode='realtime', **graph)
    procs.start(spec)
    runner = EpisodeRunner(procs, namespace, watch_processes=watch_processes)
    try:
        runner.wait_ready(120.0)
    except GraphError:
        runner.close()
        procs.stop()
        raise
    return procs, runner


VICTIMS = {  # victim -> (rig, runner watches processes, the safety path expected)
    topics.OBSERVER_NODE: ('sim', False, 'command_watchdog'),
    topics.CONTROLLER_NODE: ('sim', False, 'command_watchdog'),
    topics.RECORDER_NODE: ('sim', True, 'abort by the tuner'),
    topics.BRIDGE_NODE: ('bridge', False, 'device watchdog'),
    'sim_device': ('bridge', False, 'measurement_watchdog'),  # the device falls silent
}


def udp_no_ports() -> int:
    """The kernel's count of UDP datagrams that no socket took (/proc/net/snmp ``NoPorts``):
    a bridge connected to its device leaves every datagram from elsewhere to this count."""
    lines = [line.split() for line in Path('/proc/net/snmp').read_text().splitlines()
             if line.startswith('Udp:')]
    return int(lines[1][lines[0].index('NoPorts')])


class Flood:
    """Hostile UDP traffic at a port on loopback, from a thread: random bytes, well-formed
    measurements with a wrong MAC, packets without a MAC, empty and 60 KB datagrams, from
    several local addresses, at ``rate_hz`` until :meth:`stop` or ``max_s`` (bounded: it
    stops by itself)."""

    def __init__(self, port: int, rate_hz: float = 3000.0, max_s: float = 120.0) -> None:
        import socket

        from ehs_rig import rig_protocol as rp
        self.sent = 0
        self._stop = threading.Event()
        self._target = ('127.0.0.1', port)
        self._socks = []
        for host in ('127.0.0.2', '127.0.0.3', '127.0.0.1'):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((host, 0))
            self._socks.append(sock)
        forger = rp.Sender(os.urandom(32))
        self._kinds = [lambda: os.urandom(120), lambda: b'',
                       lambda: forger.packet(rp.MEASUREMENT, time.monotonic_ns(), 1, 500.0),
                       lambda: forger.packet(rp.MEASUREMENT, 0, 1, 500.0)[:rp.BODY_SIZE],
                       lambda: os.urandom(60_000)]
        self._period_s = 1.0 / rate_hz
        self._max_s = max_s
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        t0 = next_t = time.monotonic()
        while not self._stop.is_set() and time.monotonic() - t0 < self._max_s:
            data = self._kinds[self.sent % len(self._kinds)]()
            try:
                self._socks[self.sent % len(self._socks)].sendto(data, self._target)
            except OSError:
                pass  # a full buffer or an ICMP error from an earlier datagram
            self.sent += 1
            next_t += self._period_s
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def stop(self) -> int:
        """Stop; returns how many datagrams were sent."""
        self._stop.set()
        self._thread.join(5.0)
        for sock in self._socks:
            sock.close()
        return self.sent
