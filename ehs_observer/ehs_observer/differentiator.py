"""The force-rate differentiator of the measured mode: x2 from sampled force.

Two stages:

1. The three-point backward difference (BDF2), x2[k] = (3 F[k] - 4 F[k-1] + F[k-2]) / (2 T):
   exact for quadratics and without the half-period lag of the plain difference quotient.
   The lag matters: at a 1 ms period the paper's high-gain law, fed the plain quotient or any
   low-passed derivative (tried down to a 450 Hz corner), chatters against the valve limits,
   while fed BDF2 it settles like it does on the true states (noise off).
2. An optional first-order low-pass, H(s) = 1/(tau s + 1), tau = 1/(2 pi cutoff_hz), discretised
   with the bilinear (Tustin) transform by scipy; ``cutoff_hz = 0`` (the default) turns it off.
   It trades noise on x2 for phase lag.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ehs_common.parameters import ParameterError
from ehs_observer.discretise import bilinear_low_pass

# The differentiator's state vector: F[k-1], F[k-2], raw and filtered derivative at k-1.
N_DERIVATIVE_STATE = 4
# Its coefficient vector: b0, b1, a1 of the low-pass, 1 / (2 T).
N_DERIVATIVE_COEFFS = 4


@njit(cache=True, inline='always')
def derivative_step(state: np.ndarray, coeffs: np.ndarray, value: float) -> float:
    """Feed one sample to the differentiator ``state`` (updated in place); the derivative
    [input unit / s]. Compiled: the observer node and both twins run this one function."""
    d = (3.0 * value - 4.0 * state[0] + state[1]) * coeffs[3]
    state[1], state[0] = state[0], value
    y = coeffs[0] * d + coeffs[1] * state[2] - coeffs[2] * state[3]
    state[2], state[3] = d, y
    return float(y)


@njit(cache=True)
def derivative_bridge(state: np.ndarray, coeffs: np.ndarray, value: float, lost: int) -> None:
    """``lost`` readings never came before ``value``: the history becomes the straight line
    from the last reading to ``value`` and the low-pass runs over the lost periods fed its
    slope, so the next :func:`derivative_step` of ``value`` gives the slope over the whole gap
    (a realtime rig's gap; lockstep and the twins have none)."""
    slope = (value - state[0]) / (lost + 1)        # [input unit per period]
    d = 2.0 * slope * coeffs[3]                    # [input unit / s]
    for _ in range(lost):
        y = coeffs[0] * d + coeffs[1] * state[2] - coeffs[2] * state[3]
        state[2], state[3] = d, y
    state[0], state[1] = value - slope, value - 2.0 * slope


class FilteredDerivative:
    """BDF2 derivative of the input [unit/s], optionally low-passed."""

    def __init__(self, period_s: float, cutoff_hz: float = 0.0) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ParameterError(f'period must be > 0 s, got {period_s}')
        if not (math.isfinite(cutoff_hz) and 0 <= cutoff_hz < 0.5 / period_s):
            raise ParameterError(f'derivative cutoff must be 0 (off) or in (0, {0.5 / period_s:g})'
                                 f' Hz (below Nyquist), got {cutoff_hz}')
        self.period_s = period_s
        self.cutoff_hz = cutoff_hz
        b0, b1, a1 = 1.0, 0.0, 0.0
        if cutoff_hz > 0:
            b0, b1, a1 = bilinear_low_pass(cutoff_hz, period_s)
        self.coeffs = np.array([b0, b1, a1, 1.0 / (2.0 * period_s)])
        self.state = np.zeros(N_DERIVATIVE_STATE)

    def reset(self, value: float) -> None:
        """Start from a signal that has been constant at ``value`` (derivative 0)."""
        self.state[:] = (value, value, 0.0, 0.0)

    def update(self, value: float, lost: int = 0) -> float:
        """Feed one sample, ``lost`` samples after the last one that came; return the
        derivative [input unit / s]."""
        if lost > 0:
            derivative_bridge(self.state, self.coeffs, value, lost)
        return float(derivative_step(self.state, self.coeffs, value))
