"""ROS node bridging the graph to a real rig's I/O through a :class:`~.rig_driver.RigDriver`.

Same topics, services and parameters as ``plant_sim`` in ``realtime`` mode (it has no ground
truth). The shipped driver speaks the UDP protocol of :mod:`.rig_protocol`. The device sets
the pace: each fresh, authentic measurement becomes one ``ehs/measurement`` sample of the
episode; the valve command that answers it goes back at once. Stale data never reaches the
controller: lost, late, duplicated, out-of-order, forged, replayed, unauthenticated and foreign
packets are dropped and counted on ``diagnostics``, and a command that comes after a newer
sample went out is not sent. The supervisor's watchdogs run in the receiver thread: a silent
device, or a graph that stops answering, closes the valve within
``safety.*_timeout_periods``. Between episodes the bridge sends 0 V every ``heartbeat_s`` so
the device's own watchdog, which holds the valve if this process dies, stays quiet.

``ros2 run ehs_rig rig_bridge --ros-args -p key_file:=KEY`` (and ``sim_device`` for a
simulated rig behind the same protocol).
"""
from __future__ import annotations

import math
import sys
import threading
from typing import Any

from ehs_interfaces.msg import EpisodeStatus, ValveCommand

from ehs_common import topics
from ehs_common.parameters import ParameterError
from ehs_common.ros_shell import RecordParameters, run_nodes, unmatched_links
from ehs_rig import rig_protocol as rp
from ehs_rig.options import BridgeOptions
from ehs_rig.rig_driver import RigDriver, RigSample, UdpDriver
from ehs_rig.rig_node import RigNode


class BridgeNode(RigNode):
    """The rig's I/O behind the same topic contract as the simulator."""

    def __init__(self, driver: RigDriver | None = None, **kwargs: Any) -> None:
        """``driver``: the rig's I/O; by default a :class:`UdpDriver` from the parameters."""
        super().__init__(topics.BRIDGE_NODE, **kwargs)
        self._opts = RecordParameters(self, BridgeOptions())
        o = self._opts.value
        self._period_s = self._sim_params.value.period_s
        self.device = f'{o.device_host}:{o.device_port}'
        if driver is None:
            try:
                driver = UdpDriver(rp.load_key(o.key_file), (o.bind_host, o.bind_port),
                                   (o.device_host, o.device_port),
                                   max_age_s=o.max_age_periods * self._period_s)
            except (rp.ProtocolError, OSError) as exc:
                raise ParameterError(f'{self.get_name()}: {exc}') from None
        self.driver = driver
        self._last_heard = -math.inf
        self._awaiting_reset = False
        self._reset_sent = (-math.inf, -math.inf)  # (first, latest) sending of the RESET [s]
        self._pending: tuple[int, int] | None = None  # (sample, device's sample counter)
        # The device's counter at this episode's sample 0: the supervisor's force rate is
        # taken on the device's clock, not on the samples forwarded (None: none yet).
        self._device_origin: int | None = None
        self._answered = -1
        self.counts.update({'commands_rejected': 0, 'device_watchdog_reports': 0,
                            'reset_retries': 0})
        self.create_timer(o.heartbeat_s, self._heartbeat)
        self._stop = threading.Event()
        # pause_io: the receiver leaves the socket to another reader (a compiled loop).
        self._io_pause = threading.Event()
        self._io_parked = threading.Event()
        self._thread = threading.Thread(target=self._receive_loop, name='rig-io', daemon=True)
        self._thread.start()

    def destroy_node(self) -> None:
        """Stop the receiver, hold 0 V one last time, release the I/O."""
        self._stop.set()
        self._thread.join(1.0)
        self.driver.command(0.0, 0, safe_hold=True)
        self.driver.close()
        super().destroy_node()

    # -- RigNode ----------------------------------------------------------------------------
    def _extra_diagnostics(self) -> dict:
        quiet = self._now() - self._last_heard
        return {**self.driver.counters(), 'device': self.device,
                'device_quiet_s': f'{quiet:.3f}'}

    def _start_refusal(self) -> str | None:
        if self._awaiting_reset and \
                self._now() - self._reset_sent[0] > self._opts.value.reset_timeout_s:
            return (f'the device at {self.device} never acknowledged the RESET '
                    f'({1 + self.counts["reset_retries"]} sent over '
                    f'{self._opts.value.reset_timeout_s:g} s; link: {self.driver.counters()})')
        return None

    def _extra_links(self, expect_recorder: bool) -> str | None:
        quiet = self._now() - self._last_heard
        if quiet > self._opts.value.device_silent_s:
            return (f'waiting for the device at {self.device}: no fresh authentic measurement '
                    f'for {quiet:.3g} s (link: {self.driver.counters()})')
        rec = int(expect_recorder)
        return unmatched_links({self._pub_meas: int(self.fused is None) + rec,
                                self._pub_clock: rec}, {self._sub_cmd: 1})

    def _reset_rig(self, initial_force_n: float) -> str | None:
        # A simulated device rests at the force; a real one may run a homing routine. Either
        # way samples are forwarded only from its acknowledgement (RESET_DONE) on.
        self._awaiting_reset = True
        self._pending, self._answered = None, -1
        self._reset_sent = (self._now(), self._now())
        self.driver.reset(initial_force_n)
        return None

    def _begin(self) -> None:
        self._pending, self._answered = None, -1  # this episode's samples count from 0
        self._device_origin = None
        self.supervisor.arm(self._now())

    def _valve_zero(self) -> None:
        self.driver.command(0.0, 0, safe_hold=self.supervisor.fault is not None)

    # -- the device -------------------------------------------------------------------------
    def _heartbeat(self) -> None:
        with self._lock:
            if not self._running:
                self._valve_zero()
            # A RESET or its acknowledgement lost on the way: ask again, until the deadline.
            first, latest = self._reset_sent
            now, o = self._now(), self._opts.value
            if self._awaiting_reset and now - latest >= o.reset_retry_s and \
                    now - first <= o.reset_timeout_s:
                self.driver.retry_reset()
                self._reset_sent = (first, now)
                self.counts['reset_retries'] += 1

    def pause_io(self, timeout_s: float = 1.0) -> bool:
        """Have the receiver thread leave the socket alone until :meth:`resume_io`; True
        once it does (it finishes the receive it is in, at most a period)."""
        self._io_parked.clear()
        self._io_pause.set()
        return self._io_parked.wait(timeout_s)

    def resume_io(self) -> None:
        """The receiver thread reads the socket again."""
        self._io_pause.clear()

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            if self._io_pause.is_set():
                self._io_parked.set()
                self._stop.wait(self._period_s)
                continue
            try:
                sample = self.driver.receive(self._period_s)
            except OSError:
                return  # closed
            now = self._now()
            with self._lock:
                if sample is not None:
                    self._on_measurement(sample, now)
                if self._running and self.supervisor.watchdog(now) is not None:
                    self._fault_detected()

    def _on_measurement(self, s: RigSample, now: float) -> None:
        if self._awaiting_reset:  # a late acknowledgement counts: it is the device's word
            if not s.reset_done:
                return
            self._awaiting_reset = False
        if not s.fresh:
            return  # stale: never forwarded, and not a sign of life for the watchdog
        self._last_heard = now
        if s.device_watchdog and self._running:
            self.counts['device_watchdog_reports'] += 1
        if not self._running:
            return
        k = self._episode_samples
        if self._device_origin is None:
            self._device_origin = s.device_sample - k
        # On the device's numbering: readings dropped as late leave their gap, so a force
        # that moved over 80 ms of a stalled PC is not read as moving over 5 periods.
        if not self.supervisor.measurement(s.device_sample - self._device_origin, s.force_n,
                                           s.p1_pa, s.p2_pa, now):
            self._fault_detected()
            return
        self._flush_deferred()  # the previous sample's clock, if its command never came
        self._pending = (k, s.device_sample)
        self.latency.sent(k, now)
        self.deadline.sent(k, now - s.age_s)  # from the device's reading, its delivery too
        self._publish_measurement(k, self.get_clock().now().nanoseconds, s.force_n, s.p1_pa,
                                  s.p2_pa, s.valve_v, s.device_sample, defer=True)
        if self.fused is not None:
            self._fused_answer([now - s.age_s, now])
        if self._episode_samples >= self._samples:
            self._finish(EpisodeStatus.COMPLETED, '')

    def _on_command(self, msg: ValveCommand) -> None:
        now = self._now()
        with self._lock:
            v = self.supervisor.command(msg.voltage_v, now)
            if not self.supervisor.ok:
                self.counts['commands_rejected'] += 1
                self._fault_detected()
                return
            pending = self._pending
            if self._running and msg.sample <= self._answered:
                self._answered_again(msg)  # a repeat, or a publisher the loop does not know
                return
            if self._running:
                self.latency.answered(msg.sample, now)
                self.deadline.answered(msg.sample, now)
            if not self._running or pending is None or msg.sample != pending[0]:
                # Late (a newer sample is out): never sent, the valve would get a command
                # computed from stale data.
                self.counts['commands_unexpected'] += 1
                return
            self._answered = msg.sample
            self._last_command = (msg.sample, msg.voltage_v)
            self.driver.command(v, pending[1])
            self.counts['commands_applied'] += 1
            if self.fused is None:  # (fused: after the in-process nodes' topics)
                self._flush_deferred()
            if msg.safe_hold:
                self._safe_hold(msg)


    def _apply_fused(self, cmd: ValveCommand) -> None:
        self._on_command(cmd)


def main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_rig rig_bridge --ros-args -p key_file:=KEY``."""
    sys.exit(run_nodes([BridgeNode], args))
