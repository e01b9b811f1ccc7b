"""Discrete-time forms of the observers' continuous models, without scipy.signal.

scipy.signal's ``cont2discrete`` is what these compute, and the tests hold them to it. They
are written out here because importing scipy.signal costs every observer process about
0.9 s of CPU at start (``python -X importtime -c 'import scipy.signal'``, 2026-12-22), which
every graph the suite, a tuning session or a user starts paid once per observer; what they
need of it is one matrix exponential and one closed form.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg as la


def zero_order_hold(a: np.ndarray, b: np.ndarray,
                    period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) of x' = A x + B u with u held over each period [s]: the exponential of the
    augmented matrix [[A, B], [0, 0]] T, its upper rows split (cont2discrete's 'zoh', built
    and taken in the same operations, so the same bits)."""
    n, m = b.shape
    em = np.vstack((np.hstack((a, b)), np.zeros((m, n + m))))
    ms = la.expm(period_s * em)[:n, :]
    return ms[:, :n], ms[:, n:]


def bilinear_low_pass(cutoff_hz: float, period_s: float) -> tuple[float, float, float]:
    """(b0, b1, a1) of y[k] = b0 u[k] + b1 u[k-1] - a1 y[k-1]: 1 / (tau s + 1), tau = 1 / (2 pi
    fc), through the bilinear (Tustin) transform s = (2 / T) (z - 1) / (z + 1), in closed
    form: b0 = b1 = T / (2 tau + T), a1 = (T - 2 tau) / (2 tau + T) (cont2discrete's
    'bilinear' to 1e-12 relative: it goes through a state-space form, which loses digits at
    low corners)."""
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    gain = period_s / (2.0 * tau + period_s)
    return gain, gain, (period_s - 2.0 * tau) / (2.0 * tau + period_s)
