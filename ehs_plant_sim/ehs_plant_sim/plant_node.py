"""ROS node of the simulated rig: publishes measurements, applies valve commands.

Clock modes:

- ``lockstep`` (default): publishes ``clock`` and one measurement per sample, waits for the
  valve command that answers that sample, integrates one period, and publishes the next.
  Deterministic and as fast as the graph can turn around. A command that does not come
  within ``command_timeout_s`` (wall time) ends the episode as FAILED, naming the sample.
  Recorded (a reset with ``expect_recorder``), it publishes no sample more than
  :data:`~ehs_common.topics.RECORDER_LEAD_SAMPLES` ahead of the recorder's progress: the loop
  topics keep a bounded history, and a recorder that a busy machine starves would otherwise
  lose samples. A recorder that does not catch up within ``recorder_timeout_s`` fails it.
- ``realtime``: steps on the wall clock at the period with the latest command, as a
  hardware bridge would (a thread of its own sleeps to each deadline: an rclpy timer at 1 kHz
  costs a core and fires late); a command older than ``stale_periods`` periods is replaced by 0 V,
  and the supervisor's watchdogs are armed. The measurement-to-command latency and the missed
  deadlines (no command for a sample before the next tick) are reported on ``diagnostics``.

The rig side of the contract (services, safety supervisor) is :class:`~.rig_node.RigNode`.
"""
from __future__ import annotations

import math
import sys
import threading
import time
from typing import Any

from ehs_interfaces.msg import EpisodeStatus, GroundTruth, RecorderProgress, ValveCommand

from ehs_common import topics
from ehs_common.outcomes import EpisodeEnd
from ehs_common.parameters import SimulationSettings
from ehs_common.ros_shell import (
    LOOP_QOS,
    PROGRESS_QOS,
    RecordParameters,
    run_nodes,
    set_stamp,
    unmatched_links,
)
from ehs_plant_sim.options import PlantNodeOptions
from ehs_plant_sim.rig_effects import PlantProfile, profile_defaults
from ehs_plant_sim.simulator import PlantFault, PlantSimulator
from ehs_rig.rig_node import RigNode


class PlantNode(RigNode):
    """The simulated rig behind the topic contract of the real one."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(topics.PLANT_NODE, **kwargs)
        self._opts = RecordParameters(self, PlantNodeOptions())
        self._effects = RecordParameters(self, self._effect_defaults)
        self.sim = PlantSimulator(self._params.value, self._sim_params.value,
                                  self._effects.value)
        self._pub_truth = self.create_publisher(GroundTruth, topics.GROUND_TRUTH, LOOP_QOS)
        self._pending_since = 0.0
        self._last_sent = 0.0
        self._held_v = 0.0
        self._held_sample = -1
        self.counts.update({'commands_rejected': 0, 'retransmits': 0, 'held_for_recorder': 0})
        self._sub_progress = self.create_subscription(
            RecorderProgress, topics.RECORDER_PROGRESS, self._on_progress, PROGRESS_QOS)
        self._recorded = 0      # the recorder's progress this episode [samples]
        self._held_since = math.nan  # monotonic time a sample began waiting for it, or NaN
        self._truth = GroundTruth()
        self._truth_pending = False
        self.create_timer(0.05, self._watchdog)
        self._rt_thread: threading.Thread | None = None
        self._episode_id = 0
        self._marks: list[float] = []  # this period's start and stage ends [s, monotonic]
        self._fresh = True  # reset since the last episode

    @property
    def _realtime(self) -> bool:
        return self._opts.value.clock_mode == 'realtime'

    # -- RigNode ----------------------------------------------------------------------------
    def _simulation_defaults(self) -> SimulationSettings:
        # The profile is declared first: the other plant settings start from its defaults.
        self._profile = RecordParameters(self, PlantProfile())
        sim, self._effect_defaults = profile_defaults(self._profile.value.plant_profile)
        return sim

    def _on_settings(self, settings: SimulationSettings) -> None:
        # Noise and seed take effect at the next reset; keep the current state meanwhile.
        x, k = self.sim.x.copy(), self.sim.sample
        self.sim = PlantSimulator(self._params.value, settings, self._effects.value)
        self.sim.x[:], self.sim.sample = x, k

    def _extra_diagnostics(self) -> dict:
        return {'sample': self.sim.sample, 'clock_mode': self._opts.value.clock_mode,
                'plant_profile': self._profile.value.plant_profile,
                'valve_v': self._held_v if self._realtime else self.sim.truth().valve_voltage_v}

    def _extra_links(self, expect_recorder: bool) -> str | None:
        rec = int(expect_recorder)
        truth = rec if self._opts.value.publish_ground_truth else 0
        paced = rec if not self._realtime else 0
        return unmatched_links({self._pub_meas: int(self.fused is None) + rec, self._pub_clock: rec,
                                self._pub_truth: truth},
                               {self._sub_cmd: 1, self._sub_progress: paced})

    def _reset_rig(self, initial_force_n: float) -> str | None:
        self.sim.reset(initial_force_n)
        self._held_v, self._held_sample = 0.0, -1
        self._fresh = True
        return None

    def _begin(self) -> None:
        if not self._fresh:
            # Started again without a reset (after ehs/plant/stop): the rig goes on from where
            # it stood, one period at 0 V (the valve held since the stop), so that the first
            # sample of this episode is a new one.
            try:
                self.sim.advance(0.0)
            except PlantFault as exc:
                self._finish(EpisodeStatus.FAILED, str(exc), EpisodeEnd.STROKE)
                return
        self._fresh = False
        self._recorded, self._held_since = 0, math.nan
        if self._realtime:
            self.supervisor.arm(self._now())
        if not self._publish_sample():
            return
        if self._realtime:
            self._episode_id += 1
            self._rt_thread = threading.Thread(target=self._realtime_loop,
                                               args=(self._episode_id,), name='rt-clock',
                                               daemon=True)
            self._rt_thread.start()

    def _valve_zero(self) -> None:
        self._held_v = 0.0

    def destroy_node(self) -> None:
        """Stop the realtime clock first."""
        with self._lock:
            self._running = False
        if self._rt_thread is not None and self._rt_thread is not threading.current_thread():
            self._rt_thread.join(1.0)
        super().destroy_node()

    # -- the loop ---------------------------------------------------------------------------
    def _publish_sample(self) -> bool:
        """Measure, check and publish the current sample; False if the supervisor tripped."""
        sim = self.sim
        k = sim.sample
        now = self._now()
        s = sim.measure()
        if not self.supervisor.measurement(k, s.force_n, s.p1_pa, s.p2_pa, now):
            self._fault_detected()
            return False
        realtime = self._realtime
        t_ns = (self.get_clock().now().nanoseconds if realtime
                else topics.sample_time_ns(k, sim.settings.period_s))
        if self._opts.value.publish_ground_truth:
            g = self._truth
            set_stamp(g.header, t_ns)
            (g.xp_m, g.vp_m_per_s, g.p1_pa, g.p2_pa, g.x1_force_n, g.x2_force_rate_n_per_s,
             g.x3_net_force_n, g.valve_voltage_v) = sim.truth()
            g.sample = k
            self._truth_pending = True
        self._publish_measurement(k, t_ns, s.force_n, s.p1_pa, s.p2_pa, sim.applied_v, k,
                                  defer=realtime)
        self._pending_since = self._last_sent = now
        if self._realtime:
            self.latency.sent(k, now)
            marks, self._marks = self._marks or [time.monotonic()] * 2, []
            self.deadline.sent(k, marks[0])
            if self.fused is not None and self._running:
                self._fused_answer(marks)
        return True

    def _apply_fused(self, cmd: ValveCommand) -> None:
        self._command(cmd)

    def _flush_deferred(self) -> None:
        super()._flush_deferred()
        if self._truth_pending:
            self._truth_pending = False
            self._pub_truth.publish(self._truth)

    def _on_command(self, msg: ValveCommand) -> None:
        with self._lock:
            self._command(msg)

    def _command(self, msg: ValveCommand) -> None:
        now = self._now()
        v = self.supervisor.command(msg.voltage_v, now)
        if not self.supervisor.ok:
            self.counts['commands_rejected'] += 1
            self._fault_detected()
            return
        if self._realtime:
            if self._running:
                if msg.sample > self.sim.sample:
                    # For a sample not measured yet: a late command of an earlier episode
                    # (whose samples ran further), never this one's.
                    self.counts['commands_unexpected'] += 1
                    return
                if msg.sample <= self._held_sample:
                    self._answered_again(msg)
                    return
                self.latency.answered(msg.sample, now)
                self.deadline.answered(msg.sample, time.monotonic())
                if self.fused is None:  # (fused: after the in-process nodes' topics)
                    self._flush_deferred()  # the loop has turned around: now the rest
            self._held_v, self._held_sample = v, msg.sample
            self._last_command = (msg.sample, msg.voltage_v)
            self.counts['commands_applied'] += 1
            if self._running and msg.safe_hold:
                self._safe_hold(msg)
            return
        if not self._running:
            self.counts['commands_unexpected'] += 1
            return
        if msg.sample != self.sim.sample:  # answered already, or never sent
            self._answered_again(msg)
            return
        self._last_command = (msg.sample, msg.voltage_v)
        self.counts['commands_applied'] += 1
        if msg.safe_hold:
            self._safe_hold(msg)
            return
        if self.sim.sample >= self._samples - 1:
            self._finish(EpisodeStatus.COMPLETED, '')
            return
        try:
            self.sim.advance(v)
        except PlantFault as exc:
            self._finish(EpisodeStatus.FAILED, str(exc), EpisodeEnd.STROKE)
            return
        if self._ahead_of_recorder():
            self._held_since = now
            self.counts['held_for_recorder'] += 1
            return
        self._publish_sample()

    def _ahead_of_recorder(self) -> bool:
        """Whether the next sample would be too far ahead of what the recorder wrote."""
        return (self.recorded and not self._realtime
                and self.sim.sample - self._recorded >= topics.RECORDER_LEAD_SAMPLES)

    def _on_progress(self, msg: RecorderProgress) -> None:
        with self._lock:
            self._recorded = max(self._recorded, int(msg.samples))
            if self._running and not math.isnan(self._held_since) \
                    and not self._ahead_of_recorder():
                self._held_since = math.nan
                self._publish_sample()

    def _realtime_loop(self, episode: int) -> None:
        period = self.sim.settings.period_s
        deadline = time.monotonic()
        while True:
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            with self._lock:
                # A clock thread serves its own episode only, never the next one.
                if not self._running or self._episode_id != episode:
                    return
                self._marks = [deadline, time.monotonic()]
                self._realtime_tick()

    def _realtime_tick(self) -> None:
        if self.supervisor.watchdog(self._now()) is not None:
            if self.stage_times is not None and self._marks:  # this wake-up, if it was late
                wake = self._marks[1] - self._marks[0]
                if wake > self.stage_times.period_s:
                    self.stage_times.last_late = ('wake-up', wake)
            self._fault_detected()
            return
        self._flush_deferred()  # if no command came for the last sample
        stale = self.sim.sample - self._held_sample > self._opts.value.stale_periods
        try:
            self.sim.advance(0.0 if stale else self._held_v)
        except PlantFault as exc:
            self._finish(EpisodeStatus.FAILED, str(exc), EpisodeEnd.STROKE)
            return
        if not self._publish_sample():
            return
        if self.sim.sample >= self._samples - 1:
            self._finish(EpisodeStatus.COMPLETED, '')

    def _watchdog(self) -> None:
        if not self._running or self._realtime:
            return
        now = self._now()
        opts = self._opts.value
        if not math.isnan(self._held_since):  # waiting for the recorder, not for a command
            if now - self._held_since > opts.recorder_timeout_s:
                self._finish(EpisodeStatus.FAILED,
                             f'the recorder fell behind: {self._recorded} samples written when '
                             f'sample {self.sim.sample} was due, no more within '
                             f'{opts.recorder_timeout_s:g} s: holding 0 V', EpisodeEnd.WATCHDOG)
            return
        waited = now - self._pending_since
        if waited > opts.command_timeout_s:
            self._finish(EpisodeStatus.FAILED,
                         f'no valve command for sample {self.sim.sample} within '
                         f'{opts.command_timeout_s:g} s: holding 0 V', EpisodeEnd.WATCHDOG)
        elif now - self._last_sent > opts.retransmit_s:
            # A sample lost to a discovery race is sent again; the observer and the controller
            # answer a repeated sample index with their previous output, unchanged.
            self.counts['retransmits'] += 1
            self._pub_meas.publish(self._msg)
            self._last_sent = now


def main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_plant_sim plant_sim``."""
    sys.exit(run_nodes([PlantNode], args))
