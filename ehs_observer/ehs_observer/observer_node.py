"""ROS node turning measurements into the controller's state vector.

Modes (parameter ``mode``, switchable at runtime; the controller does not care which):

- ``measured``: x1 from the load cell, x2 from :mod:`.differentiator`, x3 from the pressures.
- ``kalman``: only the force and the valve command are used; x2, x3 are estimated by the
  Kalman observer of :mod:`.kalman`.
- ``eso``: the same, with the reduced model's lumped error of x3' as a fourth state
  (:mod:`.eso`, its design the ``eso.*`` parameters), published as ``disturbance_n_per_s``
  for the controller to cancel.

For the two that use the valve command: with ``command_input: matched`` (lockstep, replay) the
  command of sample k-1 is used for sample k: a measurement that overtakes its command is held
  until it arrives. With ``applied`` (a realtime rig) the voltage the rig reports its valve
  held (``Measurement.valve_applied_v``) is used, with ``latest`` the latest command received:
  nothing waits, so the loop's stages run as a pipeline.

Every sample goes through :class:`~.state_step.ObserverStep` (the twin's step too).
Bad samples (non-finite, absurd) are not passed on: the node publishes a State with
``valid = false`` for that sample, so the lockstep loop goes on and the controller holds 0 V.
The same happens while the Kalman observer has diverged (innovation beyond
``divergence_sigma`` for ``divergence_samples`` in a row), reported as an ERROR on
``diagnostics`` until the next reset. A repeated sample index gets the previous answer.

Fused (``fused=True``, the ``fused`` deployment): the rig's loop thread calls :meth:`observe`
and :meth:`heard` for each sample in-process, and :meth:`pending` (what to publish) once the
valve has its command; the node subscribes to no loop topic, and keeps its parameters, services and
diagnostics. Its input is the rig's report (``applied``) there too: a bridge's device applies a
command from the tick after it arrived, so the latest heard was a period late for the valve in
135 of 500 periods of an idle 500 Hz bridge episode.
"""
from __future__ import annotations

import contextlib
import math
import sys
import threading
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from ehs_interfaces.msg import Measurement, State, ValveCommand
from ehs_interfaces.srv import Reset
from rclpy.node import Node
from rclpy.publisher import Publisher

from ehs_common import topics
from ehs_common.parameters import ParameterError, PlantParameters
from ehs_common.ros_shell import (
    LOOP_QOS,
    Diagnostics,
    RecordParameters,
    extra_publishers,
    run_nodes,
    stamp_ns,
    unmatched_links,
)
from ehs_observer.eso import EsoSettings, EsoStates
from ehs_observer.kalman import KalmanSettings, KalmanStates
from ehs_observer.measured import StateSource
from ehs_observer.options import ObserverOptions
from ehs_observer.sources import MODES, make_source
from ehs_observer.state_step import ObservedState, ObserverStep, StateOutcome


class ObserverNode(Node):
    """Subscribes to measurements and valve commands, publishes states."""

    def __init__(self, fused: bool = False, **kwargs: Any) -> None:
        super().__init__(topics.OBSERVER_NODE, **kwargs)
        self.fused = fused
        # Called after a design or the options changed (a compiled loop takes the mode then).
        self.on_loop_change: Callable[[], None] | None = None
        # The fused loop's thread steps the estimator: a rebuild waits for its sample.
        self.loop_lock: contextlib.AbstractContextManager[Any] = threading.RLock()
        self._plant = RecordParameters(self, PlantParameters())
        self._kalman = RecordParameters(self, KalmanSettings(), on_change=self._rebuild,
                                        check=lambda k: self._design_problem(kalman=k))
        self._eso = RecordParameters(self, EsoSettings(), prefix='eso.',
                                     on_change=self._rebuild,
                                     check=lambda e: self._design_problem(eso=e))
        self._opts = RecordParameters(self, ObserverOptions(), on_change=self._rebuild,
                                      check=lambda o: self._design_problem(opts=o))
        self.step = ObserverStep(self._make_source(), self._command_input())
        self._warm_up()
        self._pub = self.create_publisher(State, topics.STATE, LOOP_QOS)
        self._subs: dict[Any, int] = {}
        if not fused:
            self._sub = self.create_subscription(Measurement, topics.MEASUREMENT,
                                                 self._on_measurement, LOOP_QOS)
            self._sub_cmd = self.create_subscription(ValveCommand, topics.VALVE_COMMAND,
                                                     self._on_command, LOOP_QOS)
            self._subs = {self._sub: 1, self._sub_cmd: 1}
        self._pending = False
        self.create_service(Reset, topics.OBSERVER_RESET, self._on_reset)
        self._out = State()
        self._initial_force_n = 0.0
        self.counts = {'repeated': 0}
        self._diag = Diagnostics(self, lambda: {**self.step.counts, **self.counts,
                                                'mode': self._opts.value.mode})

    @property
    def source(self) -> StateSource:
        """The estimator of the current mode."""
        return self.step.source

    # -- configuration -----------------------------------------------------------------------
    def _design_problem(self, opts: ObserverOptions | None = None,
                        kalman: KalmanSettings | None = None,
                        eso: EsoSettings | None = None) -> str | None:
        # During start-up the other records may not be declared yet: use their defaults.
        o = opts or (self._opts.value if hasattr(self, '_opts') else ObserverOptions())
        k = kalman or (self._kalman.value if hasattr(self, '_kalman') else KalmanSettings())
        e = eso or (self._eso.value if hasattr(self, '_eso') else EsoSettings())
        # A design changed while its mode is off is checked anyway.
        mode = 'kalman' if kalman is not None else 'eso' if eso is not None else o.mode
        try:
            make_source(mode, self._plant.value, o.period_s, o.derivative_cutoff_hz, k, e)
        except ParameterError as exc:
            return f'refused, keeping the last good design: {exc}'
        return None

    def _warm_up(self) -> None:
        """Load every mode's compiled steps now: a loop's first sample (or a switch of mode
        mid-run) would otherwise stall for the hundreds of ms this takes."""
        o = self._opts.value
        for mode in MODES:
            try:
                source = make_source(mode, self._plant.value, o.period_s, o.derivative_cutoff_hz,
                                     self._kalman.value, self._eso.value)
            except ParameterError:
                continue  # (this design is refused; the node says so where it matters)
            step = ObserverStep(source, 'latest')
            step.measurement(0, 0.0, 0.0, 0.0)
            step.command(0, 0.0)
            step.measurement(1, 0.0, 0.0, 0.0)

    def _command_input(self) -> str:
        # Fused, nothing waits either; the latest command heard is not always what the valve
        # held (a bridge's device applies one from the tick after it arrived: a stall of this
        # process makes it late), the rig's report is.
        option = self._opts.value.command_input
        return 'applied' if self.fused and option == 'matched' else option

    def records(self) -> tuple[PlantParameters, KalmanSettings, ObserverOptions, EsoSettings]:
        """What the node holds now: its plant model, its Kalman settings, its options, its
        extended-state observer's settings."""
        return self._plant.value, self._kalman.value, self._opts.value, self._eso.value

    @property
    def state_publisher(self) -> Publisher:
        """Its publisher of states (a compiled loop publishes its samples' states here)."""
        return self._pub

    def guard(self, why: Callable[[Any, Any], str | None]) -> None:
        """Let ``why(candidate, current)`` refuse a runtime change of any of its records."""
        for r in (self._plant, self._kalman, self._eso, self._opts):
            r.guard = why

    def _make_source(self) -> StateSource:
        o = self._opts.value
        return make_source(o.mode, self._plant.value, o.period_s, o.derivative_cutoff_hz,
                           self._kalman.value, self._eso.value)

    def _rebuild(self, _record: object) -> None:
        with self.loop_lock:
            self._rebuild_source()
        if self.on_loop_change is not None:
            self.on_loop_change()

    def _rebuild_source(self) -> None:
        last = self._out
        source = self._make_source()
        source.reset(self._initial_force_n)
        if isinstance(source, (KalmanStates, EsoStates)) and self.step.last_sample >= 0 \
                and last.valid:
            # Switched on mid-episode: carry on from the states the controller last got.
            source.start_from(last.x1_force_n, last.x2_force_rate_n_per_s, last.x3_net_force_n)
        self.step.source = source
        self.step.command_input = self._command_input()
        self.get_logger().info(f'state source: {self._opts.value.mode}')

    # -- services ---------------------------------------------------------------------------
    def _on_reset(self, req: Reset.Request, res: Reset.Response) -> Reset.Response:
        if not math.isfinite(req.initial_force_n):
            res.success, res.message = False, 'initial force must be finite (no change made)'
            return res
        if dup := extra_publishers(self, self._subs):
            res.success, res.message = False, dup
            return res
        # (fused: the loop is in-process, the state goes to the recorder only)
        waiting = unmatched_links({self._pub: int(not self.fused) + int(req.expect_recorder)},
                                  self._subs)
        if waiting:
            res.success, res.not_ready, res.message = False, True, waiting
            return res
        self._initial_force_n = req.initial_force_n
        with self.loop_lock:
            self.step.reset(req.initial_force_n)
        self._diag.set(DiagnosticStatus.OK, 'ok')
        res.success = True
        res.message = f'{self._opts.value.mode} reset at {req.initial_force_n:g} N'
        return res

    # -- the loop ---------------------------------------------------------------------------
    def _on_command(self, c: ValveCommand) -> None:
        self._publish(self.step.command(c.sample, c.voltage_v))

    def _on_measurement(self, m: Measurement) -> None:
        if m.sample == self.step.last_sample:
            self.counts['repeated'] += 1
            self._pub.publish(self._out)
            return
        self._publish(self.step.measurement(m.sample, m.force_n, m.p1_pa, m.p2_pa, m,
                                            m.valve_applied_v, m.rig_sample))

    def observe(self, m: Measurement) -> State:
        """Fused: the state of the rig's measurement ``m`` (published from :meth:`pending`,
        off the loop's critical path)."""
        (state,) = self.step.measurement(m.sample, m.force_n, m.p1_pa, m.p2_pa, m,
                                         m.valve_applied_v, m.rig_sample)
        self._fill(state)
        self._pending = True
        return self._out

    def heard(self, sample: int, voltage_v: float) -> None:
        """Fused: the command that answered ``sample`` (the Kalman observer's input)."""
        self.step.command(sample, voltage_v)

    def pending(self) -> list[tuple[Any, State]]:
        """Fused: (publisher, message) of the last state, if not handed out yet."""
        if not self._pending:
            return []
        self._pending = False
        return [(self._pub, self._out)]

    def _publish(self, states: list[ObservedState]) -> None:
        """Publish the states of the samples the step completed, in sample order."""
        for s in states:
            self._fill(s)
            self._pub.publish(self._out)

    def _fill(self, s: ObservedState) -> None:
        """The State message of ``s`` (and the diagnostics it calls for)."""
        out = self._out
        m: Measurement = s.tag
        out.header = m.header
        out.sample = s.sample
        est = s.estimate
        out.x1_force_n, out.x2_force_rate_n_per_s, out.x3_net_force_n = est[:3]
        out.estimated, out.innovation_n = est.estimated, est.innovation_n
        out.variance = list(est.variance)
        out.disturbance_n_per_s = est.disturbance_n_per_s
        out.valid = s.valid
        if s.outcome is StateOutcome.REJECTED:
            self._diag.set(DiagnosticStatus.WARN, f'sample {s.sample}: {s.problem}')
        elif s.outcome is StateOutcome.DIVERGED and self._diag.level != DiagnosticStatus.ERROR:
            self._diag.set(DiagnosticStatus.ERROR, f'Kalman observer diverged at sample '
                           f'{s.sample} (innovation {est.innovation_n:.1f} N): holding '
                           '0 V until reset')
            self.get_logger().error(self._diag.message)
            self._diag.publish()
        self._diag.stamp_ns = stamp_ns(m.header)


def main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_observer observer``."""
    sys.exit(run_nodes([ObserverNode], args))
