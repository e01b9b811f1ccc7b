"""ROS node of the simulated rig: publishes measurements, applies valve commands.

Clock modes:

- ``lockstep`` (default): publishes ``clock`` and one measurement per sample, waits for the
  valve command that answers that sample, integrates one period, and publishes the next.
  Deterministic and as fast as the graph can turn around. A command that does not come
  within ``command_timeout_s`` (wall time) ends the episode as FAILED, naming the sample.
- ``realtime``: steps on a wall-clock timer at the period with the latest command, as a
  hardware bridge would; a command older than ``stale_periods`` periods is replaced by 0 V.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticStatus
from ehs_interfaces.msg import EpisodeStatus, GroundTruth, Measurement, ValveCommand
from ehs_interfaces.srv import Reset, StartEpisode
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from . import topics
from .parameters import PlantParameters, SimulationSettings, positive, setting
from .ros_common import (
    LATCHED_QOS,
    LOOP_QOS,
    Diagnostics,
    RecordParameters,
    run_nodes,
    set_stamp,
    set_time,
    unmatched_links,
)
from .simulator import PlantFault, PlantSimulator


@dataclass(frozen=True)
class PlantNodeOptions:
    """How the node drives the simulation."""

    clock_mode: str = setting('lockstep', 'lockstep | realtime')
    command_timeout_s: float = positive(2.0, 'lockstep: wall time to wait for a command [s]',
                                        3600.0, read_only=False)
    retransmit_s: float = positive(0.25, 'lockstep: resend the pending sample after [s]',
                                   3600.0, read_only=False)
    stale_periods: int = setting(5, 'realtime: periods before a held command becomes 0 V',
                                 1, 1_000_000, read_only=False)
    publish_ground_truth: bool = setting(True, 'publish noise-free states (simulation only)')

    def cross_checks(self) -> list[str]:
        """clock_mode must be known."""
        if self.clock_mode not in ('lockstep', 'realtime'):
            return [f"clock_mode must be 'lockstep' or 'realtime', got {self.clock_mode!r}"]
        return []


class PlantNode(Node):
    """The simulated rig behind the topic contract of the real one."""

    def __init__(self, **kwargs) -> None:
        super().__init__(topics.PLANT_NODE, **kwargs)
        self._params = RecordParameters(self, PlantParameters())
        self._sim_params = RecordParameters(self, SimulationSettings(), on_change=self._resim)
        self._opts = RecordParameters(self, PlantNodeOptions())
        self.sim = PlantSimulator(self._params.value, self._sim_params.value)
        self._pub_meas = self.create_publisher(Measurement, topics.MEASUREMENT, LOOP_QOS)
        self._pub_truth = self.create_publisher(GroundTruth, topics.GROUND_TRUTH, LOOP_QOS)
        self._pub_clock = self.create_publisher(Clock, topics.CLOCK, LOOP_QOS)
        self._pub_status = self.create_publisher(EpisodeStatus, topics.EPISODE_STATUS, LATCHED_QOS)
        self._sub_cmd = self.create_subscription(ValveCommand, topics.VALVE_COMMAND,
                                                 self._on_command, LOOP_QOS)
        self.create_service(Reset, topics.PLANT_RESET, self._on_reset)
        self.create_service(StartEpisode, topics.PLANT_START, self._on_start)
        self._running = False
        self._samples = 0
        self._pending_since = 0.0
        self._last_sent = 0.0
        self._held_v = 0.0
        self._held_sample = -1
        self.counts = {'samples_published': 0, 'commands_applied': 0, 'commands_rejected': 0,
                       'commands_unexpected': 0, 'retransmits': 0, 'episodes': 0}
        self._diag = Diagnostics(self, self._diag_values)
        self._msg = Measurement()
        self._truth = GroundTruth()
        self._clock_msg = Clock()
        self.create_timer(0.05, self._watchdog)
        self._rt_timer = None

    # -- parameters -------------------------------------------------------------------------
    def _resim(self, settings: SimulationSettings) -> None:
        # Noise and seed take effect at the next reset; keep the current state meanwhile.
        x, k = self.sim.x.copy(), self.sim.sample
        self.sim = PlantSimulator(self._params.value, settings)
        self.sim.x[:], self.sim.sample = x, k

    def _diag_values(self) -> dict:
        return {**self.counts, 'running': self._running, 'sample': self.sim.sample,
                'clock_mode': self._opts.value.clock_mode}

    # -- services ---------------------------------------------------------------------------
    def _on_reset(self, req: Reset.Request, res: Reset.Response) -> Reset.Response:
        # Checked before anything changes: a refused reset (NaN is the runner's probe) is
        # harmless even when it arrives during an episode.
        f0 = req.initial_force_n
        if not (math.isfinite(f0) and abs(f0) < self._params.value.max_force_n):
            res.success = False
            res.message = (f'initial force {f0} N refused (need |F| < '
                           f'{self._params.value.max_force_n:g} N)')
            return res
        rec = int(req.expect_recorder)
        waiting = unmatched_links({self._pub_meas: 1 + rec, self._pub_clock: rec,
                                   self._pub_truth: rec if self._opts.value.publish_ground_truth
                                   else 0}, {self._sub_cmd: 1})
        if waiting:
            res.success, res.not_ready, res.message = False, True, waiting
            return res
        if self._running:
            self._finish(EpisodeStatus.FAILED, 'reset during the episode')
        self.sim.reset(f0)
        self._held_v, self._held_sample = 0.0, -1
        res.success, res.message = True, f'at rest at {req.initial_force_n:g} N'
        return res

    def _on_start(self, req: StartEpisode.Request,
                  res: StartEpisode.Response) -> StartEpisode.Response:
        period = self.sim.settings.period_s
        if not (math.isfinite(req.duration_s) and req.duration_s > 0):
            res.success, res.message = False, f'duration must be > 0 s, got {req.duration_s}'
            return res
        if self._running:
            res.success, res.message = False, 'an episode is already running'
            return res
        if self._pub_meas.get_subscription_count() == 0:
            res.success, res.message = False, 'nobody subscribes to the measurement yet'
            return res
        self._samples = int(round(req.duration_s / period)) + 1
        self._running = True
        self.counts['episodes'] += 1
        self._status(EpisodeStatus.RUNNING, '')
        res.success, res.samples = True, self._samples
        res.message = f'{self._samples} samples at {period * 1e3:g} ms'
        if self._opts.value.clock_mode == 'lockstep':
            self._publish_sample()
        else:
            self._publish_sample()
            self._rt_timer = self.create_timer(period, self._realtime_tick)
        return res

    # -- the loop ---------------------------------------------------------------------------
    def _publish_sample(self) -> None:
        sim = self.sim
        k = sim.sample
        t_ns = topics.sample_time_ns(k, sim.settings.period_s)
        if self._opts.value.clock_mode == 'realtime':
            t_ns = self.get_clock().now().nanoseconds
        s = sim.measure()
        m = self._msg
        set_stamp(m.header, t_ns)
        m.sample, m.force_n, m.p1_pa, m.p2_pa = k, s.force_n, s.p1_pa, s.p2_pa
        # The measurement goes first: it starts the loop's critical path; clock and ground truth
        # are only for the recorder and sim-time followers.
        self._pub_meas.publish(m)
        set_time(self._clock_msg.clock, t_ns)
        self._pub_clock.publish(self._clock_msg)
        if self._opts.value.publish_ground_truth:
            g = self._truth
            set_stamp(g.header, t_ns)
            (g.xp_m, g.vp_m_per_s, g.p1_pa, g.p2_pa, g.x1_force_n, g.x2_force_rate_n_per_s,
             g.x3_net_force_n, g.valve_voltage_v) = sim.truth()
            g.sample = k
            self._pub_truth.publish(g)
        self._diag.stamp_ns = t_ns
        self.counts['samples_published'] += 1
        self._pending_since = self._last_sent = time.monotonic()

    def _on_command(self, msg: ValveCommand) -> None:
        v = msg.voltage_v
        if not math.isfinite(v) or abs(v) > 1e6:
            self.counts['commands_rejected'] += 1
            self._diag.set(DiagnosticStatus.WARN, f'rejected valve command {v!r}: holding 0 V')
            v = 0.0
        if self._opts.value.clock_mode == 'realtime':
            self._held_v, self._held_sample = v, msg.sample
            self.counts['commands_applied'] += 1
            return
        if not self._running or msg.sample != self.sim.sample:
            self.counts['commands_unexpected'] += 1
            return
        self.counts['commands_applied'] += 1
        if self.sim.sample >= self._samples - 1:
            self._finish(EpisodeStatus.COMPLETED, '')
            return
        try:
            self.sim.advance(v)
        except PlantFault as exc:
            self._finish(EpisodeStatus.FAILED, str(exc))
            return
        self._publish_sample()

    def _realtime_tick(self) -> None:
        if not self._running:
            return
        stale = self.sim.sample - self._held_sample > self._opts.value.stale_periods
        try:
            self.sim.advance(0.0 if stale else self._held_v)
        except PlantFault as exc:
            self._finish(EpisodeStatus.FAILED, str(exc))
            return
        self._publish_sample()
        if self.sim.sample >= self._samples - 1:
            self._finish(EpisodeStatus.COMPLETED, '')

    def _watchdog(self) -> None:
        if not self._running or self._opts.value.clock_mode != 'lockstep':
            return
        now = time.monotonic()
        waited = now - self._pending_since
        opts = self._opts.value
        if waited > opts.command_timeout_s:
            self._finish(EpisodeStatus.FAILED,
                         f'no valve command for sample {self.sim.sample} within '
                         f'{opts.command_timeout_s:g} s: holding 0 V')
        elif now - self._last_sent > opts.retransmit_s:
            # A sample lost to a discovery race is sent again; the observer and the controller
            # answer a repeated sample index with their previous output, unchanged.
            self.counts['retransmits'] += 1
            self._pub_meas.publish(self._msg)
            self._last_sent = now

    def _finish(self, status: int, reason: str) -> None:
        self._running = False
        self._held_v = 0.0
        if self._rt_timer is not None:
            self.destroy_timer(self._rt_timer)
            self._rt_timer = None
        if status == EpisodeStatus.FAILED:
            self._diag.set(DiagnosticStatus.ERROR, reason)
            self.get_logger().error(reason)
        else:
            self._diag.set(DiagnosticStatus.OK, 'episode completed')
        self._status(status, reason)
        self._diag.publish()

    def _status(self, status: int, reason: str) -> None:
        msg = EpisodeStatus(status=status, samples=self.sim.sample + 1, reason=reason)
        set_stamp(msg.header, self._diag.stamp_ns)
        self._pub_status.publish(msg)


def main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_plant_sim plant_sim``."""
    sys.exit(run_nodes([PlantNode], args))
