"""The observer's per-sample step: a measurement and the valve commands in, the state out.

One implementation for the observer node and the twin: the reading check, the matching of a
measurement to the command held since the sample before it, and the divergence flag. No rclpy.

``command_input`` says which command an estimator that uses it gets for sample k:
``matched`` (lockstep, replay): the command that answered sample k-1, holding the measurement
until that command is here; ``latest``: the latest command received, so nothing waits;
``applied`` (a realtime rig): the voltage the rig reports its valve held over the period that
ended at sample k (``Measurement.valve_applied_v``), so nothing waits and a command that came
late, or a stall of this process, cannot give the estimator an input the valve never had.
"""
from __future__ import annotations

import math
from enum import IntEnum
from typing import Any, NamedTuple

from numba import njit

from ehs_observer.measured import StateEstimate, StateSource, reading_problem

COMMAND_INPUTS = ('matched', 'latest', 'applied')
ZERO_ESTIMATE = StateEstimate(0.0, 0.0, 0.0, False)
# A command beyond this is no valve command: as the plant does, the valve gets 0 V [V].
ABSURD_COMMAND_V = 1.0e6


@njit(cache=True, inline='always')
def heard_command(voltage_v: float) -> float:
    """The command as an estimator takes it [V]: 0 V for one that is no valve command."""
    return voltage_v if abs(voltage_v) < ABSURD_COMMAND_V else 0.0  # NaN, inf fail too


class StateOutcome(IntEnum):
    """Whether the controller may use a sample's state."""

    OK = 0
    REJECTED = 1   # the reading is unusable (non-finite or absurd): no estimate
    DIVERGED = 2   # the estimator has diverged: its estimate is not to be used


class ObservedState(NamedTuple):
    """The state of one sample; ``tag`` is what the caller passed with the measurement."""

    sample: int
    estimate: StateEstimate
    outcome: StateOutcome
    problem: str  # why the reading was rejected ('' otherwise)
    tag: Any

    @property
    def valid(self) -> bool:
        """The controller may act on this state."""
        return self.outcome is StateOutcome.OK


class ObserverStep:
    """Measurements and commands in arrival order in, states in sample order out."""

    KEEP_COMMANDS = 2000  # valve commands remembered for measurements that overtook them
    MAX_PREDICTED = 10_000  # lost samples bridged by prediction at most (10 s at 1 kHz)

    def __init__(self, source: StateSource, command_input: str = 'matched') -> None:
        if command_input not in COMMAND_INPUTS:
            raise ValueError(f'command_input must be one of {COMMAND_INPUTS}, got '
                             f'{command_input!r}')
        self.source = source
        self.command_input = command_input
        self.last_sample = -1
        self._commands: dict[int, float] = {}   # recent valve commands by sample [V]
        self._latest_v = 0.0                      # the last valve command received [V]
        self._rig_last = -1                       # the rig's number of the last reading
        self._waiting: dict[int, tuple[float, float, float, Any]] = {}
        self.counts = {'samples': 0, 'rejected': 0, 'held_for_command': 0,
                       'diverged_samples': 0, 'lost_predicted': 0}

    def reset(self, initial_force_n: float) -> None:
        """A new episode: the rig rests at ``initial_force_n`` [N]; no command is known."""
        self.source.reset(initial_force_n)
        self.last_sample = -1
        self._commands.clear()
        self._waiting.clear()
        self._latest_v = 0.0
        self._rig_last = -1

    def command(self, sample: int, voltage_v: float) -> list[ObservedState]:
        """The valve command that answered ``sample``; returns the states it completes."""
        v = float(heard_command(voltage_v))
        self._commands[sample] = self._latest_v = v
        if len(self._commands) > self.KEEP_COMMANDS:
            del self._commands[min(self._commands)]
        return self._drain()

    def measurement(self, sample: int, force_n: float, p1_pa: float, p2_pa: float,
                    tag: Any = None, applied_v: float = math.nan,
                    rig_sample: int = -1) -> list[ObservedState]:
        """One sample's readings [N, Pa], the voltage the rig reports its valve held since
        the sample before [V] and the rig's own sample number (-1: none; a bridge numbers
        the samples it forwards, the rig those it made); returns the states now known (none
        while held)."""
        rig_last, self._rig_last = self._rig_last, rig_sample
        # Readings lost since the last one (0 in lockstep and in the twins).
        lost = (-1 if self.last_sample < 0 else
                (rig_sample - rig_last if rig_sample >= 0 and rig_last >= 0
                 else sample - self.last_sample) - 1)
        if not self.source.uses_command:
            self._predict_lost(lost, 0.0)  # a derivative spans the lost periods too
            return [self._estimate(sample, force_n, p1_pa, p2_pa, 0.0, tag)]
        if sample == 0:
            return [self._estimate(sample, force_n, p1_pa, p2_pa, 0.0, tag)]
        if self.command_input in ('applied', 'latest'):
            v = heard_command(applied_v) if self.command_input == 'applied' else self._latest_v
            self._predict_lost(lost, v)
            return [self._estimate(sample, force_n, p1_pa, p2_pa, v, tag)]
        # The command held since sample k-1 is needed: hold the measurement until it is here
        # (lockstep never has more than one waiting; a replay may have several).
        self._waiting[sample] = (force_n, p1_pa, p2_pa, tag)
        self.counts['held_for_command'] += int(sample - 1 not in self._commands)
        return self._drain()

    def _predict_lost(self, lost: int, voltage_v: float) -> None:
        """Realtime: move the estimator over the ``lost`` samples whose readings never came
        (one the bridge dropped as late, one a newer overwrote on a topic), the valve held at
        this sample's voltage (the best guess: the rig held it). Without this the model falls
        a period behind the rig for each, and under load the misses pile up into a
        divergence. (Matched is for lockstep and replay, where none is lost. A measured
        source only counts them: its derivative spans the gap.)"""
        lost = min(lost, self.MAX_PREDICTED)
        for _ in range(lost):
            self.source.predict(voltage_v)
        self.counts['lost_predicted'] += max(lost, 0)

    def _drain(self) -> list[ObservedState]:
        """Estimate held measurements in sample order while their commands are known."""
        out = []
        while self._waiting:
            k = min(self._waiting)
            if k - 1 not in self._commands:
                break
            force_n, p1_pa, p2_pa, tag = self._waiting.pop(k)
            out.append(self._estimate(k, force_n, p1_pa, p2_pa, self._commands[k - 1], tag))
        return out

    def _estimate(self, sample: int, force_n: float, p1_pa: float, p2_pa: float,
                  voltage_v: float, tag: Any) -> ObservedState:
        self.last_sample = sample
        self.counts['samples'] += 1
        problem = reading_problem(force_n, p1_pa, p2_pa)
        if problem is not None:
            self.counts['rejected'] += 1
            return ObservedState(sample, ZERO_ESTIMATE, StateOutcome.REJECTED, problem, tag)
        est = self.source.update(force_n, p1_pa, p2_pa, voltage_v)
        if self.source.diverged:
            self.counts['diverged_samples'] += 1
            return ObservedState(sample, est, StateOutcome.DIVERGED, '', tag)
        return ObservedState(sample, est, StateOutcome.OK, '', tag)
