"""The observer's per-sample step: which valve voltage the Kalman observer gets for sample k
under each ``command_input``, checked against the same observer fed that sequence directly."""
from __future__ import annotations

import numpy as np
import pytest

from ehs_common.parameters import PlantParameters
from ehs_observer.kalman import KalmanStates
from ehs_observer.sources import make_source
from ehs_observer.state_step import ObserverStep, StateOutcome

PERIOD_S = 1e-3
N = 60


def _readings() -> tuple[np.ndarray, np.ndarray]:
    """Forces [N] and the voltages a valve held [V] (a step, then a ramp)."""
    rng = np.random.default_rng(5)
    held = np.concatenate([np.zeros(5), np.full(25, 1.5), np.linspace(1.5, -2.0, N - 30)])
    force = 200.0 + np.cumsum(held) * 4.0 + rng.normal(0.0, 10.0, N)
    return force, held


def _direct(force: np.ndarray, inputs: np.ndarray) -> list[tuple[float, float, float]]:
    """The observer fed sample k's force with ``inputs[k]`` (0 V for sample 0)."""
    k = make_source('kalman', PlantParameters(), PERIOD_S)
    assert isinstance(k, KalmanStates)
    k.reset(force[0])
    out = []
    for j in range(N):
        e = k.update(float(force[j]), 0.0, 0.0, float(inputs[j]) if j else 0.0)
        out.append(tuple(e[:3]))
    return out


def _step(command_input: str) -> ObserverStep:
    step = ObserverStep(make_source('kalman', PlantParameters(), PERIOD_S), command_input)
    step.reset(_readings()[0][0])
    return step


def test_matched_waits_for_the_command_that_answered_the_sample_before() -> None:
    force, held = _readings()  # held[k]: the command that answered sample k-1
    step, states = _step('matched'), []
    for j in range(N):
        if j:  # the measurement overtakes its command: held until it is here
            assert step.measurement(j, force[j], 0.0, 0.0, tag=j) == []
            states += step.command(j - 1, float(held[j]))
        else:
            states += step.measurement(j, force[j], 0.0, 0.0, tag=j)
    assert [s.tag for s in states] == list(range(N))
    assert [tuple(s.estimate[:3]) for s in states] == _direct(force, held)
    assert all(s.outcome is StateOutcome.OK for s in states)


def test_applied_takes_what_the_valve_held_whatever_commands_were_heard() -> None:
    """The commands heard arrive late (two samples) and one is lost: ``latest`` feeds the
    observer voltages the valve never held, ``applied`` the valve's own."""
    force, held = _readings()
    runs: dict[str, list] = {}
    for command_input in ('applied', 'latest'):
        step, states = _step(command_input), []
        for j in range(N):
            if j >= 3 and j != 20:
                step.command(j - 3, float(held[j - 2]))  # answering k-3, as held at k-2
            states += step.measurement(j, force[j], 0.0, 0.0, applied_v=float(held[j]))
        runs[command_input] = [tuple(s.estimate[:3]) for s in states]
    assert runs['applied'] == _direct(force, held)
    assert runs['latest'] != runs['applied']


@pytest.mark.parametrize('bad', [float('nan'), float('inf'), 2e6])
def test_applied_takes_a_voltage_that_is_no_valve_command_as_0_v(bad: float) -> None:
    force, _held = _readings()
    a, b = _step('applied'), _step('applied')
    a.measurement(0, force[0], 0.0, 0.0)
    b.measurement(0, force[0], 0.0, 0.0)
    (sa,) = a.measurement(1, force[1], 0.0, 0.0, applied_v=bad)
    (sb,) = b.measurement(1, force[1], 0.0, 0.0, applied_v=0.0)
    assert sa.estimate == sb.estimate and sa.outcome is StateOutcome.OK


@pytest.mark.parametrize('numbering', ['sample', 'rig_sample'])
def test_samples_whose_readings_never_came_are_predicted_over(numbering: str) -> None:
    """Readings 20 to 24 lost: the realtime step moves the observer over them, so the next
    reading meets an estimate of its own sample; without that the estimate falls five periods
    behind the rig. A simulator's topic shows the gap in ``sample``; a bridge numbers what
    it forwards and the gap is in the rig's own ``rig_sample``."""
    force, held = _readings()
    full = _direct(force, held)
    step = _step('applied')
    states = []
    forwarded = 0
    for j in range(N):
        if 20 <= j < 25:
            continue
        k, rig = (j, -1) if numbering == 'sample' else (forwarded, 1000 + j)
        forwarded += 1
        states += step.measurement(k, force[j], 0.0, 0.0, tag=j, applied_v=float(held[j]),
                                   rig_sample=rig)
    assert step.counts['lost_predicted'] == 5
    after = next(s for s in states if s.tag == 25).estimate
    behind = make_source('kalman', PlantParameters(), PERIOD_S)  # the same readings, no bridge
    behind.reset(force[0])
    for j in range(26):
        if not 20 <= j < 25:
            e = behind.update(float(force[j]), 0.0, 0.0, float(held[j]) if j else 0.0)
    gap = abs(after[1] - full[25][1])
    assert gap < 0.5 * abs(e[1] - full[25][1]), (after, e, full[25])


@pytest.mark.parametrize('command_input', ['matched', 'applied'])
def test_the_measured_force_rate_spans_the_readings_that_never_came(command_input: str) -> None:
    """Measured mode, a 3 kN/s ramp, readings 20 to 39 lost (the rig's numbering shows the
    gap): x2 after the gap is the ramp's rate, not the 20 periods' rise read as one period's
    (what made a bridge episode's law answer a stalled PC with a kick)."""
    step = ObserverStep(make_source('measured', PlantParameters(), PERIOD_S, 50.0),
                        command_input)
    step.reset(100.0)
    force = 100.0 + 3000.0 * PERIOD_S * np.arange(N)
    rates = {}
    for k, j in enumerate(j for j in range(N) if not 20 <= j < 40):
        (s,) = step.measurement(k, float(force[j]), 0.0, 0.0, rig_sample=500 + j)
        rates[j] = s.estimate[1]
    assert step.counts['lost_predicted'] == 20
    assert max(rates[j] for j in range(40, N)) < 3000.0 * 1.05, rates
