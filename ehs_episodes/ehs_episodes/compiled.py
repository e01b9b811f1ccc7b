"""The compiled deployment: a realtime episode's every sample in the compiled loop, off the GIL.

The process holds the fused deployment's three nodes (the simulator, the observer, the
controller: the same names, parameters, services, topics and QoS). What differs is who runs
a realtime episode's samples. At the start the rig node hands the episode, built from its own
records and the observer's and the controller's as they hold them then, to a
:class:`~ehs_episodes.rt_loop.RealtimeLoop`: its thread sleeps to each deadline and runs the
batched twin's sample (the supervisor's checks, the observer, the law, the valve, the plant)
without ever taking the GIL, so that nothing else this process does (the executor, the
publisher, a parameter service, the garbage collector) can make a period late. The loop's
numbers are the twin's (:func:`~ehs_episodes.twin.run_twin`) to the last bit, late periods or
not: the simulated plant advances one period a sample whatever the wall clock did, and only the
measurement watchdog (a wake-up later than ``safety.measurement_timeout_periods``) ends an
episode because of the machine.

A publisher thread at normal priority takes the loop's rows from its ring every
:data:`PUBLISH_PERIOD_S` and publishes each sample's measurement, clock, ground truth, state,
command and reference from the nodes' own publishers, stamped with the sample's deadline on the
ROS clock; it feeds the rig's latency figures (wake-up to valve write, deadline to valve write)
from the loop's own timestamps. A full ring counts drops, never waits (``ring_drops`` in the
diagnostics).

While an episode runs, the controller's gains, ``voltage_limit_v`` and reference and the
observer's mode go to the loop as one set, taken at a sample boundary (the rows say which set
each sample used; a new reference is evaluated at the episode's time, as the controller's is;
a new mode switches as the observer node switches it); every other change (designs, physics,
limits) is refused with the reason: the loop's episode was built from it. A
continuous episode (``duration_s`` 0) runs until it is stopped: its tables (noise, reference,
stamps) are rings that the publisher thread tops up as it empties the sample ring. A start
without a reset is refused (the loop starts from the rest the reset made). Lockstep episodes
run as in the fused deployment. The bridge (:class:`CompiledBridgeNode`, ``bridge_compiled``)
runs each episode the same way, its loop thread receiving and answering the device itself
(:mod:`~ehs_episodes.rt_bridge`); its numbers are then the device's readings answered by the
twin's code, not the twin's plant.

The loop thread alone runs at ``EHS_RT_PRIORITY`` (SCHED_FIFO; the rest of the process at
normal priority), pinned to ``EHS_RT_CPU`` if set, with ``mlockall`` when it is realtime.
"""
from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
import threading
import time
from typing import Any

import numpy as np
from ehs_interfaces.msg import EpisodeStatus, State, ValveCommand
from ehs_interfaces.msg import Reference as ReferenceMsg
from ehs_interfaces.srv import StartEpisode
from rclpy.node import Node

from ehs_common.outcomes import EpisodeEnd, FaultKind
from ehs_common.ros_shell import RecordParameters, run_nodes, set_stamp, set_time
from ehs_controller.backstepping import Gains
from ehs_controller.command_step import state_usable
from ehs_controller.controller_node import ControllerNode
from ehs_controller.options import ControllerOptions
from ehs_controller.reference import ReferenceSignal
from ehs_episodes.composed import _Fused
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.rt_bridge import BridgeLoop, LinkWord, warm_up_bridge_loop
from ehs_episodes.rt_loop import RING, LoopParameters, LoopScheduling, RealtimeLoop, Word
from ehs_episodes.twin_batch import BatchEpisode, End
from ehs_observer.eso import EsoStates
from ehs_observer.kalman import KalmanStates
from ehs_observer.observer_node import ObserverNode
from ehs_observer.options import ObserverOptions
from ehs_observer.sources import make_source
from ehs_observer.state_step import StateOutcome
from ehs_plant_sim.plant_node import PlantNode
from ehs_plant_sim.rig_effects import RigEffects
from ehs_rig.bridge_node import BridgeNode
from ehs_rig.rig_driver import UdpDriver
from ehs_rig.rig_node import CONTINUOUS, RigNode
from ehs_rig.safety import BRIDGE_STAGES, SIM_STAGES

PUBLISH_PERIOD_S = 0.005  # how often the publisher thread empties the ring [s]
PUBLISHER_NICE = 10  # the publisher thread's nice value (as the recorder's process)
RING_ROWS = 8192  # the ring's rows: 8 s of samples at 1 kHz before a stalled publisher drops
_COL = RING  # the ring's columns by name


class _CompiledRig(RigNode):
    """What the compiled deployment's rig nodes share (see the module): the simulator's
    (:class:`CompiledPlantNode`) and the bridge's (:class:`CompiledBridgeNode`)."""

    def __init__(self, scheduling: LoopScheduling | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.scheduling = scheduling or LoopScheduling(lock_memory=False)
        self._loop: RealtimeLoop | None = None
        self._observer: ObserverNode | None = None
        self._controller: ControllerNode | None = None
        self._initial_force_n = 0.0
        self._loop_words: dict[str, Any] = {}
        self._drops = 0
        self._publisher: threading.Thread | None = None
        for r in self._guarded():
            r.guard = self._refuse_mid_episode

    # -- what the simulator and the bridge do differently --------------------------------
    def _guarded(self) -> tuple[RecordParameters, ...]:
        """The records an episode in the loop is built from (refused mid-episode)."""
        raise NotImplementedError

    @property
    def _compiled(self) -> bool:
        """This episode runs in the compiled loop."""
        raise NotImplementedError

    def _not_startable(self) -> str | None:
        """Why the compiled loop cannot start now (None: it can)."""
        return None

    def _make_loop(self) -> RealtimeLoop:
        """The loop of the episode starting now."""
        raise NotImplementedError

    def _reclaim(self, loop: RealtimeLoop) -> None:
        """After the loop ended: what it took for the episode back to Python's side."""

    def _effects_record(self) -> RigEffects:
        """The plant's effects the episode's records hold."""
        return GraphRecords().effects

    def _warm_up_loop(self, episode: BatchEpisode) -> None:
        """Load the loop's compiled code (a short episode that touches nothing)."""
        raise NotImplementedError

    def _row_published(self, row: np.ndarray, k: int, t_ns: int) -> None:
        """After a row's messages: what the rig adds (the simulator's ground truth)."""

    def _silence(self, loop: RealtimeLoop) -> str:
        """The watchdog's reason when the loop ended on it (the fault's words: the rig adds
        that the valve is held)."""
        return _note(loop).removeprefix('safety: ').removesuffix(': valve held at 0 V')

    def attach(self, observer: ObserverNode, controller: ControllerNode) -> None:
        """The process's observer and controller: their records make each episode; lockstep
        episodes call their steps (the fused deployment's loop)."""
        self._observer, self._controller = observer, controller
        observer.loop_lock = controller.loop_lock = self.loop_lock
        self.fuse(_Fused(observer, controller),
                  BRIDGE_STAGES if isinstance(self, BridgeNode) else SIM_STAGES)
        observer.guard(self._refuse_mid_episode)
        controller.guard(self._refuse_mid_episode)
        controller.on_loop_change = observer.on_loop_change = self._send_parameters
        self._warm_up()

    # -- start and end ------------------------------------------------------------------
    def _on_start(self, req: StartEpisode.Request,
                  res: StartEpisode.Response) -> StartEpisode.Response:
        if self._publisher is not None:  # the last episode's rows all out before a new one's
            self._publisher.join(2.0)
        if self._compiled and not self._running:
            why = None
            period = self._sim_params.value.period_s
            if math.isfinite(req.duration_s) and 0 < req.duration_s < 0.5 * period:
                why = f'duration {req.duration_s:g} s is shorter than one period'
            else:
                why = self._not_startable()
            if why:
                res.success, res.message = False, why
                return res
        return super()._on_start(req, res)

    def _reset_rig(self, initial_force_n: float) -> str | None:
        self._initial_force_n = initial_force_n
        return super()._reset_rig(initial_force_n)

    def _begin(self) -> None:
        if not self._compiled:
            super()._begin()
            return
        loop = self._make_loop()
        # The estimators start at the rest the reset asked for (the twin starts at the
        # reference's first force).
        loop.inputs.initial[0] = self._initial_force_n
        self._loop, self._drops = loop, 0
        self.supervisor.arm(self._now())
        loop.start(self.scheduling)  # (returns once its thread is in compiled code)
        for warning in loop.warnings:
            self.get_logger().warning(warning)
        # The ROS clock is the system clock; the loop's stamps are CLOCK_MONOTONIC.
        offset_ns = time.time_ns() - time.monotonic_ns()
        loop.go()
        self._publisher = threading.Thread(target=self._publish_rows, args=(loop, offset_ns),
                                           daemon=True, name='rt-publisher')
        self._publisher.start()

    def _finish(self, status: int, reason: str, end: EpisodeEnd = EpisodeEnd.COMPLETED) -> None:
        loop = self._loop
        if loop is not None and not loop.done:  # stopped from outside: 0 V at the next sample
            loop.stop()
            loop.join(1.0)
        if loop is not None and loop.done:
            self._reclaim(loop)
            self._episode_samples = int(loop.ctl[Word.COUNT])  # (the status says how many)
        super()._finish(status, reason, end)

    def destroy_node(self) -> None:
        """Stop the loop first (the valve at 0 V)."""
        loop = self._loop
        if loop is not None and not loop.done:
            loop.stop()
            loop.join(1.0)
        if loop is not None and loop.done:
            self._reclaim(loop)
        super().destroy_node()

    def _episode_spec(self) -> EpisodeSpec:
        """The episode the nodes' parameters describe now."""
        assert self._observer is not None and self._controller is not None
        _, gains, ctl = self._controller.records()
        _, _, obs, _ = self._observer.records()
        sim = self._sim_params.value
        # (a continuous episode's spec holds any valid duration: the loop runs until it is
        # stopped, its tables RealtimeLoop's own length)
        samples = 2 if self._continuous else self._samples
        return EpisodeSpec(gains=gains, reference=ctl.reference,
                           duration_s=(samples - 1) * sim.period_s, period_s=sim.period_s,
                           noise=sim.noise, seed=sim.seed, mode=obs.mode,
                           derivative_cutoff_hz=obs.derivative_cutoff_hz,
                           compensate_disturbance=ctl.compensate_disturbance)

    def _records(self) -> GraphRecords:
        """What each of the three nodes holds now."""
        assert self._observer is not None and self._controller is not None
        obs_plant, kalman, obs, eso = self._observer.records()
        ctl_plant, _, ctl = self._controller.records()
        return GraphRecords(plant=self._params.value, simulation=self._sim_params.value,
                            effects=self._effects_record(), safety=self._limits.value,
                            observer_plant=obs_plant, kalman=kalman, eso=eso, observer=obs,
                            controller_plant=ctl_plant, controller=ctl)

    def _warm_up(self) -> None:
        """Run a two-sample episode on an injected clock: the loop's compiled code is loaded
        now, not at the first episode's start."""
        spec = EpisodeSpec(duration_s=self._sim_params.value.period_s,
                           period_s=self._sim_params.value.period_s, noise=False)
        self._warm_up_loop(BatchEpisode(spec, self._records()))

    @property
    def _continuous(self) -> bool:
        """The episode starting or running has no end of its own."""
        return self._samples == CONTINUOUS

    # -- runtime changes ----------------------------------------------------------------
    def _refuse_mid_episode(self, candidate: Any, current: Any) -> str | None:
        """Why a change cannot be taken now: the compiled loop runs an episode built from it."""
        loop = self._loop
        if loop is None or loop.done or not self._compiled:
            return None
        if isinstance(candidate, Gains):
            return None
        if isinstance(candidate, ControllerOptions) and dataclasses.replace(
                candidate, voltage_limit_v=current.voltage_limit_v,
                reference=current.reference) == current:
            return None
        if isinstance(candidate, ObserverOptions) and dataclasses.replace(
                candidate, mode=current.mode) == current:
            return None
        return ('the compiled loop runs an episode built from this setting: change it between '
                'episodes (mid-episode only the gains, voltage_limit_v, reference and mode '
                'change)')

    def _send_parameters(self) -> None:
        """The controller's gains, limit or reference or the observer's mode changed: to the
        loop as one set, if it runs."""
        loop = self._loop
        if loop is None or loop.done or self._controller is None or self._observer is None:
            return
        _, gains, ctl = self._controller.records()
        try:
            loop.set_parameters(LoopParameters(gains, ctl.voltage_limit_v,
                                               self._limits.value.command_limit_v,
                                               ReferenceSignal.parse(ctl.reference),
                                               self._observer.records()[2].mode))
        except TimeoutError as exc:  # (the loop ended meanwhile, or is stuck: say so)
            self.get_logger().error(str(exc))

    # -- the publisher thread -----------------------------------------------------------
    def _publish_rows(self, loop: RealtimeLoop, offset_ns: int) -> None:
        """Publish the loop's samples as they come, then end the episode as the loop did."""
        # Below the loop thread when both are under normal scheduling: the kernel then
        # preempts this thread, not the loop's, at the loop's wake-up (a Linux thread's nice
        # value is its own).
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), PUBLISHER_NICE)
        sources = self._state_sources(loop)
        while True:
            done = loop.done
            rows = loop.take()
            if len(rows):
                self._publish(loop, rows, offset_ns, sources)
            if done:
                break
            loop.fill()  # (a continuous episode's tables: what the loop has read is free)
            time.sleep(PUBLISH_PERIOD_S)
        with self._lock:
            self._drops = int(loop.ctl[Word.DROPS])
            self._loop_words = {
                'loop_misses': int(loop.ctl[Word.MISSES]),
                'loop_max_late_ms': f'{loop.ctl[Word.LATE_NS] * 1e-6:.4g}',
                'ring_drops': self._drops, 'loop_warnings': '; '.join(loop.warnings)}
            if isinstance(loop, BridgeLoop):
                self._loop_words.update(loop.link_words())
            self._reclaim(loop)
            self._episode_samples = int(loop.ctl[Word.COUNT])
            if self._loop is loop and self._running:
                self._ended(loop)

    def _state_sources(self, loop: RealtimeLoop) -> dict[int, tuple[bool, tuple[float, ...]]]:
        """(estimated, variance) of the states each of the loop's observers makes, by its
        kind (the rows' ``observer``): the sources the observer node builds from its records
        (those the episode was built from)."""
        assert self._observer is not None
        plant, kalman, obs, eso = self._observer.records()
        out: dict[int, tuple[bool, tuple[float, ...]]] = {}
        for kind, mode in loop.observer_modes.items():
            source = make_source(mode, plant, obs.period_s, obs.derivative_cutoff_hz, kalman,
                                 eso)
            out[kind] = ((True, source.variance) if isinstance(source, (KalmanStates, EsoStates))
                         else (False, (0.0, 0.0, 0.0)))
        return out

    def _publish(self, loop: RealtimeLoop, rows: np.ndarray, offset_ns: int,
                 sources: dict[int, tuple[bool, tuple[float, ...]]]) -> None:
        """Each row's messages, as the fused nodes publish them, and its latency figures
        (``sources``: :meth:`_state_sources`)."""
        assert self._observer is not None and self._controller is not None
        pub_state = self._observer.state_publisher
        pub_cmd, pub_ref = self._controller.loop_publishers
        m, clock = self._msg, self._clock_msg
        st, cmd, ref = State(), ValveCommand(), ReferenceMsg()
        t_ns = 0
        for r in rows:
            k = int(r[_COL['sample']])
            t_ns = int(r[_COL['deadline_ns']]) + offset_ns
            set_stamp(m.header, t_ns)
            m.sample, m.rig_sample = k, int(r[_COL['rig_sample']])
            m.force_n, m.p1_pa, m.p2_pa = (float(r[_COL[c]]) for c in ('force_n', 'p1_pa',
                                                                        'p2_pa'))
            m.valve_applied_v = float(r[_COL['applied_v']])
            self._pub_meas.publish(m)
            set_time(clock.clock, t_ns)
            self._pub_clock.publish(clock)
            self._row_published(r, k, t_ns)
            estimated, variance = sources[int(r[_COL['observer']])]
            valid = bool(r[_COL['valid']])
            rejected = int(r[_COL['outcome']]) == StateOutcome.REJECTED
            st.header, st.sample, st.valid = m.header, k, valid
            st.x1_force_n, st.x2_force_rate_n_per_s, st.x3_net_force_n = (
                float(r[_COL[c]]) for c in ('x1_n', 'x2_n_per_s', 'x3_n'))
            st.estimated = estimated and not rejected
            st.innovation_n = float(r[_COL['innovation_n']])
            st.disturbance_n_per_s = float(r[_COL['disturbance_n_per_s']])
            st.variance = list(variance) if st.estimated else [0.0, 0.0, 0.0]
            pub_state.publish(st)
            cmd.header, cmd.sample = m.header, k
            cmd.voltage_v, cmd.u_v = float(r[_COL['voltage_v']]), float(r[_COL['u_v']])
            cmd.saturated = bool(r[_COL['saturated']])
            cmd.safe_hold = not state_usable(valid, st.x1_force_n, st.x2_force_rate_n_per_s,
                                             st.x3_net_force_n)
            pub_cmd.publish(cmd)
            ref.header, ref.sample = m.header, k
            ref.force_n = float(r[_COL['reference_n']])
            (ref.force_rate_n_per_s, ref.force_accel_n_per_s2,
             ref.force_jerk_n_per_s3) = (float(r[_COL[c]]) for c in (
                'reference_rate_n_per_s', 'reference_accel_n_per_s2', 'reference_jerk_n_per_s3'))
            pub_ref.publish(ref)
            wake, valve = r[_COL['wake_ns']] * 1e-9, r[_COL['valve_ns']] * 1e-9
            self.latency.sent(k, wake)
            self.latency.answered(k, valve)
            self.deadline.sent(k, r[_COL['deadline_ns']] * 1e-9)
            self.deadline.answered(k, valve)
            self.counts['samples_published'] += 1
            self.counts['commands_applied'] += 1
        self._diag.stamp_ns = t_ns

    def _ended(self, loop: RealtimeLoop) -> None:
        """The loop ended the episode itself: the rig ends it the same way (a safety end
        latches the supervisor's fault, as the other deployments' rig does)."""
        end = loop.end
        drops = f'; {self._drops} samples not published (the ring was full)' if self._drops \
            else ''
        if end is End.COMPLETED:
            self._finish(EpisodeStatus.COMPLETED, drops.lstrip('; '))
            return
        if end in (End.SAFETY_MEASUREMENT, End.SAFETY_COMMAND, End.WATCHDOG):
            fault = loop.fault()
            if fault is not None:
                self.supervisor.trip(fault.kind, fault.reason, self._now())
            else:
                self.supervisor.counts['watchdog_trips'] += 1
                self.supervisor.trip(FaultKind.MEASUREMENT_WATCHDOG, self._silence(loop),
                                     self._now())
            self._fault_detected()
            return
        data = loop.result() if not self._drops else None
        note = data.notes[0] if data is not None and data.notes else _note(loop)
        self._finish(EpisodeStatus.FAILED, note + drops, data.end if data is not None else
                     {End.SAFE_HOLD: EpisodeEnd.SAFE_HOLD, End.STROKE: EpisodeEnd.STROKE}.get(
                         end, EpisodeEnd.ABORTED))

    def _diag_values(self) -> dict:
        values = super()._diag_values()
        if self._compiled:
            # (the fused loop's stage times: the compiled loop has no stages to time)
            values = {k: v for k, v in values.items()
                      if not k.startswith(('stage_', 'late_by_')) and k != 'late_periods'}
            values['deployment'] = 'compiled'
            values.update(self._loop_words)
        return values


class CompiledPlantNode(_CompiledRig, PlantNode):
    """The simulator whose realtime episodes run in the compiled loop (see the module)."""

    def _guarded(self) -> tuple[RecordParameters, ...]:
        return (self._params, self._sim_params, self._limits, self._opts, self._profile,
                self._effects)

    @property
    def _compiled(self) -> bool:
        return self._realtime and self._observer is not None

    def _not_startable(self) -> str | None:
        return None if self._fresh else 'the compiled loop starts from rest: reset the rig first'

    def _make_loop(self) -> RealtimeLoop:
        self._fresh = False
        self._episode_id += 1
        loop = RealtimeLoop(BatchEpisode(self._episode_spec(), self._records()), RING_ROWS,
                            continuous=self._continuous)
        loop.inputs.x0[0] = self.sim.x  # the rest the reset made
        return loop

    def _effects_record(self) -> RigEffects:
        return self._effects.value

    def _warm_up_loop(self, episode: BatchEpisode) -> None:
        loop = RealtimeLoop(episode, 4, wake_ns=np.arange(episode.spec.samples, dtype=np.int64))
        loop.start()
        loop.go()
        loop.join()

    def _row_published(self, r: np.ndarray, k: int, t_ns: int) -> None:
        if self._opts.value.publish_ground_truth:
            g = self._truth
            set_stamp(g.header, t_ns)
            g.sample = k
            (g.xp_m, g.vp_m_per_s, g.p1_pa, g.p2_pa, g.valve_voltage_v) = (
                float(r[_COL[c]]) for c in ('xp_m', 'vp_m_per_s', 'true_p1_pa', 'true_p2_pa',
                                            'true_valve_v'))
            g.x1_force_n, g.x2_force_rate_n_per_s, g.x3_net_force_n = (
                float(r[_COL[c]]) for c in ('true_force_n', 'true_x2_n_per_s', 'true_x3_n'))
            self._pub_truth.publish(g)
        self._held_v, self._held_sample = float(r[_COL['applied_v']]), k


class CompiledBridgeNode(_CompiledRig, BridgeNode):
    """The bridge whose episodes run in the compiled loop (:mod:`~ehs_episodes.rt_bridge`):
    for an episode the loop thread takes the device's socket over, receives, answers and
    sends; the node's receiver and heartbeat leave the socket alone until it gives it back."""

    def _guarded(self) -> tuple[RecordParameters, ...]:
        return (self._params, self._sim_params, self._limits, self._opts)

    @property
    def _compiled(self) -> bool:
        return self._observer is not None

    def _not_startable(self) -> str | None:
        if not isinstance(self.driver, UdpDriver):
            return ('the compiled loop speaks the UDP protocol itself: this bridge has another '
                    'driver (use deployment fused)')
        return None

    def _on_start(self, req: StartEpisode.Request,
                  res: StartEpisode.Response) -> StartEpisode.Response:
        # The receiver thread leaves the socket before the loop takes it (outside the lock:
        # the receiver takes it to hand on what it read).
        if not self._compiled or self._running:
            return super()._on_start(req, res)
        if not self.pause_io():
            self.resume_io()
            res.success, res.message = False, ('the bridge\'s receiver thread did not leave '
                                               'the socket to the compiled loop within 1 s')
            return res
        res = super()._on_start(req, res)
        if not res.success:
            self.resume_io()
        return res

    def _make_loop(self) -> RealtimeLoop:
        assert isinstance(self.driver, UdpDriver)
        return BridgeLoop(BatchEpisode(self._episode_spec(), self._records()), self.driver,
                          RING_ROWS, continuous=self._continuous)

    def _reclaim(self, loop: RealtimeLoop) -> None:
        if isinstance(loop, BridgeLoop) and not loop.given_back:
            loop.give_back()
            if loop.link.words[LinkWord.EXPECT_RESET] == 0:
                self._awaiting_reset = False
            # The loop's last fresh arrival (CLOCK_MONOTONIC) on the node's clock: the
            # watchdog's quiet time goes on from it, not from now.
            arrival = int(loop.link.words[LinkWord.ARRIVAL_NS])
            if arrival > 0:
                self._last_heard = self._now() - max(0, time.monotonic_ns() - arrival) * 1e-9
            self.resume_io()

    def _heartbeat(self) -> None:
        loop = self._loop
        if loop is not None and isinstance(loop, BridgeLoop) and not loop.given_back:
            return  # the loop owns the link (it sends the commands, and the last 0 V)
        super()._heartbeat()

    def _warm_up_loop(self, episode: BatchEpisode) -> None:
        warm_up_bridge_loop(episode)

    def _silence(self, loop: RealtimeLoop) -> str:
        return (f'no fresh measurement from the device at {self.device} for more than '
                f'{loop.watchdog_ns * 1e-6:.1f} ms before sample {int(loop.ctl[Word.COUNT])}')


def _note(loop: RealtimeLoop) -> str:
    """The loop's end in words (finish's note), from the rows it published."""
    try:
        data = loop.result()
    except RuntimeError as exc:  # rows dropped: the end's code alone
        return f'the compiled loop ended ({loop.end.name}); {exc}'
    return data.notes[0] if data.notes else f'the compiled loop ended ({loop.end.name})'


def loop_scheduling() -> LoopScheduling:
    """The loop thread's scheduling from the environment the launcher sets, taken out of it:
    ``EHS_RT_PRIORITY`` (SCHED_FIFO for the loop thread alone, with mlockall) and
    ``EHS_RT_CPU`` (its CPU); the process's other threads stay at normal priority."""
    try:
        priority = int(os.environ.pop('EHS_RT_PRIORITY', '0'))
        cpu = int(os.environ.pop('EHS_RT_CPU', '-1'))
    except ValueError as exc:
        raise SystemExit(f'error: EHS_RT_PRIORITY/EHS_RT_CPU must be integers: {exc}') from None
    return LoopScheduling(rt_priority=priority, cpu=cpu, lock_memory=priority > 0)


def _attach(nodes: list[Node]) -> None:
    rig, observer, controller = nodes
    assert isinstance(rig, _CompiledRig) and isinstance(observer, ObserverNode) \
        and isinstance(controller, ControllerNode)
    rig.attach(observer, controller)


def bridge_compiled_main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_episodes bridge_compiled`` (the bridge, compiled loop)."""
    scheduling = loop_scheduling()
    sys.exit(run_nodes([lambda: CompiledBridgeNode(scheduling=scheduling),
                        lambda: ObserverNode(fused=True), lambda: ControllerNode(fused=True)],
                       args, wire=_attach))


def sim_compiled_main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_episodes sim_compiled`` (simulator, compiled loop)."""
    scheduling = loop_scheduling()
    sys.exit(run_nodes([lambda: CompiledPlantNode(scheduling=scheduling),
                        lambda: ObserverNode(fused=True), lambda: ControllerNode(fused=True)],
                       args, wire=_attach))
