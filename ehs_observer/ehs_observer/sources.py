"""Build the state source of a mode; the observer node and the twin both use this."""
from __future__ import annotations

from ehs_common.parameters import ParameterError, PlantParameters
from ehs_observer.eso import EsoSettings, EsoStates
from ehs_observer.kalman import KalmanSettings, KalmanStates
from ehs_observer.measured import MeasuredStates, StateSource

MODES = ('measured', 'kalman', 'eso')
# The paper's two modes: what ./ehs reproduce tunes and compares (./ehs study: all three).
PAPER_MODES = MODES[:2]


def make_source(mode: str, params: PlantParameters, period_s: float, cutoff_hz: float = 0.0,
                kalman: KalmanSettings | None = None,
                eso: EsoSettings | None = None) -> StateSource:
    """The estimator for ``mode``; raises :class:`ParameterError` if it cannot be designed."""
    if mode == 'measured':
        return MeasuredStates(params, period_s, cutoff_hz)
    if mode == 'kalman':
        return KalmanStates(params, period_s, kalman or KalmanSettings())
    if mode == 'eso':
        return EsoStates(params, period_s, eso or EsoSettings())
    raise ParameterError(f'mode must be one of {", ".join(MODES)}, got {mode!r}')
