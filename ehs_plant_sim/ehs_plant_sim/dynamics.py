"""The four-state plant of eqs 1-5 (with the PAPER-NOTES corrections) and its integrator.

State vector x = [xp (m), vp (m/s), P1 (Pa), P2 (Pa), Veff (V)]; Veff is the valve voltage
after saturation and the optional first-order lag (it simply follows the command when the
lag is off). Force F = ks * xp.

    m vp' = P1*A1 - P2*A2 - c*vp - ks*xp                       (eq 1)
    P1'   = beta/(V01 + A1*xp) * (Q1 - A1*vp)                  (eq 2)
    P2'   = beta/(V02 - A2*xp) * (A2*vp - Q2)                  (eq 3, corrected volume)
    Q1 = Kv*u, Q2 = Kv*u/gamma, u = Vin (vp >= 0) or gamma*Vin (vp < 0)   (eqs 4-5)

The orifice option scales Q1, Q2 by sqrt(dp/dp_rated) across the metering edge in use
(supply to chamber, chamber to tank). The integrator is a fixed-step classical RK4 compiled
with numba, because the ~760 Hz hydraulic mode needs steps of tens of microseconds and a
1 ms period then needs ~50 steps: far too many for interpreted Python in the loop.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ehs_common.parameters import PlantParameters, SimulationSettings

# Indices into the packed coefficient vector handed to the compiled kernels.
_BETA, _C, _A1, _A2, _V01, _V02, _M, _KV, _KS, _GAMMA, _PS, _PT, _DPR, _WV = range(14)
N_COEFFS = 14
# Below this pressure drop [Pa] the orifice law is linearised, so that sqrt stays smooth.
_DP_LAMINAR_PA = 1.0e3


def pack_coefficients(p: PlantParameters, s: SimulationSettings) -> np.ndarray:
    """The plant and valve coefficients as one float64 vector for the compiled kernels."""
    c = np.empty(N_COEFFS)
    c[_BETA] = p.bulk_modulus_pa
    c[_C] = p.viscous_damping_n_s_per_m
    c[_A1] = p.area_head_m2
    c[_A2] = p.area_rod_m2
    c[_V01] = p.volume_head_m3
    c[_V02] = p.volume_rod_m3
    c[_M] = p.piston_mass_kg
    c[_KV] = p.valve_flow_gain_m3_per_s_v
    c[_KS] = p.spring_stiffness_n_per_m
    c[_GAMMA] = p.area_ratio
    c[_PS] = s.supply_pressure_pa
    c[_PT] = s.tank_pressure_pa
    c[_DPR] = s.rated_pressure_drop_pa
    c[_WV] = 2.0 * math.pi * s.valve_bandwidth_hz
    return c


@njit(cache=True, inline='always')
def _orifice_factor(dp: float, dp_rated: float) -> float:
    """sqrt(dp/dp_rated) with the sign of dp, linear below the laminar threshold."""
    a = abs(dp)
    if a < _DP_LAMINAR_PA:
        f = a / math.sqrt(_DP_LAMINAR_PA * dp_rated)
    else:
        f = math.sqrt(a / dp_rated)
    return f if dp >= 0.0 else -f


@njit(cache=True)
def plant_rhs(x: np.ndarray, vcmd: float, c: np.ndarray, lag: bool, orifice: bool,
              out: np.ndarray) -> None:
    """Time derivative of the plant state ``x`` under the (saturated) command ``vcmd`` [V]."""
    xp, vp, p1, p2, veff = x[0], x[1], x[2], x[3], x[4]
    vin = veff if lag else vcmd
    u = vin if vp >= 0.0 else c[_GAMMA] * vin
    q1 = c[_KV] * u
    q2 = c[_KV] * u / c[_GAMMA]
    if orifice:
        if vin >= 0.0:
            q1 *= _orifice_factor(c[_PS] - p1, c[_DPR])
            q2 *= _orifice_factor(p2 - c[_PT], c[_DPR])
        else:
            q1 *= _orifice_factor(p1 - c[_PT], c[_DPR])
            q2 *= _orifice_factor(c[_PS] - p2, c[_DPR])
    out[0] = vp
    out[1] = (p1 * c[_A1] - p2 * c[_A2] - c[_C] * vp - c[_KS] * xp) / c[_M]
    out[2] = c[_BETA] / (c[_V01] + c[_A1] * xp) * (q1 - c[_A1] * vp)
    out[3] = c[_BETA] / (c[_V02] - c[_A2] * xp) * (c[_A2] * vp - q2)
    out[4] = c[_WV] * (vcmd - veff) if lag else 0.0


@njit(cache=True)
def rk4_advance(x: np.ndarray, vcmd: float, c: np.ndarray, lag: bool, orifice: bool,
                dt: float, steps: int, stroke_m: float) -> bool:
    """Advance ``x`` in place by ``steps`` classical RK4 steps of ``dt`` [s] at constant command.

    Returns False if the piston left +/- ``stroke_m`` or a pressure stopped being finite.
    """
    k1 = np.empty(5)
    k2 = np.empty(5)
    k3 = np.empty(5)
    k4 = np.empty(5)
    y = np.empty(5)
    h2 = 0.5 * dt
    for _ in range(steps):
        plant_rhs(x, vcmd, c, lag, orifice, k1)
        for i in range(5):
            y[i] = x[i] + h2 * k1[i]
        plant_rhs(y, vcmd, c, lag, orifice, k2)
        for i in range(5):
            y[i] = x[i] + h2 * k2[i]
        plant_rhs(y, vcmd, c, lag, orifice, k3)
        for i in range(5):
            y[i] = x[i] + dt * k3[i]
        plant_rhs(y, vcmd, c, lag, orifice, k4)
        for i in range(5):
            x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    if not lag:
        x[4] = vcmd
    return abs(x[0]) < stroke_m and math.isfinite(x[2]) and math.isfinite(x[3])


def rest_state(p: PlantParameters, s: SimulationSettings, force_n: float) -> np.ndarray:
    """The rig at rest holding ``force_n``: xp = F/ks, vp = 0, P1*A1 - P2*A2 = F, P2 given."""
    p2 = s.initial_rod_pressure_pa
    p1 = (force_n + p2 * p.area_rod_m2) / p.area_head_m2
    return np.array([force_n / p.spring_stiffness_n_per_m, 0.0, p1, p2, 0.0])

