"""What the simulator node and the hardware bridge share: the rig's side of the topic contract.

Both publish ``ehs/measurement``, ``clock`` and ``ehs/episode_status``, take
``ehs/valve_command``, serve ``ehs/plant/reset``, ``ehs/plant/start_episode``,
``ehs/plant/clear_fault``, ``ehs/plant/abort`` and ``ehs/plant/stop`` (std_srvs/Trigger), and
declare the same
parameters (Table 1, the simulation settings, and the supervisor's ``safety.*`` limits).
Every measurement and command passes the :class:`~ehs_rig.safety.Supervisor`; a fault
closes the valve, ends the episode as FAILED, is reported on ``diagnostics`` at once, and
refuses resets and starts until cleared.

Fused (:meth:`RigNode.fuse`, the ``fused`` deployment, the ros2_control pattern): the loop's
own thread hands each measurement to the observer and the controller in this process
(:class:`FusedLoop`), gives the valve the command, and only then publishes the sample's topics,
so no DDS hop sits between a reading and its command. How long each stage of a period took,
and which stage made a late period late, is on ``diagnostics`` and in a watchdog's fault.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

from diagnostic_msgs.msg import DiagnosticStatus
from ehs_interfaces.msg import EpisodeStatus, Measurement, ValveCommand
from ehs_interfaces.srv import Reset, StartEpisode
from rclpy.node import Node
from rclpy.publisher import Publisher
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from ehs_common import topics
from ehs_common.outcomes import EpisodeEnd
from ehs_common.parameters import PlantParameters, SimulationSettings
from ehs_common.ros_shell import (
    LATCHED_QOS,
    LOOP_QOS,
    Diagnostics,
    RecordParameters,
    extra_publishers,
    publisher_names,
    set_stamp,
    set_time,
)
from ehs_rig.safety import LoopLatency, SafetyLimits, StageTimes, Supervisor

CONTINUOUS = 2**62  # the samples of a continuous episode: no end of its own


class FusedLoop(Protocol):
    """The observer and the controller as the rig's loop thread calls them in-process."""

    def step(self, m: Measurement, marks: list[float]) -> ValveCommand:
        """The command for measurement ``m``; appends the monotonic time [s] at the end of
        each stage (observer, controller) to ``marks``."""
        ...

    def pending(self) -> list[tuple[Publisher, Any]]:
        """(publisher, message) of what the step left to publish (state, command, reference)."""
        ...


class RigNode(Node):
    """Base of the plant simulator and the bridge; subclasses drive the samples.

    ``clock`` is the monotonic clock [s] that the supervisor, the watchdogs and the latency
    figures run on; tests inject one they step by hand, so that what trips when does not
    depend on how fast the machine is.
    """

    def __init__(self, name: str, clock: Callable[[], float] = time.monotonic,
                 **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self._now = clock
        self._params = RecordParameters(self, PlantParameters())
        self._sim_params = RecordParameters(self, self._simulation_defaults(),
                                            on_change=self._on_settings)
        self._limits = RecordParameters(self, SafetyLimits(), prefix='safety.')
        period = self._sim_params.value.period_s
        self.supervisor = Supervisor(self._limits.value, period)
        # Load the supervisor's compiled checks now, not at a loop's first sample.
        warm = Supervisor(self._limits.value, period)
        warm.measurement(0, 0.0, 0.0, 0.0, 0.0)
        warm.command(0.0, 0.0)
        self.latency = LoopLatency(period)
        # From each sample's start (its deadline, or the reading's arrival) to the valve
        # getting its command, on time.monotonic: what a late wake-up costs shows here.
        self.deadline = LoopLatency(period)
        self.fused: FusedLoop | None = None
        self.stage_times: StageTimes | None = None
        self._meas_pending = False
        # The bridge calls in from its receiver thread: one lock around the loop's state.
        self._lock = threading.RLock()
        self._pub_meas = self.create_publisher(Measurement, topics.MEASUREMENT, LOOP_QOS)
        self._pub_clock = self.create_publisher(Clock, topics.CLOCK, LOOP_QOS)
        self._pub_status = self.create_publisher(EpisodeStatus, topics.EPISODE_STATUS, LATCHED_QOS)
        self._sub_cmd = self.create_subscription(ValveCommand, topics.VALVE_COMMAND,
                                                 self._on_command_topic, LOOP_QOS)
        self.create_service(Reset, topics.PLANT_RESET, self._on_reset)
        self.create_service(StartEpisode, topics.PLANT_START, self._on_start)
        self.create_service(Trigger, topics.PLANT_CLEAR_FAULT, self._on_clear_fault)
        self.create_service(Trigger, topics.PLANT_ABORT, self._on_abort)
        self.create_service(Trigger, topics.PLANT_STOP, self._on_stop)
        self._running = False
        self.recorded = False  # the last reset expected a recorder on the loop's topics
        self._samples = 0
        self._episode_samples = 0
        self.counts = {'samples_published': 0, 'commands_applied': 0,
                       'commands_unexpected': 0, 'commands_repeated': 0, 'commands_echoed': 0,
                       'episodes': 0}
        # (sample, voltage [V]) of the last command applied: a copy of it is a repeat.
        self._last_command: tuple[int, float] = (-1, math.nan)
        self._diag = Diagnostics(self, self._diag_values)
        self._msg = Measurement()
        self._clock_msg = Clock()
        self._deferred = False
        self._valve_zero_s = math.nan  # monotonic time the last episode put the valve at 0 V

    # -- for subclasses ---------------------------------------------------------------------
    def _simulation_defaults(self) -> SimulationSettings:
        """The defaults of the simulation settings parameters (before any file)."""
        return SimulationSettings()

    def _on_settings(self, settings: SimulationSettings) -> None:
        """Runtime change of the simulation settings (noise, seed)."""

    def _extra_links(self, expect_recorder: bool) -> str | None:
        """Links still unmatched (None when ready) before a reset is accepted."""
        raise NotImplementedError

    def _reset_rig(self, initial_force_n: float) -> str | None:
        """Bring the rig to rest at the force; return why not, or None."""
        raise NotImplementedError

    def _start_refusal(self) -> str | None:
        """Why the rig cannot start an episode now, beyond the checks all rigs share."""
        return None

    def _begin(self) -> None:
        """Start producing samples (the episode is marked running)."""
        raise NotImplementedError

    def _valve_zero(self) -> None:
        """Put the valve at 0 V now (a fault, or the end of an episode)."""

    def _on_command(self, msg: ValveCommand) -> None:
        raise NotImplementedError

    def _extra_diagnostics(self) -> dict:
        return {}

    def _apply_fused(self, cmd: ValveCommand) -> None:
        """Fused: the command the in-process controller computed, as if it had arrived."""
        raise NotImplementedError

    def fuse(self, loop: FusedLoop, stages: tuple[str, ...]) -> None:
        """Run the observer and the controller of ``loop`` in this node's loop thread."""
        self.fused = loop
        self.stage_times = StageTimes(stages, self._sim_params.value.period_s)

    @property
    def loop_lock(self) -> threading.RLock:
        """The lock the loop's state is changed under (a fused loop's nodes share it)."""
        return self._lock

    def _fused_answer(self, marks: list[float]) -> None:
        """Fused: the sample just measured goes through the observer and the controller, the
        valve gets the command, then the topics go out. ``marks``: the period's start and the
        end of each stage so far [s, monotonic]; the rig's own stage ends now."""
        assert self.fused is not None and self.stage_times is not None
        marks.append(time.monotonic())
        cmd = self.fused.step(self._msg, marks)
        self._apply_fused(cmd)
        marks.append(time.monotonic())
        valve = len(marks) - 2
        # Published from this thread: a publisher thread would not help, since rclpy holds the
        # GIL through a DDS write, also one that blocks (see docs/live.md).
        for publisher, msg in self.fused.pending():
            publisher.publish(msg)
        self._flush_deferred()
        marks.append(time.monotonic())
        self.stage_times.period(marks, valve)

    # -- shared -----------------------------------------------------------------------------
    def _diag_values(self) -> dict:
        values = {**self.counts, 'running': self._running, **self.supervisor.report(),
                  'valve_zero_time_s': f'{self._valve_zero_s:.6f}',
                  **self._extra_diagnostics()}
        if self.latency.total:
            values.update({k: str(v) if isinstance(v, int) else f'{v:.4g}'
                           for k, v in self.latency.summary().items()})
        if self.deadline.total:
            values.update({f'deadline_{k}': str(v) if isinstance(v, int) else f'{v:.4g}'
                           for k, v in self.deadline.summary().items()})
        if self.stage_times is not None:
            values.update(self.stage_times.summary())
            values['deployment'] = 'fused'
        return values

    def _publish_measurement(self, k: int, t_ns: int, force_n: float, p1_pa: float,
                             p2_pa: float, applied_v: float, rig_sample: int,
                             defer: bool = False) -> None:
        """Publish sample k; with ``defer`` the clock waits for :meth:`_flush_deferred`.

        ``applied_v`` is the voltage the valve was driven with over the period that ended at
        this reading, as the rig itself knows it [V]: over a realtime link it differs from the
        recorded command whenever a command came late or was replaced, and identification
        needs the voltage the plant really got. ``rig_sample`` is the rig's own counter: where
        it jumps, the link dropped readings, and identification keeps the time grid.

        Realtime rigs defer everything but the measurement until the command has come back:
        each publish holds the GIL for tens of microseconds, on the loop's critical path.
        """
        m = self._msg
        set_stamp(m.header, t_ns)
        m.sample, m.force_n, m.p1_pa, m.p2_pa = k, force_n, p1_pa, p2_pa
        m.valve_applied_v, m.rig_sample = applied_v, rig_sample
        if self.fused is None:
            self._pub_meas.publish(m)
        else:  # fused: the valve gets its command first
            self._meas_pending = True
        self._diag.stamp_ns = t_ns
        self.counts['samples_published'] += 1
        self._episode_samples += 1
        set_time(self._clock_msg.clock, t_ns)
        self._deferred = True
        if not defer:
            self._flush_deferred()

    def _flush_deferred(self) -> None:
        """Publish what the last sample deferred (the clock; subclasses add theirs)."""
        if self._deferred:
            self._deferred = False
            if self._meas_pending:
                self._meas_pending = False
                self._pub_meas.publish(self._msg)
            self._pub_clock.publish(self._clock_msg)

    def _on_reset(self, req: Reset.Request, res: Reset.Response) -> Reset.Response:
        # Checked before anything changes: a refused reset (NaN is the runner's probe) is
        # harmless even when it arrives during an episode. A latched fault is named first.
        f0 = req.initial_force_n
        limit = self._params.value.max_force_n
        with self._lock:
            if self.supervisor.fault is not None:
                res.success, res.fault_latched = False, True
                res.message = (f'safety fault latched ({self.supervisor.fault.reason}): call '
                               f'{self.resolve_service_name(topics.PLANT_CLEAR_FAULT)} first')
                return res
            if not (math.isfinite(f0) and abs(f0) < limit):
                res.success = False
                res.message = f'initial force {f0} N refused (need |F| < {limit:g} N)'
                return res
            if dup := extra_publishers(self, {self._sub_cmd: 1}):
                res.success, res.message = False, dup
                return res
            waiting = self._extra_links(bool(req.expect_recorder))
            if waiting:
                res.success, res.not_ready, res.message = False, True, waiting
                return res
            if self._running:
                self._finish(EpisodeStatus.FAILED, 'reset during the episode', EpisodeEnd.RESET)
            self.recorded = bool(req.expect_recorder)
            self._last_command = (-1, math.nan)
            why = self._reset_rig(f0)
        res.success = why is None
        res.message = why or f'at rest at {f0:g} N'
        return res

    def _on_start(self, req: StartEpisode.Request,
                  res: StartEpisode.Response) -> StartEpisode.Response:
        period = self._sim_params.value.period_s
        with self._lock:
            if not (math.isfinite(req.duration_s) and req.duration_s >= 0):
                res.success, res.message = False, (f'duration must be > 0 s (or 0: '
                                                   f'continuous), got {req.duration_s}')
            elif self._running:
                res.success, res.message = False, 'an episode is already running'
            elif self.supervisor.fault is not None:
                res.success = False
                res.message = f'safety fault latched: {self.supervisor.fault.reason}'
            elif self.fused is None and self._pub_meas.get_subscription_count() == 0:
                # (fused, the loop's observer is in-process: a recorder is optional, as in
                # _extra_links)
                res.success, res.message = False, 'nobody subscribes to the measurement yet'
            elif refusal := self._start_refusal():
                res.success, res.message = False, refusal
            else:
                continuous = req.duration_s == 0
                self._samples = CONTINUOUS if continuous else int(round(req.duration_s
                                                                         / period)) + 1
                self._running = True
                self.counts['episodes'] += 1
                self.latency.reset()
                self.deadline.reset()
                if self.stage_times is not None:
                    self.stage_times.reset()
                self._episode_samples = 0
                self._status(EpisodeStatus.RUNNING, '')
                res.success, res.samples = True, 0 if continuous else self._samples
                res.message = (f'continuous at {period * 1e3:g} ms, until '
                               f'{self.resolve_service_name(topics.PLANT_STOP)}' if continuous
                               else f'{self._samples} samples at {period * 1e3:g} ms')
                self._begin()
        return res

    def _on_clear_fault(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        with self._lock:
            fault = self.supervisor.clear()
        res.success = True
        res.message = f'cleared: {fault.reason}' if fault else 'no fault was latched'
        if fault:
            self._diag.set(DiagnosticStatus.OK, res.message)
            self.get_logger().warning(f'safety fault {res.message} (by service call)')
            self._diag.publish()
        return res

    def _on_abort(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        # The tuner calls this when a node of the graph died: the loop is broken, 0 V now.
        with self._lock:
            running = self._running
            if running:
                self._finish(EpisodeStatus.FAILED, 'aborted by a service call: valve at 0 V',
                             EpisodeEnd.ABORTED)
            else:
                self._valve_zero()
        res.success = True
        res.message = 'episode aborted, valve at 0 V' if running else 'no episode was running'
        return res

    def _on_command_topic(self, msg: ValveCommand) -> None:
        """A command from the topic. Fused, the valve already had it (these are the own
        controller's, published for the recorder after the fact); a second publisher on the
        topic is a conflict, as in the other deployments."""
        if self.fused is None:
            self._on_command(msg)
            return
        # (no lock for the usual case: the loop thread must not wait on this one) Its own
        # command coming back is an echo, not a controller repeating itself.
        self.counts['commands_echoed'] += 1
        if self._running and self._sub_cmd.get_publisher_count() > 1:
            with self._lock:
                if not self._running:
                    return
                self.counts['commands_unexpected'] += 1
                who = publisher_names(self, self._sub_cmd.topic_name)
                self._finish(EpisodeStatus.FAILED, (
                    f'conflicting valve commands: {len(who)} publishers on '
                    f'{self._sub_cmd.topic_name} ({", ".join(who) or "?"}) in a fused loop '
                    'whose controller is in-process: valve held at 0 V'), EpisodeEnd.CONFLICT)

    def _on_stop(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        # An operator ends the episode (a continuous one, say): completed, valve at 0 V.
        with self._lock:
            running = self._running
            if running:
                self._finish(EpisodeStatus.COMPLETED, 'stopped by a service call')
        res.success = True
        res.message = (f'stopped after {self._episode_samples} samples, valve at 0 V'
                       if running else 'no episode was running')
        return res

    def _answered_again(self, msg: ValveCommand) -> None:
        """A command for a sample that was already answered (or never sent), mid-episode.

        A copy of the last command (same sample and voltage: the controller answering a
        retransmitted sample) is counted and ignored. Anything else comes from a publisher
        the loop does not know: the episode fails at once with 0 V, naming the publishers.
        """
        if (msg.sample, msg.voltage_v) == self._last_command:
            self.counts['commands_repeated'] += 1
            return
        self.counts['commands_unexpected'] += 1
        who = publisher_names(self, self._sub_cmd.topic_name)
        last_k, last_v = self._last_command
        self._finish(EpisodeStatus.FAILED, (
            f'conflicting valve commands: {msg.voltage_v:.6g} V for sample {msg.sample} after '
            f'{last_v:.6g} V for sample {last_k}; publishers on {self._sub_cmd.topic_name}: '
            f'{", ".join(who) or "?"}: valve held at 0 V'), EpisodeEnd.CONFLICT)

    def _fault_detected(self) -> None:
        """The supervisor has latched a fault: valve to 0 V, episode FAILED, report at once."""
        self._valve_zero()
        fault = self.supervisor.fault
        assert fault is not None  # called once the supervisor latched one
        reason = f'safety: {fault.reason}: valve held at 0 V'
        late = self.stage_times.late_note() if self.stage_times is not None else ''
        if late and fault.kind.watchdog:
            reason += f'; {late}'
        if self._running:
            self._finish(EpisodeStatus.FAILED, reason, fault.kind.end)
        else:
            self._diag.set(DiagnosticStatus.ERROR, reason)
            self._diag.publish()

    def _safe_hold(self, msg: ValveCommand) -> None:
        """The controller held 0 V (its state was invalid): the loop no longer controls, so
        the episode ends here, as the twin ends it, and the valve stays at 0 V."""
        self._finish(EpisodeStatus.FAILED, f'safe hold: the controller held 0 V at sample '
                     f'{msg.sample}: the state it got was invalid (see the observer)',
                     EpisodeEnd.SAFE_HOLD)

    def _finish(self, status: int, reason: str,
                end: EpisodeEnd = EpisodeEnd.COMPLETED) -> None:
        self._flush_deferred()
        self._running = False
        self.supervisor.disarm()
        self._valve_zero()
        self._valve_zero_s = self._now()
        if status == EpisodeStatus.FAILED:
            self._diag.set(DiagnosticStatus.ERROR, reason)
            self.get_logger().error(reason)
        else:
            self._diag.set(DiagnosticStatus.OK, 'episode completed')
        self._status(status, reason, end)
        self._diag.publish()

    def _status(self, status: int, reason: str, end: EpisodeEnd = EpisodeEnd.COMPLETED) -> None:
        msg = EpisodeStatus(status=status, samples=self._episode_samples,
                            reason=reason, end=int(end))
        set_stamp(msg.header, self._diag.stamp_ns)
        self._pub_status.publish(msg)
