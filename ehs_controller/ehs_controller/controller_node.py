"""ROS node of the backstepping force controller and its reference generator.

Gains ``k1``, ``k2``, ``k3`` are parameters, settable at runtime (use
``set_parameters_atomically`` to change all three as one: refused as a whole, applied from the
next sample). Each state goes through :class:`~.command_step.ControllerStep` (the twin's
step too): the reference at the sample's stamp relative to sample 0 of the episode, published
on ``ehs/reference`` with the sample it belongs to, and the law or the safe hold.

Fused (``fused=True``, the ``fused`` deployment): the rig's loop thread calls :meth:`control`
for each state in-process and :meth:`pending` (what to publish) once the valve has the
command; the node
subscribes to no loop topic, and gains and reference still change through its parameters.
"""
from __future__ import annotations

import contextlib
import math
import sys
import threading
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from ehs_interfaces.msg import Reference as ReferenceMsg
from ehs_interfaces.msg import State, ValveCommand
from ehs_interfaces.srv import Reset
from rclpy.node import Node
from rclpy.publisher import Publisher

from ehs_common import topics
from ehs_common.model import ReducedModel
from ehs_common.parameters import PlantParameters
from ehs_common.ros_shell import (
    LOOP_QOS,
    Diagnostics,
    RecordParameters,
    extra_publishers,
    run_nodes,
    stamp_ns,
    unmatched_links,
)
from ehs_controller.backstepping import BacksteppingController, Gains
from ehs_controller.command_step import ControllerStep
from ehs_controller.options import ControllerOptions
from ehs_controller.reference import ReferenceSignal


class ControllerNode(Node):
    """Subscribes to states, publishes valve commands and the reference."""

    def __init__(self, fused: bool = False, **kwargs: Any) -> None:
        super().__init__(topics.CONTROLLER_NODE, **kwargs)
        self.fused = fused
        # Called after the gains or the options changed (a compiled loop takes them then).
        self.on_loop_change: Callable[[], None] | None = None
        # The fused loop's thread runs the law: a new reference waits for its sample.
        self.loop_lock: contextlib.AbstractContextManager[Any] = threading.RLock()
        self._plant = RecordParameters(self, PlantParameters())
        self._gains = RecordParameters(self, Gains(), on_change=self._set_gains)
        self._opts = RecordParameters(self, ControllerOptions(), on_change=self._set_reference)
        self.step = ControllerStep(
            BacksteppingController(ReducedModel.from_parameters(self._plant.value),
                                   self._gains.value, self._opts.value.voltage_limit_v),
            ReferenceSignal.parse(self._opts.value.reference),
            self._opts.value.compensate_disturbance)
        # Load the law's compiled step now, not at a loop's first sample.
        ControllerStep(self.step.law, self.step.reference).step(0, 0, 0.0, 0.0, 0.0, True)
        self._pub_cmd = self.create_publisher(ValveCommand, topics.VALVE_COMMAND, LOOP_QOS)
        self._pub_ref = self.create_publisher(ReferenceMsg, topics.REFERENCE, LOOP_QOS)
        self._subs: dict[Any, int] = {}
        if not fused:
            self._sub = self.create_subscription(State, topics.STATE, self._on_state, LOOP_QOS)
            self._subs = {self._sub: 1}
        self._pending = False
        self.create_service(Reset, topics.CONTROLLER_RESET, self._on_reset)
        self._cmd = ValveCommand()
        self._ref = ReferenceMsg()
        self._last_sample = -1
        self.counts = {'repeated': 0, 'gain_changes': 0}
        self._diag = Diagnostics(self, self._diag_values)

    def records(self) -> tuple[PlantParameters, Gains, ControllerOptions]:
        """What the node holds now: its plant model, its gains, its options."""
        return self._plant.value, self._gains.value, self._opts.value

    @property
    def loop_publishers(self) -> tuple[Publisher, Publisher]:
        """Its publishers of valve commands and of the reference (a compiled loop publishes
        its samples' here)."""
        return self._pub_cmd, self._pub_ref

    def guard(self, why: Callable[[Any, Any], str | None]) -> None:
        """Let ``why(candidate, current)`` refuse a runtime change of any of its records."""
        for r in (self._plant, self._gains, self._opts):
            r.guard = why

    def _diag_values(self) -> dict:
        g = self.step.law.gains
        return {**self.step.counts, **self.counts, 'k1': g.k1, 'k2': g.k2, 'k3': g.k3,
                'reference': self.step.reference.spec,
                'compensate_disturbance': self.step.compensate}

    def _set_gains(self, gains: Gains) -> None:
        self.step.law.set_gains(gains)
        self.counts['gain_changes'] += 1
        if self.on_loop_change is not None:
            self.on_loop_change()

    def _set_reference(self, opts: ControllerOptions) -> None:
        with self.loop_lock:
            self.step.reference = ReferenceSignal.parse(opts.reference)
            self.step.compensate = opts.compensate_disturbance
        if self.on_loop_change is not None:
            self.on_loop_change()

    def _on_reset(self, req: Reset.Request, res: Reset.Response) -> Reset.Response:
        if not math.isfinite(req.initial_force_n):
            res.success, res.message = False, 'initial force must be finite (no change made)'
            return res
        if dup := extra_publishers(self, self._subs):
            res.success, res.message = False, dup
            return res
        rec = int(req.expect_recorder)
        # (fused: the rig gets each command in-process; the topic is for the recorder)
        waiting = unmatched_links({self._pub_cmd: int(not self.fused) + rec,
                                   self._pub_ref: rec}, self._subs)
        if waiting:
            res.success, res.not_ready, res.message = False, True, waiting
            return res
        with self.loop_lock:
            self.step.reset()
            self._last_sample = -1
        res.success, res.message = True, 'controller reset'
        return res

    def control(self, s: State) -> ValveCommand:
        """Fused: the command for state ``s`` (published from :meth:`pending`, with the
        reference, off the loop's critical path)."""
        self._compute(s)
        self._pending = True
        return self._cmd

    def pending(self) -> list[tuple[Any, Any]]:
        """Fused: (publisher, message) of the last command and reference, if not handed out."""
        if not self._pending:
            return []
        self._pending = False
        return [(self._pub_cmd, self._cmd), (self._pub_ref, self._ref)]

    def _on_state(self, s: State) -> None:
        if s.sample == self._last_sample:
            self.counts['repeated'] += 1
            self._pub_cmd.publish(self._cmd)
            return
        self._compute(s)
        self._pub_cmd.publish(self._cmd)  # first: the plant is waiting for it
        self._pub_ref.publish(self._ref)

    def _compute(self, s: State) -> None:
        """Fill the command and the reference messages for state ``s``."""
        cmd, ref = self._cmd, self._ref
        self._last_sample = s.sample
        t_ns = stamp_ns(s.header)
        out = self.step.step(s.sample, t_ns, s.x1_force_n, s.x2_force_rate_n_per_s,
                             s.x3_net_force_n, s.valid, s.disturbance_n_per_s)
        ref.header = cmd.header = s.header
        ref.sample = cmd.sample = s.sample
        (ref.force_n, ref.force_rate_n_per_s, ref.force_accel_n_per_s2,
         ref.force_jerk_n_per_s3) = out.reference
        cmd.voltage_v, cmd.u_v, cmd.saturated = out.output
        cmd.safe_hold = out.safe_hold
        if out.safe_hold:
            self._diag.set(DiagnosticStatus.WARN, f'sample {s.sample}: bad state, holding 0 V')
        self._diag.stamp_ns = t_ns


def main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_controller controller``."""
    sys.exit(run_nodes([ControllerNode], args))
