"""An extended-state observer: the Kalman observer's model with the reduced model's lumped
error as a fourth state (``mode: eso``; docs/robust-control.md).

Eq 11 with what the model gets wrong lumped into the channel where the valve acts:

    x1' = x2
    x2' = -psi2 x1 - psi1 x2 + psi2 x3
    x3' = -phi1(x1) x2 + phi2(x1) u + d,     d' = w (a random walk, intensity q_d)

(J. Yao, Z. Jiao, D. Ma, IEEE Trans. Ind. Electron. 61(11), 2014: the extended state is the
mismatch of the pressure dynamics, which is where a rig's bulk modulus, flow gain, leakage
and entrained air differ from the model.) Linearised about the Kalman's operating point, held
over the period like the command (ZOH, scipy), and given the steady-state discrete Kalman gain
(scipy's DARE) for Q = q^2 Bu Bu^T + q_d^2 T e4 e4^T and R = diag(r^2[, r3^2]). The sensors are
the load cell alone (the paper's) or with the pressures' net force as a second output.

Per sample: x- = Ad x + Bu u[k-1]; nu = y[k] - C x-; x = x- + L nu. The law (eq 12) cancels
the estimate where it enters: u - d / phi2(x1).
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
from ehs_observer.kalman import KalmanSettings, count_misses, linearise
from ehs_observer.measured import StateEstimate, net_force

N_ESO = 4  # x1 [N], x2 [N/s], x3 [N], d [N/s]


@dataclass(frozen=True)
class EsoSettings:
    """The extended-state observer's design (the ROS parameters ``eso.*`` it is meant to be)."""

    process_noise_v: float = setting(0.01, 'q: 1-sigma error of the valve command [V]', 0.0,
                                     1e3, read_only=False)
    # 1e5 measured best of 3e4..1e7 over 32 stand-in rigs (docs/robust-control.md): lower
    # follows a moving error too slowly, higher passes the load cell's noise into the law.
    disturbance_noise: float = setting(
        1e5, "q_d: intensity of the lumped error's random walk [N/s^1.5] (its bandwidth)",
        0.0, 1e12, lo_open=True, read_only=False)
    measurement_noise_n: float = setting(10.0, 'r: 1-sigma load-cell noise [N]', 0.0, 1e6,
                                         lo_open=True, read_only=False)
    pressure_noise_n: float = setting(
        0.0, "1-sigma noise of the pressures' net force P1 A1 - P2 A2 [N]; 0: the load cell "
        'alone (the paper\'s sensors)', 0.0, 1e9, read_only=False)
    operating_force_n: float = setting(1000.0, 'linearisation point x1op [N]', -1e9, 1e9,
                                       read_only=False)
    divergence_sigma: float = setting(5.0, 'innovation beyond this many sigma counts as a miss',
                                      0.1, 1e6, read_only=False)
    divergence_samples: int = setting(200, 'misses in a row that declare divergence', 1,
                                      10_000_000, read_only=False)

    @property
    def uses_pressures(self) -> bool:
        """The pressures' net force is a second output."""
        return self.pressure_noise_n > 0.0


@dataclass(frozen=True)
class EsoDesign:
    """Matrices and gains of one design (numpy arrays, SI units)."""

    ad: np.ndarray          # 4x4 discrete (ZOH)
    bu: np.ndarray          # 4 [N/V, N/(s V), ...] the command's column
    c: np.ndarray           # ny x 4
    gain: np.ndarray        # 4 x ny discrete Kalman gain
    p_prior: np.ndarray     # 4x4 steady-state prior covariance
    p_post: np.ndarray      # 4x4 steady-state posterior covariance
    innovation_var_n2: float  # of the force output [N^2]
    period_s: float

    def poles(self) -> np.ndarray:
        """Eigenvalues of (I - L C) Ad: the discrete estimation error's [-]."""
        return np.linalg.eigvals((np.eye(N_ESO) - self.gain @ self.c) @ self.ad)


def design(params: PlantParameters, s: EsoSettings, period_s: float) -> EsoDesign:
    """The design for these settings; :class:`ParameterError` says why it is impossible."""
    if not (math.isfinite(period_s) and period_s > 0):
        raise ParameterError(f'period must be > 0 s, got {period_s}')
    a3, b3, _ = linearise(params, KalmanSettings(operating_force_n=s.operating_force_n))
    a = np.zeros((N_ESO, N_ESO))
    a[:3, :3] = a3
    a[2, 3] = 1.0  # d enters x3'
    b = np.zeros((N_ESO, 1))
    b[:3] = b3
    rows = [[1.0, 0.0, 0.0, 0.0]] + ([[0.0, 0.0, 1.0, 0.0]] if s.uses_pressures else [])
    c = np.array(rows)
    ad, bd = zero_order_hold(a, b, period_s)
    q = s.process_noise_v ** 2 * (bd @ bd.T)
    q[3, 3] += s.disturbance_noise ** 2 * period_s  # the random walk's increment per period
    r = np.diag([s.measurement_noise_n ** 2] + ([s.pressure_noise_n ** 2]
                                                if s.uses_pressures else []))
    try:
        p = la.solve_discrete_are(ad.T, c.T, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ParameterError(f'the Riccati equation has no stabilising solution: {exc}') from None
    sv = c @ p @ c.T + r
    gain = p @ c.T @ np.linalg.inv(sv)
    post = (np.eye(N_ESO) - gain @ c) @ p
    return EsoDesign(ad, bd.ravel(), c, gain, p, post, float(sv[0, 0]), period_s)


@njit(cache=True, inline='always')
def eso_step(x: np.ndarray, ad: np.ndarray, bu: np.ndarray, gain: np.ndarray, m: np.ndarray,
             force_n: float, net_force_n: float, voltage_v: float) -> float:
    """One predictor-corrector sample of the estimate ``x`` (4 states, updated in place) from
    the force [N], the pressures' net force [N] and the command held since the previous sample
    [V]; returns the force's innovation [N]. ``gain`` is 4 x 2 (:func:`padded_gain`): its
    second column, the net force's, is zero for the load cell alone. Compiled: the observer
    node and both twins run this one function."""
    u = u_from_voltage_of(m, voltage_v, x[1])
    # (written out, as kalman_step: no array allocated per sample in the realtime loop)
    p0 = ad[0, 0] * x[0] + ad[0, 1] * x[1] + ad[0, 2] * x[2] + ad[0, 3] * x[3] + bu[0] * u
    p1 = ad[1, 0] * x[0] + ad[1, 1] * x[1] + ad[1, 2] * x[2] + ad[1, 3] * x[3] + bu[1] * u
    p2 = ad[2, 0] * x[0] + ad[2, 1] * x[1] + ad[2, 2] * x[2] + ad[2, 3] * x[3] + bu[2] * u
    p3 = ad[3, 0] * x[0] + ad[3, 1] * x[1] + ad[3, 2] * x[2] + ad[3, 3] * x[3] + bu[3] * u
    nu = force_n - p0
    nu3 = net_force_n - p2
    x[0] = p0 + gain[0, 0] * nu + gain[0, 1] * nu3
    x[1] = p1 + gain[1, 0] * nu + gain[1, 1] * nu3
    x[2] = p2 + gain[2, 0] * nu + gain[2, 1] * nu3
    x[3] = p3 + gain[3, 0] * nu + gain[3, 1] * nu3
    return float(nu)


def padded_gain(d: EsoDesign) -> np.ndarray:
    """The design's gain as 4 x 2, the net force's column zero without the pressures: one
    shape for :func:`eso_step` whatever the sensors (x + 0.0 * nu3 is x to the last bit)."""
    g = np.zeros((N_ESO, 2))
    g[:, :d.gain.shape[1]] = d.gain
    return g


class EsoStates:
    """x1, x2, x3 and the lumped error d [N/s] from the force (and the pressures) and the valve
    command; a :class:`~.measured.StateSource`."""

    uses_command = True

    def __init__(self, params: PlantParameters, period_s: float, settings: EsoSettings) -> None:
        self.design = design(params, settings, period_s)
        self.settings = settings
        self._model = ReducedModel.from_parameters(params)
        self._areas = (params.area_head_m2, params.area_rod_m2)
        d = self.design
        self.ad = np.ascontiguousarray(d.ad)
        self.bu = np.ascontiguousarray(d.bu)
        self.gain = padded_gain(d)
        self._no_gain = np.zeros_like(self.gain)
        self.miss_limit_n = settings.divergence_sigma * math.sqrt(d.innovation_var_n2)
        self._var = (float(d.p_post[0, 0]), float(d.p_post[1, 1]), float(d.p_post[2, 2]))
        self.x = np.zeros(N_ESO)
        self.misses = 0
        self.diverged = False

    @property
    def disturbance_n_per_s(self) -> float:
        """The lumped error's estimate d [N/s]: what the law cancels."""
        return float(self.x[3])

    @property
    def variance(self) -> tuple[float, float, float]:
        """The steady-state posterior variances of x1, x2, x3 [N^2, (N/s)^2, N^2]."""
        return self._var

    def reset(self, initial_force_n: float) -> None:
        """The rig at rest at ``initial_force_n``: x = [F, 0, F, 0]."""
        self.start_from(initial_force_n, 0.0, initial_force_n)

    def start_from(self, x1: float, x2: float, x3: float) -> None:
        """Continue from a given estimate, no lumped error known (switched on mid-episode)."""
        self.x[:] = (x1, x2, x3, 0.0)
        self.misses = 0
        self.diverged = False

    def predict(self, voltage_v: float) -> None:
        """One sample whose reading never came: the model moves the estimate, uncorrected."""
        eso_step(self.x, self.ad, self.bu, self._no_gain, self._model.vector, 0.0, 0.0,
                 voltage_v)

    def update(self, force_n: float, p1_pa: float = 0.0, p2_pa: float = 0.0,
               voltage_v: float = 0.0) -> StateEstimate:
        """One sample: ``voltage_v`` is the command held since the previous sample [V]."""
        nu = float(eso_step(self.x, self.ad, self.bu, self.gain, self._model.vector, force_n,
                            net_force(p1_pa, p2_pa, *self._areas), voltage_v))
        self.misses = int(count_misses(self.misses, nu, self.miss_limit_n))
        if self.misses >= self.settings.divergence_samples:
            self.diverged = True
        return StateEstimate(float(self.x[0]), float(self.x[1]), float(self.x[2]), True, nu,
                             self._var, float(self.x[3]))
