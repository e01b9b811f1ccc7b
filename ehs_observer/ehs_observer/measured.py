"""State estimation from sensors ("measured" mode of the paper).

x1 is the load-cell force, x2 its derivative (:mod:`.differentiator`), x3 = P1*A1 - P2*A2
from the two pressure transducers. The Kalman mode (:mod:`.kalman`) implements the same
:class:`StateSource` interface.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Protocol

from numba import njit

from ehs_common.parameters import PlantParameters
from ehs_observer.differentiator import FilteredDerivative

# Readings beyond these are treated as sensor faults, not as states [N], [Pa].
ABSURD_FORCE_N = 1.0e7
ABSURD_PRESSURE_PA = 1.0e10


class StateEstimate(NamedTuple):
    """One sample of the state vector handed to the controller."""

    x1_force_n: float
    x2_force_rate_n_per_s: float
    x3_net_force_n: float
    estimated: bool
    innovation_n: float = 0.0
    variance: tuple[float, float, float] = (0.0, 0.0, 0.0)
    disturbance_n_per_s: float = 0.0  # the lumped error of x3' (mode eso; 0 otherwise)


@njit(cache=True, inline='always')
def reading_usable(force_n: float, p1_pa: float, p2_pa: float) -> bool:
    """The readings [N, Pa] are finite and not absurd (a NaN fails these comparisons)."""
    return (abs(force_n) <= ABSURD_FORCE_N and abs(p1_pa) <= ABSURD_PRESSURE_PA
            and abs(p2_pa) <= ABSURD_PRESSURE_PA)


@njit(cache=True, inline='always')
def net_force(p1_pa: float, p2_pa: float, area_head_m2: float, area_rod_m2: float) -> float:
    """x3 = P1*A1 - P2*A2 [N] from the two chamber pressures."""
    return p1_pa * area_head_m2 - p2_pa * area_rod_m2


def reading_problem(force_n: float, p1_pa: float, p2_pa: float) -> str | None:
    """Why a sensor sample is unusable (non-finite or absurd), or None."""
    if reading_usable(force_n, p1_pa, p2_pa):
        return None  # the usual case, at once
    for name, v, lim in (('force', force_n, ABSURD_FORCE_N), ('p1', p1_pa, ABSURD_PRESSURE_PA),
                         ('p2', p2_pa, ABSURD_PRESSURE_PA)):
        if not math.isfinite(v):
            return f'{name} is not finite ({v})'
        if abs(v) > lim:
            return f'{name} is absurd ({v:g}, limit {lim:g})'
    return None


class StateSource(Protocol):
    """What the observer's per-sample step (:mod:`.state_step`) needs from an estimator.

    ``uses_command``: the estimate of sample k needs the valve command held since k-1 (the
    step then matches commands to measurements). ``diverged``: the estimate can no longer be
    trusted; it stays so until :meth:`reset`.
    """

    uses_command: bool
    diverged: bool

    def reset(self, initial_force_n: float) -> None: ...

    def update(self, force_n: float, p1_pa: float, p2_pa: float,
               voltage_v: float) -> StateEstimate: ...

    def predict(self, voltage_v: float) -> None:
        """One sample whose reading never came, the valve at ``voltage_v`` [V]."""


class MeasuredStates:
    """x1 and x3 from sensors, x2 from a filtered derivative of x1."""

    uses_command = False
    diverged = False  # sensors do not diverge

    def __init__(self, params: PlantParameters, period_s: float, cutoff_hz: float = 0.0) -> None:
        self._a1 = params.area_head_m2
        self._a2 = params.area_rod_m2
        self.derivative = FilteredDerivative(period_s, cutoff_hz)
        self._lost = 0  # readings lost since the last update

    def reset(self, initial_force_n: float) -> None:
        """Forget the history; the rig rests at ``initial_force_n``."""
        self.derivative.reset(initial_force_n)
        self._lost = 0

    def update(self, force_n: float, p1_pa: float, p2_pa: float,
               voltage_v: float = 0.0) -> StateEstimate:
        """States for one sensor sample (the valve command is not needed in this mode)."""
        lost, self._lost = self._lost, 0
        return StateEstimate(force_n, self.derivative.update(force_n, lost),
                             net_force(p1_pa, p2_pa, self._a1, self._a2), False)

    def predict(self, voltage_v: float) -> None:
        """One reading lost: x1 and x3 are read, but the derivative of the next reading
        spans the lost period too, so it is counted (taken as 1 period, a gap of 40 lost
        readings would read the force's rate 40 times too fast)."""
        self._lost += 1
