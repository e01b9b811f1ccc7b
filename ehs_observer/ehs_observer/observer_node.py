"""ROS node turning measurements into the controller's state vector.

Mode ``measured``: x1 from the load cell, x2 from :mod:`.differentiator`, x3 from the
pressures. Bad samples (non-finite, absurd) are not passed on: the node publishes a State
with ``valid = false`` for that sample, so the lockstep loop goes on and the controller holds
0 V. A repeated sample index (a retransmission) gets the previous answer, unchanged.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticStatus
from ehs_interfaces.msg import Measurement, State
from ehs_interfaces.srv import Reset
from ehs_plant_sim import topics
from ehs_plant_sim.parameters import PlantParameters, positive, setting
from ehs_plant_sim.ros_common import (LOOP_QOS, Diagnostics, RecordParameters, run_nodes,
                                      unmatched_links)
from rclpy.node import Node

from .measured import MeasuredStates, StateSource, reading_problem

MODES = ('measured',)


@dataclass(frozen=True)
class ObserverOptions:
    """Observer settings (the Kalman mode adds its own)."""

    mode: str = setting('measured', 'measured (sensors + differentiator)', read_only=False)
    period_s: float = positive(1e-3, 'sample period [s] (must match the plant)', 1.0)
    derivative_cutoff_hz: float = setting(
        0.0, 'low-pass corner on the force derivative [Hz], 0 = off', 0.0, 1e6, read_only=False)

    def cross_checks(self) -> list[str]:
        """Mode known and cutoff below Nyquist."""
        out = []
        if self.mode not in MODES:
            out.append(f'mode must be one of {", ".join(MODES)}, got {self.mode!r}')
        if self.derivative_cutoff_hz >= 0.5 / self.period_s:
            out.append(f'derivative_cutoff_hz must be below Nyquist ({0.5 / self.period_s:g} Hz)')
        return out


class ObserverNode(Node):
    """Subscribes to measurements, publishes states."""

    def __init__(self, **kwargs) -> None:
        super().__init__(topics.OBSERVER_NODE, **kwargs)
        self._plant = RecordParameters(self, PlantParameters())
        self._opts = RecordParameters(self, ObserverOptions(), on_change=self._rebuild)
        self.source: StateSource = self._make_source()
        self._pub = self.create_publisher(State, topics.STATE, LOOP_QOS)
        self._sub = self.create_subscription(Measurement, topics.MEASUREMENT,
                                             self._on_measurement, LOOP_QOS)
        self.create_service(Reset, topics.OBSERVER_RESET, self._on_reset)
        self._out = State()
        self._last_sample = -1
        self._initial_force_n = 0.0
        self.counts = {'samples': 0, 'rejected': 0, 'repeated': 0}
        self._diag = Diagnostics(self, lambda: {**self.counts, 'mode': self._opts.value.mode})

    def _make_source(self) -> StateSource:
        o = self._opts.value
        return MeasuredStates(self._plant.value, o.period_s, o.derivative_cutoff_hz)

    def _rebuild(self, _opts: ObserverOptions) -> None:
        self.source = self._make_source()
        self.source.reset(self._initial_force_n)

    def _on_reset(self, req: Reset.Request, res: Reset.Response) -> Reset.Response:
        if not math.isfinite(req.initial_force_n):
            res.success, res.message = False, 'initial force must be finite (no change made)'
            return res
        waiting = unmatched_links({self._pub: 1 + int(req.expect_recorder)}, {self._sub: 1})
        if waiting:
            res.success, res.not_ready, res.message = False, True, waiting
            return res
        self._initial_force_n = req.initial_force_n
        self.source.reset(req.initial_force_n)
        self._last_sample = -1
        res.success, res.message = True, f'{self._opts.value.mode} reset at {req.initial_force_n:g} N'
        return res

    def _on_measurement(self, m: Measurement) -> None:
        out = self._out
        if m.sample == self._last_sample:
            self.counts['repeated'] += 1
            self._pub.publish(out)
            return
        self._last_sample = m.sample
        out.header = m.header
        out.sample = m.sample
        problem = reading_problem(m.force_n, m.p1_pa, m.p2_pa)
        if problem is not None:
            self.counts['rejected'] += 1
            self._diag.set(DiagnosticStatus.WARN, f'sample {m.sample}: {problem}')
            out.x1_force_n = out.x2_force_rate_n_per_s = out.x3_net_force_n = 0.0
            out.valid = False
        else:
            est = self.source.update(m.force_n, m.p1_pa, m.p2_pa, 0.0)
            out.x1_force_n, out.x2_force_rate_n_per_s, out.x3_net_force_n = est[:3]
            out.estimated, out.innovation_n, out.variance = est.estimated, est.innovation_n, \
                list(est.variance)
            out.valid = True
        self.counts['samples'] += 1
        self._diag.stamp_ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        self._pub.publish(out)


def main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_observer observer``."""
    sys.exit(run_nodes([ObserverNode], args))
