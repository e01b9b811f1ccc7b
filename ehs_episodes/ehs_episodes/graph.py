"""Drive episodes through a running ROS graph (its processes: :mod:`.processes`).

:class:`EpisodeRunner` is a node of its own in the calling process: it waits for discovery,
sets gains through the controller's parameter service, resets the nodes, records the episode
and waits for the plant to say it is over. :func:`run_graph_episode` starts a graph, runs one
episode and stops it.
"""
from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ehs_interfaces.msg import EpisodeStatus
from ehs_interfaces.srv import Reset, StartEpisode, StartRecording, StopRecording
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.client import Client
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger

from ehs_common import topics
from ehs_common.outcomes import EpisodeEnd
from ehs_common.ros_shell import DIAGNOSTICS_QOS, LATCHED_QOS
from ehs_episodes.bag_io import read_episode
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.graph_options import Deployment
from ehs_episodes.processes import GraphError, GraphProcesses

# A failed episode's bag is closed once no per-sample topic's count has moved for this long
# [s]: a dead node's topics stay short for ever (it waited the whole 10 s for them), and what
# the living ones still had in flight is in by then (the host's stalls are ~0.1 s).
BAG_SETTLE_S = 0.5


@dataclass
class EpisodeResult:
    """What one graph episode produced."""

    bag: Path
    data: EpisodeData
    samples: int
    wall_s: float        # whole episode: gains, resets, loop, closing and reading the bag [s]
    loop_wall_s: float   # from the plant's start to its end of episode [s]
    counts: dict[str, int]
    rig: dict[str, str] = field(default_factory=dict)  # the rig's diagnostics at the end


class EpisodeRunner(Node):
    """Drives episodes on one running graph instance (namespace)."""

    def __init__(self, processes: GraphProcesses | None = None, namespace: str = '',
                 clear_faults: bool = True, watch_processes: bool = True) -> None:
        super().__init__('episode_runner', namespace=namespace or '/')
        self.processes = processes
        # watch_processes=False: a dead node is left to the rig's own watchdogs (tests do this).
        self._watch = watch_processes
        self.plant_node = processes.plant_node if processes else topics.PLANT_NODE
        self.ground_truth = processes.ground_truth if processes else True
        # fused: the observer and the controller get the loop in-process, not by topic
        self.fused = processes is not None and processes.options.deployment in (
            Deployment.FUSED, Deployment.COMPILED)
        # A simulated rig's latched safety fault is cleared before the next episode (logged);
        # with clear_faults=False a latched fault stops the runner, for an operator to clear.
        self.clear_faults = clear_faults
        # The runner only waits on services and one status topic, so the plain executor is
        # enough here (and its spin_once(timeout) is what the waits are built on).
        self._executor = SingleThreadedExecutor()
        self._executor.add_node(self)
        self._set_params = {n: self.create_client(SetParametersAtomically,
                                                  f'{n}/set_parameters_atomically')
                            for n in (topics.CONTROLLER_NODE, topics.OBSERVER_NODE,
                                      self.plant_node)}
        self._plant_clear = self.create_client(Trigger, topics.PLANT_CLEAR_FAULT)
        self._plant_abort = self.create_client(Trigger, topics.PLANT_ABORT)
        self._plant_reset = self.create_client(Reset, topics.PLANT_RESET)
        self._plant_start = self.create_client(StartEpisode, topics.PLANT_START)
        self._obs_reset = self.create_client(Reset, topics.OBSERVER_RESET)
        self._ctl_reset = self.create_client(Reset, topics.CONTROLLER_RESET)
        self._rec_start = self.create_client(StartRecording, topics.RECORDER_START)
        self._rec_stop = self.create_client(StopRecording, topics.RECORDER_STOP)
        self._status: EpisodeStatus | None = None
        self.create_subscription(EpisodeStatus, topics.EPISODE_STATUS, self._on_status,
                                 LATCHED_QOS)
        # The last diagnostics key/values of each node (by its short name), with a count.
        self.diagnostics: dict[str, dict[str, str]] = {}
        self._diag_count: dict[str, int] = {}
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics,
                                 DIAGNOSTICS_QOS)

    def _on_status(self, msg: EpisodeStatus) -> None:
        self._status = msg

    @property
    def status(self) -> EpisodeStatus | None:
        """The rig's last episode status heard since the last start (None before any)."""
        return self._status

    def diagnostics_count(self, node: str) -> int:
        """How many diagnostics messages came from ``node`` so far."""
        return self._diag_count.get(node, 0)

    def spin_once(self, timeout_s: float) -> None:
        """Serve the runner's subscriptions for up to ``timeout_s``."""
        self._executor.spin_once(timeout_sec=timeout_s)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            name = st.name.rsplit('/', 1)[-1]
            if st.name.rsplit('/', 1)[0] != self.get_namespace().rstrip('/'):
                continue
            level = ord(st.level) if isinstance(st.level, bytes) else int(st.level)
            self.diagnostics[name] = {'level': str(level),
                                      'message': st.message,
                                      **{kv.key: kv.value for kv in st.values}}
            self._diag_count[name] = self._diag_count.get(name, 0) + 1

    def _check_alive(self) -> None:
        if self.processes is None or not self._watch:
            return
        dead = self.processes.dead()
        if dead:
            name, code = next(iter(dead.items()))
            raise GraphError(f'node process {name} exited with code {code}:\n'
                             f'{self.processes.log_tail(name)}')

    def _spin_until(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            self._check_alive()
            if time.monotonic() > deadline:
                raise GraphError(f'timed out after {timeout_s:g} s waiting for {what}')
            self._executor.spin_once(timeout_sec=0.02)

    def _call(self, client: Client, request: Any, timeout_s: float = 10.0) -> Any:
        future = client.call_async(request)
        self._spin_until(future.done, timeout_s, f'an answer from {client.srv_name}')
        return future.result()

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        """Wait until every service answers and every loop link is matched (discovery).

        A service counts as ready once it has answered a harmless probe request: the server
        being discovered is not enough, since its reply can still be lost while the reply
        path is being matched.
        """
        deadline = time.monotonic() + timeout_s
        # Every probe is refused without effect, so that one delivered late is harmless.
        nan = float('nan')
        probes = [*((n, c, SetParametersAtomically.Request())
                    for n, c in self._set_params.items()),
                  (self.plant_node, self._plant_reset, Reset.Request(initial_force_n=nan)),
                  (topics.OBSERVER_NODE, self._obs_reset, Reset.Request(initial_force_n=nan)),
                  (topics.CONTROLLER_NODE, self._ctl_reset, Reset.Request(initial_force_n=nan)),
                  (self.plant_node, self._plant_start, StartEpisode.Request(duration_s=nan)),
                  (topics.RECORDER_NODE, self._rec_start, StartRecording.Request(bag_path='')),
                  (topics.RECORDER_NODE, self._rec_stop,
                   StopRecording.Request(expected_samples=2**63, force=False))]
        for node, client, request in probes:
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    seen = (node, self.get_namespace()) in \
                        self.get_node_names_and_namespaces()
                    raise GraphError(f'timed out after {timeout_s:g} s waiting for '
                                     f'{client.srv_name} to answer (its node {node} is '
                                     f'{"" if seen else "not "}in the ROS graph)')
                self._spin_until(client.service_is_ready, left, f'the service {client.srv_name}')
                future = client.call_async(request)
                try:
                    self._spin_until(future.done, min(1.0, left), client.srv_name)
                    break
                except GraphError:
                    self._check_alive()
                    client.remove_pending_request(future)
        # Each loop topic needs its consumer in the loop and the recorder.
        loop = 0 if self.fused else 1
        links = {topics.MEASUREMENT: 1 + loop, topics.STATE: 1 + loop,
                 topics.VALVE_COMMAND: 2, topics.REFERENCE: 1}
        if self.ground_truth:
            links[topics.GROUND_TRUTH] = 1
        self._spin_until(lambda: all(self.count_subscribers(t) >= n and self.count_publishers(t)
                                     >= 1 for t, n in links.items()),
                         max(0.1, deadline - time.monotonic()), 'the loop topics to be matched')
        if self.count_publishers(topics.MEASUREMENT) > 1:
            name = self.resolve_topic_name(topics.MEASUREMENT)
            raise GraphError(f'more than one plant publishes {name}'
                             ': another graph runs in this ROS domain and namespace; use another '
                             '--namespace or ROS_DOMAIN_ID')

    def set_node_parameters(self, node: str, values: dict[str, float | bool | int | str],
                       what: str) -> None:
        """Set parameters of one node as one atomic change; raise with the node's reason."""
        req = SetParametersAtomically.Request()
        req.parameters = [Parameter(name=n, value=_parameter_value(v)) for n, v in values.items()]
        res = self._call(self._set_params[node], req).result
        if not res.successful:
            raise GraphError(f'{node} refused {what}: {res.reason}')

    def set_gains(self, k1: float, k2: float, k3: float) -> None:
        """Set the controller's gains as one atomic parameter change; raise with its reason."""
        self.set_node_parameters(topics.CONTROLLER_NODE, {'k1': float(k1), 'k2': float(k2),
                                                      'k3': float(k3)},
                            f'gains ({k1:g}, {k2:g}, {k3:g})')

    def configure(self, spec: EpisodeSpec) -> None:
        """Apply an episode's runtime options to the running nodes (the period is fixed)."""
        for node, values in spec.node_parameters(self.plant_node).items():
            self.set_node_parameters(node, values, ', '.join(f'{k} {v}' for k, v in values.items()))

    def prepare(self, spec: EpisodeSpec, initial_force_n: float = 0.0,
                expect_recorder: bool = False) -> None:
        """The episode's options on the nodes, then the rig, the observer and the controller
        reset (each retried while its links are not matched yet)."""
        self.configure(spec)
        reset = Reset.Request(initial_force_n=initial_force_n, expect_recorder=expect_recorder)
        self._reset_plant(reset)
        for client in (self._obs_reset, self._ctl_reset):
            self._call_until_ready(client, reset, 'reset')

    def start(self, duration_s: float) -> int:
        """Start the loop for ``duration_s`` [s] (0: continuous, until the rig's
        ``ehs/plant/stop``); returns its samples (0: continuous)."""
        self._status = None
        start = self._call(self._plant_start, StartEpisode.Request(duration_s=duration_s))
        if not start.success:
            raise GraphError(f'plant refused to start: {start.message}')
        return int(start.samples)

    def run_episode(self, spec: EpisodeSpec, bag: Path, initial_force_n: float = 0.0,
                    timeout_s: float | None = None,
                    on_started: Callable[[int], None] | None = None) -> EpisodeResult:
        """One episode: gains, resets, record, run, stop recording, read the bag back.

        ``on_started(samples)`` is called once the plant has accepted the start.
        """
        t_start = time.monotonic()
        self.prepare(spec, initial_force_n, expect_recorder=True)
        self._call_until_ready(self._rec_start, StartRecording.Request(
            bag_path=str(bag), ground_truth=self.ground_truth,
            episode_json=json.dumps(spec.as_dict())), 'start recording')
        self._status = None
        diag_seen = self._diag_count.get(self.plant_node, 0)
        start = self._call(self._plant_start, StartEpisode.Request(duration_s=spec.duration_s))
        if not start.success:
            self._stop_recording(0, force=True)
            raise GraphError(f'plant refused to start: {start.message}')
        n = start.samples
        t_loop = time.monotonic()
        if on_started is not None:
            on_started(n)
        limit = timeout_s if timeout_s is not None else 60.0 + n * 0.05
        try:
            self._spin_until(lambda: self._status is not None and
                             self._status.status != EpisodeStatus.RUNNING, limit,
                             'the plant to end the episode')
        except GraphError:
            self.abort()  # a node died or the loop stalled: valve to 0 V before anything else
            raise
        status = self._status
        assert status is not None  # waited for above
        loop_wall = time.monotonic() - t_loop
        # The rig publishes its diagnostics (latency, faults, link counters) as it ends.
        try:
            # The one it publishes as the episode ends, not a periodic one from its middle.
            self._spin_until(lambda: self._diag_count.get(self.plant_node, 0) > diag_seen and
                             self.diagnostics[self.plant_node].get('running') == 'False', 2.0,
                             f'diagnostics from {self.plant_node}')
        except GraphError:
            pass  # diagnostics are best effort; the episode's outcome is the status
        rig = dict(self.diagnostics.get(self.plant_node, {}))
        if status.status == EpisodeStatus.FAILED:
            # Ended early: the bag is whole with the samples that went out, not the planned
            # ones; a node that died leaves its topics short, so once nothing moves, close.
            counts, complete = self._stop_recording(status.samples, force=False,
                                                    settle_s=BAG_SETTLE_S)
            raise GraphError(self._explain(status, counts), end=EpisodeEnd(status.end),
                             bag_complete=complete)
        counts, _ = self._stop_recording(n, force=False)
        data = read_episode(bag)
        return EpisodeResult(bag, data, n, time.monotonic() - t_start, loop_wall, counts, rig)

    def abort(self, timeout_s: float = 1.0) -> bool:
        """Ask the rig to end the episode and hold 0 V; False if it did not answer in time."""
        future = self._plant_abort.call_async(Trigger.Request())
        deadline = time.monotonic() + timeout_s
        while not future.done() and time.monotonic() < deadline:
            self._executor.spin_once(timeout_sec=0.005)
        if not future.done():
            self._plant_abort.remove_pending_request(future)
            return False
        return True

    def _reset_plant(self, request: Reset.Request) -> None:
        """Reset the rig; one that refuses for a latched fault is cleared first (simulation),
        or the runner stops (a real rig: an operator's call)."""
        res = self._call(self._plant_reset, request)
        if res.success:
            return
        if res.fault_latched:
            if not self.clear_faults:
                raise GraphError(f'{self.plant_node}: {res.message}', fault_latched=True)
            cleared = self._call(self._plant_clear, Trigger.Request())
            self.get_logger().warning(f'{self.plant_node}: safety fault {cleared.message}')
        elif not res.not_ready:
            raise GraphError(f'{self._plant_reset.srv_name} refused to reset: {res.message}')
        self._call_until_ready(self._plant_reset, request, 'reset')

    def _call_until_ready(self, client: Client, request: Any, what: str,
                          timeout_s: float = 30.0) -> Any:
        """Call until the node stops answering not_ready (its links are matched)."""
        deadline = time.monotonic() + timeout_s
        while True:
            res = self._call(client, request)
            if res.success:
                return res
            if not res.not_ready or time.monotonic() > deadline:
                raise GraphError(f'{client.srv_name} refused to {what}: {res.message}')
            self._executor.spin_once(timeout_sec=0.05)

    def _stop_recording(self, n: int, force: bool, wait_s: float = 10.0,
                        settle_s: float | None = None,
                        now: Callable[[], float] = time.monotonic) -> tuple[dict[str, int], bool]:
        """Close the bag once each per-sample topic has ``n`` samples; at once with ``force``,
        after ``wait_s`` [s] anyway, and with ``settle_s`` [s] once no count has moved for that
        long. Returns the recorded counts by topic, and whether every per-sample one reached
        ``n``."""
        deadline = now() + wait_s
        seen: list[int] | None = None
        moved = now()
        while True:
            late = force or now() > deadline
            res = self._call(self._rec_stop, StopRecording.Request(expected_samples=n,
                                                                   force=late))
            if res.success:
                return dict(zip(res.topics, res.counts, strict=True)), bool(res.complete)
            if late:
                raise GraphError(f'recorder could not close the bag: {res.message}')
            per_sample = [c for t, c in zip(res.topics, res.counts, strict=True)
                          if t in topics.PER_SAMPLE_TOPICS]  # (diagnostics go on)
            if per_sample != seen:
                seen, moved = per_sample, now()
            elif settle_s is not None and now() - moved >= settle_s:
                force = True
                continue
            self._executor.spin_once(timeout_sec=0.05)

    def _explain(self, status: EpisodeStatus, counts: dict[str, int]) -> str:
        """Say why: a safe hold with the observer's word for it; a silence with the node
        that fell silent, from process states and what the recorder heard."""
        reason = status.reason
        end = EpisodeEnd(status.end)
        if end is EpisodeEnd.SAFE_HOLD:
            obs = self.diagnostics.get(topics.OBSERVER_NODE, {})
            if obs.get('level') == str(ord(DiagnosticStatus.ERROR)):
                return f'episode failed: {reason}: {topics.OBSERVER_NODE}: {obs["message"]}'
            return f'episode failed: {reason}'
        if end is not EpisodeEnd.WATCHDOG:
            return f'episode failed: {reason}'
        if self.processes is not None and (dead := self.processes.dead()):
            who = ', '.join(f'{n} (exit code {c})' for n, c in dead.items())
            return f'episode failed: {reason}; silent node: {who} exited'
        if self.diagnostics.get(self.plant_node, {}).get('deployment') in ('fused',
                                                                           'compiled'):
            # One thread runs the rig, the observer and the controller: no node can fall
            # silent alone, and the rig's reason names the stage that was late.
            return f'episode failed: {reason}'
        m, s = counts.get(topics.MEASUREMENT, 0), counts.get(topics.STATE, 0)
        v = counts.get(topics.VALVE_COMMAND, 0)
        ns = self.get_namespace().rstrip('/')
        heard = f'recorded {m} measurements, {s} states, {v} valve commands'
        if s < m or v < s:
            who = topics.OBSERVER_NODE if s < m else topics.CONTROLLER_NODE
            return f'episode failed: {reason}; silent node: {ns}/{who} ({heard})'
        # Every sample that went out was answered: the rig side stopped sending samples
        # (a simulator or a device that fell silent), or its answers came too late.
        late = ''
        rig = self.diagnostics.get(self.plant_node, {})
        if rig.get('latency_p50_ms'):
            late = (f'; loop latency p50 {rig["latency_p50_ms"]} ms, p99 '
                    f'{rig.get("latency_p99_ms")} ms, {rig.get("late", "0")} late packets')
        return (f'episode failed: {reason}; no node fell behind ({heard}): the rig '
                f'{ns}/{self.plant_node} stopped getting fresh samples or answers in time{late}')

    def close(self) -> None:
        """Destroy the runner node."""
        self._executor.remove_node(self)
        self.destroy_node()


def _parameter_value(v: float | bool | int | str) -> ParameterValue:
    if isinstance(v, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=v)
    if isinstance(v, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=v)
    if isinstance(v, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v)
    return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=v)


def run_graph_episode(spec: EpisodeSpec, bag: Path, *, namespace: str = '',
                      ready_timeout_s: float = 90.0, **graph: Any) -> EpisodeResult:
    """Start a graph, run one episode into ``bag``, stop the graph (rclpy must be initialised).

    ``graph``: :class:`GraphProcesses` options (``options=GraphOptions(...)``, or one by one).
    """
    (result,) = run_graph_episodes([(spec, bag)], namespace=namespace,
                                   ready_timeout_s=ready_timeout_s, **graph)
    return result


def run_graph_episodes(episodes: Sequence[tuple[EpisodeSpec, Path]], *, namespace: str = '',
                       ready_timeout_s: float = 90.0, **graph: Any) -> list[EpisodeResult]:
    """:func:`run_graph_episode` for each (spec, bag) in turn, on one graph started once for
    all (each episode's options set on the nodes before it; the period, fixed at the start,
    must be the same for all: ValueError)."""
    if len({spec.period_s for spec, _ in episodes}) != 1:
        raise ValueError('one graph runs one period: give episodes of one period_s')
    procs = GraphProcesses(namespace=namespace, **graph)
    runner = None
    ok = False
    try:
        procs.start(episodes[0][0])
        runner = EpisodeRunner(procs, namespace, clear_faults=not procs.device)
        runner.wait_ready(ready_timeout_s)
        results = [runner.run_episode(spec, bag) for spec, bag in episodes]
        ok = True
        return results
    finally:
        if runner is not None:
            runner.close()
        procs.stop(ok=ok)


def init_ros() -> None:
    """rclpy.init() once, with DDS discovery kept on this machine unless the user chose.

    rclpy's own SIGINT handler is left out: it shuts the context down under the running
    code, which then dies with ExternalShutdownException before it can stop its graph.
    Without it Ctrl-C is a KeyboardInterrupt, the ``finally`` blocks stop the node
    processes with the context still valid, and the command says so in one line.
    """
    from rclpy.signals import SignalHandlerOptions
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if not rclpy.ok():
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
