"""The estimated-states mode: a linear Kalman observer on the linearised model (eqs 13-18).

Design (all with scipy, never the printed eq 14; see PAPER-NOTES 1-2):

- Linearisation of eq 11 about an operating point (x1op, x2op), with u_op = 0 (at rest no flow):
  A = [[0, 1, 0], [-psi2, -psi1, psi2], [-phi1'(x1op)*x2op, -phi1(x1op), 0]],
  B = [0, 0, phi2(x1op)], C = [1, 0, 0]. ``linearisation='eq13'`` evaluates phi1, phi2 at
  x1 = 0 instead, which is the paper's own simplification (ks*V01 + A1*x1 ~ ks*V01) and
  reproduces its K (eq 18).
- Continuous gain (eqs 16-17): K = P C^T R^-1 with P from the estimator Riccati equation,
  Q = q^2 B B^T, R = r^2 (q = 0.01 V on the command, r = 10 N on the force).
- What runs at the sample period T is the steady-state discrete Kalman filter of the
  zero-order-hold model: Ad = exp(A T), Bd = int_0^T exp(A s) ds B (scipy cont2discrete), with
  the command error held over the period like the command itself, Qd = q^2 Bd Bd^T, Rd = r^2,
  and the gain from the discrete Riccati equation. Why: the plant really is driven by a held
  command and sampled, so this is the exact discrete counterpart of the paper's assumptions;
  an Euler-discretised continuous observer (x += T (A x + B u + K (y - C x))) would need
  T << 1/4774 s to be stable on the 760 Hz hydraulic mode and is not at 1 ms.

Per sample (predictor-corrector, "current estimator"): x- = Ad x + Bd u[k-1];
innovation nu = y[k] - C x-; x = x- + L nu.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as la
from numba import njit

from ehs_common.model import ReducedModel, u_from_voltage_of
from ehs_common.parameters import ParameterError, PlantParameters, setting
from ehs_observer.discretise import zero_order_hold
from ehs_observer.measured import StateEstimate

LINEARISATIONS = ('exact', 'eq13')


@dataclass(frozen=True)
class KalmanSettings:
    """Observer design settings (ROS parameters of the observer node)."""

    process_noise_v: float = setting(0.01, 'q: 1-sigma error of the valve command [V]', 0.0,
                                     1e3, read_only=False)
    measurement_noise_n: float = setting(10.0, 'r: 1-sigma load-cell noise [N]', 0.0, 1e6,
                                         read_only=False)
    operating_force_n: float = setting(1000.0, 'linearisation point x1op [N]', -1e9, 1e9,
                                       read_only=False)
    operating_force_rate_n_per_s: float = setting(
        0.0, 'linearisation point x2op [N/s]', -1e9, 1e9, read_only=False)
    linearisation: str = setting('exact', "'exact' at the operating point, or 'eq13' "
                                 '(phi at x1 = 0, as the paper)', read_only=False)
    divergence_sigma: float = setting(5.0, 'innovation beyond this many sigma counts as a miss',
                                      0.1, 1e6, read_only=False)
    divergence_samples: int = setting(200, 'misses in a row that declare divergence', 1,
                                      10_000_000, read_only=False)

    def cross_checks(self) -> list[str]:
        """Checks the design itself needs (the rest is in :func:`design`)."""
        out = []
        if self.measurement_noise_n <= 0.0:
            out.append(f'measurement_noise_n (r) must be > 0 for R = r^2 to be positive '
                       f'definite, got {self.measurement_noise_n:g}')
        if self.linearisation not in LINEARISATIONS:
            out.append(f'linearisation must be one of {", ".join(LINEARISATIONS)}, '
                       f'got {self.linearisation!r}')
        return out


@dataclass(frozen=True)
class ObserverDesign:
    """Matrices and gains of one design (numpy arrays, SI units)."""

    a: np.ndarray          # 3x3 continuous A
    b: np.ndarray          # 3x1 continuous B [N/(s V)]
    c: np.ndarray          # 1x3
    k_continuous: np.ndarray  # 3x1, eq 16
    ad: np.ndarray         # 3x3 discrete (ZOH)
    bd: np.ndarray         # 3x1
    l_discrete: np.ndarray  # 3x1 discrete Kalman gain
    p_prior: np.ndarray    # 3x3 steady-state prior covariance
    p_post: np.ndarray     # 3x3 steady-state posterior covariance
    innovation_var_n2: float  # C P- C^T + R [N^2]
    period_s: float

    def plant_poles(self) -> np.ndarray:
        """Eigenvalues of the linearised plant A [rad/s]."""
        return np.linalg.eigvals(self.a)

    def observer_poles(self) -> np.ndarray:
        """Eigenvalues of A - K C (continuous observer) [rad/s]."""
        return np.linalg.eigvals(self.a - self.k_continuous @ self.c)

    def discrete_poles(self) -> np.ndarray:
        """Eigenvalues of (I - L C) Ad (discrete estimation error) [-]."""
        return np.linalg.eigvals((np.eye(3) - self.l_discrete @ self.c) @ self.ad)


def linearise(params: PlantParameters, s: KalmanSettings) -> tuple[np.ndarray, np.ndarray,
                                                                      np.ndarray]:
    """A, B, C of eq 13 at the settings' operating point."""
    m = ReducedModel.from_parameters(params)
    x1op = 0.0 if s.linearisation == 'eq13' else s.operating_force_n
    x2op = 0.0 if s.linearisation == 'eq13' else s.operating_force_rate_n_per_s
    if abs(x1op) >= params.max_force_n:
        raise ParameterError(f'operating point {x1op:g} N is outside the stroke '
                             f'(|x1op| < {params.max_force_n:g} N)')
    h = 1e-6 * max(1.0, abs(x1op))
    dphi1 = (m.phi1(x1op + h) - m.phi1(x1op - h)) / (2 * h)
    a = np.array([[0.0, 1.0, 0.0],
                  [-m.psi2_per_s2, -m.psi1_per_s, m.psi2_per_s2],
                  [-dphi1 * x2op, -m.phi1(x1op), 0.0]])
    b = np.array([[0.0], [0.0], [m.phi2(x1op)]])
    c = np.array([[1.0, 0.0, 0.0]])
    return a, b, c


def _detectable(a: np.ndarray, c: np.ndarray) -> bool:
    """PBH test: every eigenvalue with Re >= 0 is observable through C."""
    for lam in np.linalg.eigvals(a):
        if lam.real >= -1e-12:
            if np.linalg.matrix_rank(np.vstack([a - lam * np.eye(3), c]), tol=1e-9) < 3:
                return False
    return True


def design(params: PlantParameters, s: KalmanSettings, period_s: float) -> ObserverDesign:
    """The observer design for these settings; :class:`ParameterError` says why it is impossible."""
    if not (math.isfinite(period_s) and period_s > 0):
        raise ParameterError(f'period must be > 0 s, got {period_s}')
    if s.measurement_noise_n <= 0:
        raise ParameterError('R = r^2 must be positive definite: measurement_noise_n > 0')
    if not (math.isfinite(s.process_noise_v) and s.process_noise_v >= 0):
        raise ParameterError('Q = q^2 B B^T must be positive semi-definite: process_noise_v >= 0')
    a, b, c = linearise(params, s)
    if not _detectable(a, c):
        raise ParameterError('(A, C) is not detectable: the force does not reveal every '
                             'unstable mode')
    r2 = np.array([[s.measurement_noise_n ** 2]])
    q = s.process_noise_v ** 2 * (b @ b.T)
    try:
        p = la.solve_continuous_are(a.T, c.T, q, r2)
        k = p @ c.T / r2[0, 0]
        ad, bd = zero_order_hold(a, b, period_s)
        qd = s.process_noise_v ** 2 * (bd @ bd.T)
        p_prior = la.solve_discrete_are(ad.T, c.T, qd, r2)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ParameterError(f'the Riccati equation has no stabilising solution: {exc}') from None
    sv = float((c @ p_prior @ c.T)[0, 0] + r2[0, 0])
    gain = p_prior @ c.T / sv
    p_post = (np.eye(3) - gain @ c) @ p_prior
    return ObserverDesign(a, b, c, k, ad, bd, gain, p_prior, p_post, sv, period_s)


@njit(cache=True, inline='always')
def kalman_step(x: np.ndarray, ad: np.ndarray, bd: np.ndarray, gain: np.ndarray, m: np.ndarray,
                force_n: float, voltage_v: float) -> float:
    """One predictor-corrector sample of the estimate ``x`` (updated in place) from the
    force [N] and the command held since the previous sample [V]; returns the innovation [N].
    Compiled: the observer node and both twins run this one function."""
    u = u_from_voltage_of(m, voltage_v, x[1])
    p0 = ad[0, 0] * x[0] + ad[0, 1] * x[1] + ad[0, 2] * x[2] + bd[0] * u
    p1 = ad[1, 0] * x[0] + ad[1, 1] * x[1] + ad[1, 2] * x[2] + bd[1] * u
    p2 = ad[2, 0] * x[0] + ad[2, 1] * x[1] + ad[2, 2] * x[2] + bd[2] * u
    nu = force_n - p0
    x[0] = p0 + gain[0] * nu
    x[1] = p1 + gain[1] * nu
    x[2] = p2 + gain[2] * nu
    return float(nu)


@njit(cache=True, inline='always')
def count_misses(misses: int, innovation_n: float, limit_n: float) -> int:
    """Innovations beyond ``limit_n`` [N] in a row, after this one."""
    return misses + 1 if abs(innovation_n) > limit_n else 0


class KalmanStates:
    """Estimated x2, x3 (and filtered x1) from the force and the valve command alone."""

    uses_command = True

    def __init__(self, params: PlantParameters, period_s: float, settings: KalmanSettings) -> None:
        self.design = design(params, settings, period_s)
        self.settings = settings
        self._model = ReducedModel.from_parameters(params)
        d = self.design
        self.ad = np.ascontiguousarray(d.ad, dtype=float)
        self.bd = np.ascontiguousarray(d.bd.ravel(), dtype=float)
        self.gain = np.ascontiguousarray(d.l_discrete.ravel(), dtype=float)
        self._var = (float(d.p_post[0, 0]), float(d.p_post[1, 1]), float(d.p_post[2, 2]))
        # An innovation beyond this is a miss [N].
        self.miss_limit_n = settings.divergence_sigma * math.sqrt(d.innovation_var_n2)
        self.x = np.zeros(3)
        self.misses = 0
        self.diverged = False
        self._no_gain = np.zeros(3)  # kalman_step without its correction: the prediction

    @property
    def variance(self) -> tuple[float, float, float]:
        """The steady-state posterior variances of x1, x2, x3 [N^2, (N/s)^2, N^2]."""
        return self._var

    def reset(self, initial_force_n: float) -> None:
        """The rig at rest at ``initial_force_n``: x = [F, 0, F]."""
        self.start_from(initial_force_n, 0.0, initial_force_n)

    def start_from(self, x1: float, x2: float, x3: float) -> None:
        """Continue from a given estimate (when switched on mid-episode)."""
        self.x[:] = (x1, x2, x3)
        self.misses = 0
        self.diverged = False

    def predict(self, voltage_v: float) -> None:
        """One sample whose reading never came (dropped late, overwritten): the model moves
        the estimate a period with the valve at ``voltage_v`` [V], uncorrected, so that the
        next reading meets an estimate of its own sample, not of the one before."""
        kalman_step(self.x, self.ad, self.bd, self._no_gain, self._model.vector, 0.0,
                    voltage_v)

    def update(self, force_n: float, p1_pa: float = 0.0, p2_pa: float = 0.0,
               voltage_v: float = 0.0) -> StateEstimate:
        """One sample: ``voltage_v`` is the command held since the previous sample [V]."""
        x = self.x
        nu = float(kalman_step(x, self.ad, self.bd, self.gain, self._model.vector, force_n,
                               voltage_v))
        self.misses = int(count_misses(self.misses, nu, self.miss_limit_n))
        if self.misses >= self.settings.divergence_samples:
            self.diverged = True
        return StateEstimate(float(x[0]), float(x[1]), float(x[2]), True, nu, self._var)
