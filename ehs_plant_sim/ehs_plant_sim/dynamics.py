"""The plant of eqs 1-5 (with the PAPER-NOTES corrections), the rig effects, and the integrator.

State vector x = [xp (m), vp (m/s), P1 (Pa), P2 (Pa), xv (V), xv' (V/s), F_s (N), P1_s (Pa),
P2_s (Pa)]: xv is the valve opening in volts (the command after saturation, the optional
first-order lag or the second-order spool), F_s, P1_s, P2_s the sensors' outputs (equal to
the true values without sensor dynamics). Force F = ks * xp.

    m vp' = P1*A1 - P2*A2 - c*vp - ks*xp [- Ff(vp)]             (eq 1)
    P1'   = beta/(V01 + A1*xp) * (Q1 - A1*vp)                  (eq 2)
    P2'   = beta/(V02 - A2*xp) * (A2*vp - Q2)                  (eq 3, corrected volume)
    Q1 = Kv*u, Q2 = Kv*u/gamma, u = Vin (vp >= 0) or gamma*Vin (vp < 0)   (eqs 4-5)

The orifice option scales Q1, Q2 by sqrt(dp/dp_ref) across the metering edge in use
(supply to chamber, chamber to tank), dp_ref the rated drop or the edge's drop at the
operating point. The rig effects (:mod:`.rig_effects`, bits of ``fx``; 0 is the paper's
model, and then none of their terms is computed): the spool xv'' = wn^2 (V - xv) - 2 zeta wn
xv' held within its stroke; an overlap (deadband) on xv; leakage across the metering lands
(supply to each chamber, each chamber to tank) and across the piston; chamber pressures held
at the vapour level (the flows see no pressure below it; the state is held, not integrated
through); cross-port relief valves; a bulk modulus that falls at low pressure (entrained
air); line volume added to V01 and V02; Coulomb + Stribeck friction Ff, smoothed by a tanh;
first-order sensor bandwidths. The integrator is a fixed-step classical RK4 compiled with
numba, because the ~760 Hz hydraulic mode needs steps of tens of microseconds and a 1 ms
period then needs ~20-50 steps: far too many for interpreted Python in the loop.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from ehs_common.compiled import njit_no_runtime
from ehs_common.parameters import PlantParameters, SimulationSettings
from ehs_plant_sim import elementary
from ehs_plant_sim.rig_effects import PAPER, RigEffects

# Indices into the packed coefficient vector handed to the compiled kernels.
(_BETA, _C, _A1, _A2, _V01, _V02, _M, _KV, _KS, _GAMMA, _PS, _PT, _DPR, _WV,
 _DPR1S, _DPR1T, _DPR2S, _DPR2T, _WN, _ZETA, _VLIM, _OVL, _KIL, _PVAP, _PREL, _KREL, _AIR,
 _NPOLY, _CLP, _FC, _FS, _VS, _VEPS, _WF, _WP,
 # Reciprocals, so that the rig's right-hand side multiplies where it would divide (a vector
 # division takes many times a multiplication's cycles). The paper's model keeps its
 # divisions (its bits, and with them ./ehs reproduce, stay as they were).
 _INV_GAMMA, _INV_M, _INV_VS, _INV_VEPS,
 # each metering edge's 1 / sqrt(dp_laminar dp_ref) and 1 / dp_ref (supply-1, 1-tank,
 # supply-2, 2-tank)
 _LAM1S, _LAM1T, _LAM2S, _LAM2T, _TURB1S, _TURB1T, _TURB2S, _TURB2T) = range(47)
N_COEFFS = 47
N_STATES = 9  # xp, vp, P1, P2, valve (lag output or spool position), spool rate, sensors F, P1, P2
# Below this pressure drop [Pa] the orifice law is linearised, so that sqrt stays smooth.
_DP_LAMINAR_PA = 1.0e3
ATMOSPHERE_PA = 1.01325e5  # absolute pressure of a gauge 0 [Pa]

# Effect flags (bits of the ``fx`` argument of the kernels); 0 is the paper's model.
FX_SPOOL, FX_OVERLAP, FX_VALVE_LEAK, FX_CAVITATION, FX_RELIEF, FX_AIR, FX_PISTON_LEAK, \
    FX_FRICTION, FX_SENSORS = (1 << i for i in range(9))


def effect_flags(e: RigEffects) -> int:
    """The kernels' bit mask of the effects switched on in ``e`` (hoses change V01, V02 only)."""
    return ((FX_SPOOL if e.spool_dynamics else 0) | (FX_OVERLAP if e.valve_overlap else 0)
            | (FX_VALVE_LEAK if e.valve_leakage else 0) | (FX_CAVITATION if e.cavitation else 0)
            | (FX_RELIEF if e.relief else 0) | (FX_AIR if e.entrained_air else 0)
            | (FX_PISTON_LEAK if e.piston_leakage else 0) | (FX_FRICTION if e.friction else 0)
            | (FX_SENSORS if e.sensor_dynamics else 0))


def operating_pressures(p: PlantParameters, s: SimulationSettings,
                        force_n: float) -> tuple[float, float]:
    """(P1, P2) [Pa] of the rig at rest holding ``force_n`` (P2 as after a reset)."""
    p2 = s.initial_rod_pressure_pa
    return (force_n + p2 * p.area_rod_m2) / p.area_head_m2, p2


def pack_coefficients(p: PlantParameters, s: SimulationSettings,
                      e: RigEffects = PAPER) -> np.ndarray:
    """The plant, valve and rig-effect coefficients as one float64 vector for the kernels, with
    the reciprocals the rig's right-hand side multiplies by."""
    c = np.zeros(N_COEFFS)
    c[_BETA] = p.bulk_modulus_pa
    c[_C] = p.viscous_damping_n_s_per_m
    c[_A1] = p.area_head_m2
    c[_A2] = p.area_rod_m2
    hose = e.hose_volume_m3 if e.hoses else 0.0
    c[_V01] = p.volume_head_m3 + hose
    c[_V02] = p.volume_rod_m3 + hose
    c[_M] = p.piston_mass_kg
    c[_KV] = p.valve_flow_gain_m3_per_s_v
    c[_KS] = p.spring_stiffness_n_per_m
    c[_GAMMA] = p.area_ratio
    c[_PS] = s.supply_pressure_pa
    c[_PT] = s.tank_pressure_pa
    c[_DPR] = s.rated_pressure_drop_pa
    c[_WV] = 2.0 * math.pi * s.valve_bandwidth_hz
    # The reference drop of each metering edge: rated, or the edge's drop at the operating
    # point, so that the small-signal flow gain there is Kv (Kv/gamma on the rod side).
    dpr = s.rated_pressure_drop_pa
    c[_DPR1S] = c[_DPR1T] = c[_DPR2S] = c[_DPR2T] = dpr
    if e.orifice_at_operating_point:
        p1, p2 = operating_pressures(p, s, e.operating_force_n)
        for i, drop in ((_DPR1S, s.supply_pressure_pa - p1), (_DPR1T, p1 - s.tank_pressure_pa),
                        (_DPR2S, s.supply_pressure_pa - p2), (_DPR2T, p2 - s.tank_pressure_pa)):
            c[i] = max(drop, _DP_LAMINAR_PA)
    c[_WN] = 2.0 * math.pi * e.spool_natural_frequency_hz
    c[_ZETA] = e.spool_damping
    c[_VLIM] = s.voltage_limit_v
    c[_OVL] = e.overlap_v
    c[_KIL] = e.valve_leakage_m3_per_s_pa
    c[_PVAP] = e.vapour_pressure_pa
    c[_PREL] = e.relief_pressure_pa
    c[_KREL] = e.relief_gain_m3_per_s_pa
    c[_AIR] = e.air_fraction
    c[_NPOLY] = e.polytropic_index
    c[_CLP] = e.piston_leakage_m3_per_s_pa
    c[_FC] = e.coulomb_friction_n
    c[_FS] = e.static_friction_n
    c[_VS] = e.stribeck_velocity_m_per_s
    c[_VEPS] = e.friction_smoothing_m_per_s
    c[_WF] = 2.0 * math.pi * e.force_sensor_bandwidth_hz
    c[_WP] = 2.0 * math.pi * e.pressure_sensor_bandwidth_hz
    c[_INV_GAMMA], c[_INV_M] = 1.0 / c[_GAMMA], 1.0 / c[_M]
    c[_INV_VS], c[_INV_VEPS] = 1.0 / c[_VS], 1.0 / c[_VEPS]
    for lam, turb, ref in ((_LAM1S, _TURB1S, _DPR1S), (_LAM1T, _TURB1T, _DPR1T),
                           (_LAM2S, _TURB2S, _DPR2S), (_LAM2T, _TURB2T, _DPR2T)):
        c[lam], c[turb] = 1.0 / math.sqrt(_DP_LAMINAR_PA * c[ref]), 1.0 / c[ref]
    return c


@njit(cache=True, inline='always', error_model='numpy')
def _orifice_factor(dp: float, inv_laminar: float, inv_rated: float) -> float:
    """sqrt(dp / dp_rated) with the sign of dp, linear below the laminar threshold: ``dp`` [Pa]
    times the edge's reciprocals ``inv_laminar`` = 1 / sqrt(dp_laminar dp_rated) and
    ``inv_rated`` = 1 / dp_rated [1/Pa] (both cases are computed in the lanes' loop, which has
    no branch; a multiplication each, not a division)."""
    a = abs(dp)
    laminar = a < _DP_LAMINAR_PA
    ratio = a * (inv_laminar if laminar else inv_rated)
    f = ratio if laminar else math.sqrt(ratio)
    return f if dp >= 0.0 else -f


@njit(cache=True, inline='always', error_model='numpy')
def _edge(c: np.ndarray, j: int, dp: float, opening: bool, lam_open: int, lam_shut: int,
          turb_open: int, turb_shut: int) -> float:
    """:func:`_orifice_factor` of the metering edge in use (``opening``: the one whose
    coefficients' rows are ``*_open``) for lane j of a block, at its drop ``dp`` [Pa]. Each
    coefficient is loaded, then one selected: a load in a select's arm is a branch, and LLVM
    would not vectorise the loop."""
    B = LANE_BLOCK
    lo, ls = c[lam_open * B + j], c[lam_shut * B + j]
    to, ts = c[turb_open * B + j], c[turb_shut * B + j]
    return _orifice_factor(dp, lo if opening else ls, to if opening else ts)


@njit(cache=True, inline='always', error_model='numpy')
def _bulk_numerator(beta_oil_pa: float, p_gauge_pa: float, air_fraction: float, n: float,
                    polytropic: bool) -> float:
    """:func:`effective_bulk_modulus`'s numerator (:func:`_bulk_denominator`; Pa^3 over Pa^2
    isothermal, Pa^2 over Pa polytropic), so that the caller can fold its division into its
    own. ``polytropic`` False: n is taken as 1 (isothermal), with no ``pow`` and no division
    in the code (a libm call would keep the lanes' loop from vectorising, and a vector
    division takes many times a multiplication's cycles).

    Isothermal: beta (1 + a p0/p) / (1 + a p0 beta / p^2) = beta p (p + a p0) / (p^2 + a p0
    beta), the same number written without dividing by p. Polytropic: beta (1 + a r) n p /
    (n p + a r beta), r = (p0/p)^(1/n); a lane with n = 1 keeps the isothermal form (its bits
    are then those of the isothermal body it runs in alone).
    """
    p = max(p_gauge_pa + ATMOSPHERE_PA, 1.0e3)
    iso = beta_oil_pa * p * (p + air_fraction * ATMOSPHERE_PA)
    r = math.pow(ATMOSPHERE_PA / p, 1.0 / n) if polytropic else 1.0
    return beta_oil_pa * (1.0 + air_fraction * r) * (n * p) if polytropic and n != 1.0 else iso


@njit(cache=True, inline='always', error_model='numpy')
def _bulk_denominator(beta_oil_pa: float, p_gauge_pa: float, air_fraction: float, n: float,
                      polytropic: bool) -> float:
    """:func:`effective_bulk_modulus`'s denominator (:func:`_bulk_numerator`)."""
    p = max(p_gauge_pa + ATMOSPHERE_PA, 1.0e3)
    iso = p * p + air_fraction * ATMOSPHERE_PA * beta_oil_pa
    r = math.pow(ATMOSPHERE_PA / p, 1.0 / n) if polytropic else 1.0
    return n * p + air_fraction * r * beta_oil_pa if polytropic and n != 1.0 else iso


@njit(cache=True, error_model='numpy')
def effective_bulk_modulus(beta_oil_pa: float, p_gauge_pa: float, air_fraction: float,
                           n: float) -> float:
    """Bulk modulus of oil with entrained air at a gauge pressure [Pa].

    The usual mixture law (Merritt; the isothermal liquid of Simscape): beta = beta_oil
    (1 + a r) / (1 + a r beta_oil / (n p)), r = (p0 / p)^(1/n), p absolute, a the air fraction
    at p0 = one atmosphere.
    """
    return (_bulk_numerator(beta_oil_pa, p_gauge_pa, air_fraction, n, True)
            / _bulk_denominator(beta_oil_pa, p_gauge_pa, air_fraction, n, True))


@njit(cache=True, inline='always', error_model='numpy')
def _friction(vp: float, fc: float, fs: float, inv_vs: float, inv_veps: float) -> float:
    """Coulomb ``fc`` + Stribeck (``fs``, vs = 1 / ``inv_vs``) friction smoothed by
    tanh(vp / veps), veps = 1 / ``inv_veps`` [N]."""
    z = vp * inv_vs
    return (fc + (fs - fc) * elementary.exp(-(z * z))) * elementary.tanh(vp * inv_veps)


@njit(cache=True, error_model='numpy')
def friction_force_n(vp: float, c: np.ndarray) -> float:
    """Coulomb + Stribeck friction at piston velocity ``vp`` [N], smooth through v = 0 (exp and
    tanh of :mod:`.elementary`)."""
    return _friction(vp, c[_FC], c[_FS], c[_INV_VS], c[_INV_VEPS])


# The lanes go through the integrator in blocks of LANE_BLOCK, each state and coefficient a
# row of LANE_BLOCK values in an array of its own. What LLVM needs to vectorise the loop over
# a block's lanes (found by trying): a row stride it knows (with the stride of an (L, 9)
# array, a run-time number, it would have to check every row against every other and keeps
# the loop scalar), arrays it can check for overlap once each (slices of one work array are
# not), and a trip count it does not know (a constant 8 gets the loop unrolled instead).
# 8 measured fastest (4 and 16 slower).
LANE_BLOCK = 8


@njit(cache=True)
def lanes_scratch() -> tuple[np.ndarray, ...]:
    """Work space for :func:`rk4_lanes` (any number of lanes): a block's states, coefficients,
    commands, steps (each lane's in each state's row), the four stages, the stage's state and
    the steps over 6 (arrays of their own, not slices of one: LLVM then checks their overlap
    once per loop and vectorises it)."""
    B = LANE_BLOCK
    # (zeros: the lanes of a block past its last are stepped as zeros, never as leftovers
    # that might be subnormal numbers, which cost a microcode assist each)
    return (np.zeros(N_STATES * B), np.zeros(N_COEFFS * B), np.zeros(B), np.zeros(N_STATES * B),
            np.zeros(N_STATES * B), np.zeros(N_STATES * B), np.zeros(N_STATES * B),
            np.zeros(N_STATES * B), np.zeros(N_STATES * B), np.zeros(N_STATES * B))


@njit(cache=True, inline='always', error_model='numpy')
def _rhs_block(x: np.ndarray, vcmd: np.ndarray, c: np.ndarray, out: np.ndarray, n: int,
               lag: bool, orifice: bool, fx: int, polytropic: bool, exact: bool) -> None:
    """Time derivatives of lanes 0..n-1 of a block (state i of lane j at x[i * LANE_BLOCK + j],
    coefficient k at c[k * LANE_BLOCK + j]) under the (saturated) commands ``vcmd`` [V].

    Every effect's term is computed and kept or dropped by a select, in the order of the
    paper's terms: the loop has no branch, a dropped term changes no bit, and with constant
    flags the compiler leaves it out. ``exact`` (the paper's model, a constant of its body):
    its terms divided as ever, to the last bit; else multiplied by the coefficients'
    reciprocals, the chambers' divisions (volume, bulk modulus) one: a few ulp apart, a
    quarter of the divisions."""
    B = LANE_BLOCK
    spool = (fx & FX_SPOOL) != 0
    overlap, cavitation = (fx & FX_OVERLAP) != 0, (fx & FX_CAVITATION) != 0
    leak, relief = (fx & FX_VALVE_LEAK) != 0, (fx & FX_RELIEF) != 0
    piston_leak, air = (fx & FX_PISTON_LEAK) != 0, (fx & FX_AIR) != 0
    friction, sensors = (fx & FX_FRICTION) != 0, (fx & FX_SENSORS) != 0
    for j in range(n):
        xp, vp, p1_state, p2_state = x[j], x[B + j], x[2 * B + j], x[3 * B + j]
        veff, rate = x[4 * B + j], x[5 * B + j]
        vin = veff if (lag or spool) else vcmd[j]
        d = abs(vin) - c[_OVL * B + j]
        vin = (0.0 if d <= 0.0 else (d if vin > 0.0 else -d)) if overlap else vin
        pvap = c[_PVAP * B + j]
        # (the flows see no pressure below the vapour level)
        p1 = max(p1_state, pvap) if cavitation else p1_state
        p2 = max(p2_state, pvap) if cavitation else p2_state
        gamma, kv, ps, pt = c[_GAMMA * B + j], c[_KV * B + j], c[_PS * B + j], c[_PT * B + j]
        u = vin if vp >= 0.0 else gamma * vin
        q1 = kv * u
        q2 = kv * u / gamma if exact else kv * u * c[_INV_GAMMA * B + j]
        # The metering edges in use: supply to chamber 1 and chamber 2 to tank, or the other
        # two (chosen before the square roots, so that each edge's is taken once).
        opening = vin >= 0.0
        f1 = _edge(c, j, ps - p1 if opening else p1 - pt, opening, _LAM1S, _LAM1T, _TURB1S,
                   _TURB1T)
        f2 = _edge(c, j, p2 - pt if opening else ps - p2, opening, _LAM2T, _LAM2S, _TURB2T,
                   _TURB2S)
        q1 = q1 * f1 if orifice else q1
        q2 = q2 * f2 if orifice else q2
        a1, a2, ks = c[_A1 * B + j], c[_A2 * B + j], c[_KS * B + j]
        force = p1 * a1 - p2 * a2 - c[_C * B + j] * vp - ks * xp
        kil = c[_KIL * B + j]  # into each chamber from supply, out of it to tank
        q1 = q1 + kil * ((ps - p1) - (p1 - pt)) if leak else q1
        q2 = q2 - kil * ((ps - p2) - (p2 - pt)) if leak else q2
        prel, krel = c[_PREL * B + j], c[_KREL * B + j]
        q1 = q1 - krel * (p1 - prel) if relief and p1 > prel else q1
        q2 = q2 + krel * (p2 - prel) if relief and p2 > prel else q2
        q_lp = c[_CLP * B + j] * (p1 - p2)
        q1 = q1 - q_lp if piston_leak else q1
        q2 = q2 - q_lp if piston_leak else q2
        ff = _friction(vp, c[_FC * B + j], c[_FS * B + j], c[_INV_VS * B + j],
                       c[_INV_VEPS * B + j])
        force = force - ff if friction else force
        out[j] = vp
        v1, v2 = c[_V01 * B + j] + a1 * xp, c[_V02 * B + j] - a2 * xp
        beta = c[_BETA * B + j]
        out[B + j] = force / c[_M * B + j] if exact else force * c[_INV_M * B + j]
        # beta_i = num_i / den_i (entrained air) or beta; d_i = num_i / (den_i v_i) q_i,
        # both from the one reciprocal 1 / (den_1 v_1 den_2 v_2) (exact: as the paper divides)
        fraction, npoly = c[_AIR * B + j], c[_NPOLY * B + j]
        num1 = _bulk_numerator(beta, p1, fraction, npoly, polytropic) if air else beta
        num2 = _bulk_numerator(beta, p2, fraction, npoly, polytropic) if air else beta
        g1 = _bulk_denominator(beta, p1, fraction, npoly, polytropic) * v1 if air else v1
        g2 = _bulk_denominator(beta, p2, fraction, npoly, polytropic) * v2 if air else v2
        inv = 1.0 / (g1 * g2)
        d1 = beta / v1 * (q1 - a1 * vp) if exact else num1 * (q1 - a1 * vp) * (g2 * inv)
        d2 = beta / v2 * (a2 * vp - q2) if exact else num2 * (a2 * vp - q2) * (g1 * inv)
        # (held at the vapour level, not integrated through it)
        out[2 * B + j] = 0.0 if cavitation and p1_state <= pvap and d1 < 0.0 else d1
        out[3 * B + j] = 0.0 if cavitation and p2_state <= pvap and d2 < 0.0 else d2
        wn = c[_WN * B + j]
        lagged = c[_WV * B + j] * (vcmd[j] - veff) if lag else 0.0
        out[4 * B + j] = rate if spool else lagged
        out[5 * B + j] = wn * (wn * (vcmd[j] - veff) - 2.0 * c[_ZETA * B + j] * rate) \
            if spool else 0.0
        wp = c[_WP * B + j]
        out[6 * B + j] = c[_WF * B + j] * (ks * xp - x[6 * B + j]) if sensors else 0.0
        out[7 * B + j] = wp * (p1_state - x[7 * B + j]) if sensors else 0.0
        out[8 * B + j] = wp * (p2_state - x[8 * B + j]) if sensors else 0.0


@njit(cache=True, error_model='numpy')
def plant_rhs(x: np.ndarray, vcmd: float, c: np.ndarray, lag: bool, orifice: bool,
              out: np.ndarray, fx: int = 0) -> None:
    """Time derivative of the plant state ``x`` under the (saturated) command ``vcmd`` [V]: the
    integrator's own right-hand side (:func:`_rhs_block`) for one lane, for references such as
    solve_ivp. ``fx`` = 0 is the paper's model exactly."""
    B = LANE_BLOCK
    xb, cb, ob = np.zeros(N_STATES * B), np.zeros(N_COEFFS * B), np.zeros(N_STATES * B)
    xb[::B], cb[::B] = x[:N_STATES], c[:N_COEFFS]
    _rhs_block(xb, np.full(B, vcmd), cb, ob, 1, lag, orifice, fx, True,
               fx == 0 and not lag and not orifice)
    out[:N_STATES] = ob[::B]


# The columns of the lanes' settings (:func:`rk4_lanes`): integers, then floats.
LANE_LAG, LANE_ORIFICE, LANE_STEPS, LANE_FX = range(4)
LANE_DT, LANE_STROKE = range(2)


@njit(cache=True)
def lane_settings(lag: bool, orifice: bool, dt: float, steps: int, stroke_m: float, fx: int,
                  lanes: int) -> tuple[np.ndarray, np.ndarray]:
    """The settings ``ints`` and ``floats`` of :func:`rk4_lanes` for ``lanes`` lanes alike."""
    ints = np.empty((lanes, 4), dtype=np.int64)
    ints[:, LANE_LAG], ints[:, LANE_ORIFICE] = int(lag), int(orifice)
    ints[:, LANE_STEPS], ints[:, LANE_FX] = steps, fx
    floats = np.empty((lanes, 2))
    floats[:, LANE_DT], floats[:, LANE_STROKE] = dt, stroke_m
    return ints, floats


# (Without the runtime, as the batched twin's samples are, and for the same reason: with NRT
# each call took and dropped 17 atomic references to its arguments (gdb on NRT_incref); see
# ehs_episodes.twin_batch._samples.)
@njit_no_runtime(cache=True, error_model='numpy')
def rk4_lanes(x: np.ndarray, vcmd: np.ndarray, c: np.ndarray, ints: np.ndarray,
              floats: np.ndarray, ok: np.ndarray, scratch: tuple[np.ndarray, ...]) -> None:
    """Advance each lane j of ``x`` (L, N_STATES) in place by ``ints[0, LANE_STEPS]`` classical
    RK4 steps of ``floats[j, LANE_DT]`` [s] at the constant command ``vcmd[j]`` [V], with lane
    j's coefficients ``c[j]``; the lag, orifice and effect flags and the step count (columns
    LANE_* of ``ints``) must be the same in every lane (ValueError if not).

    ``ok[j]`` becomes False if lane j's piston left +/- ``floats[j, LANE_STROKE]`` or a pressure
    stopped being finite. ``scratch`` is :func:`lanes_scratch`. Each lane's arithmetic is that
    of the lane run alone, operation for operation, so a lane's result never depends on the
    other lanes. The lanes go in blocks of LANE_BLOCK, stage by stage together, each stage one
    loop over the block's lanes with no branch in it (selects, and the exp and tanh of
    :mod:`.elementary`), which the compiler vectorises; for the paper's model the flags are
    compiled in as constants, so that no effect's term is computed. ``./ehs bench twin_rtf``
    measures it.
    """
    lanes = x.shape[0]
    for j in range(1, lanes):
        for col in (LANE_LAG, LANE_ORIFICE, LANE_STEPS, LANE_FX):
            if ints[j, col] != ints[0, col]:
                raise ValueError('rk4_lanes: every lane needs the same flags and step count')
    lag, orifice = ints[0, LANE_LAG] != 0, ints[0, LANE_ORIFICE] != 0
    steps, fx = ints[0, LANE_STEPS], ints[0, LANE_FX]
    polytropic = False
    if fx & FX_AIR:
        for j in range(lanes):
            polytropic |= c[j, _NPOLY] != 1.0
    B = LANE_BLOCK
    for first in range(0, lanes, B):
        n = min(B, lanes - first)
        xb, cb, vb, db = scratch[0], scratch[1], scratch[2], scratch[3]
        if n < B:  # (the lanes past n are stepped as numbers, never read: keep them zeros)
            xb[:], db[:] = 0.0, 0.0
        for j in range(n):
            for i in range(N_STATES):
                xb[i * B + j] = x[first + j, i]
                db[i * B + j] = floats[first + j, LANE_DT]
            for i in range(N_COEFFS):
                cb[i * B + j] = c[first + j, i]
            vb[j] = vcmd[first + j]
        # Constant flags compile to bodies of their own: the paper's model (divided as ever:
        # its bits stay), and the rest (the valve's lag or orifice, the rig's effects).
        if fx == 0 and not lag and not orifice:
            _lockstep(xb, vb, cb, db, steps, scratch, n, False, False, 0, False, True)
        elif polytropic:
            _lockstep(xb, vb, cb, db, steps, scratch, n, lag, orifice, fx, True, False)
        else:
            _lockstep(xb, vb, cb, db, steps, scratch, n, lag, orifice, fx, False, False)
        for j in range(n):
            for i in range(N_STATES):
                x[first + j, i] = xb[i * B + j]
    for j in range(lanes):
        if not lag and not (fx & FX_SPOOL):
            x[j, 4] = vcmd[j]
        ok[j] = (abs(x[j, 0]) < floats[j, LANE_STROKE] and math.isfinite(x[j, 2])
                 and math.isfinite(x[j, 3]))


@njit(cache=True, inline='always', error_model='numpy')
def _stage(y: np.ndarray, x: np.ndarray, h: np.ndarray, half: bool, k: np.ndarray,
           m: int) -> None:
    """y = x + h k (h halved for the middle stages) over states 0..m-1 of every lane of the
    block: one loop (``h`` holds each lane's step in each state's row), not one per state, as
    each loop over a block's few lanes pays its overlap checks and its remainder."""
    for t in range(m * LANE_BLOCK):
        y[t] = x[t] + (0.5 * h[t] if half else h[t]) * k[t]


@njit(cache=True, inline='always', error_model='numpy')
def _lockstep(x: np.ndarray, vcmd: np.ndarray, c: np.ndarray, dt: np.ndarray, steps: int,
              scratch: tuple[np.ndarray, ...], n: int, lag: bool, orifice: bool, fx: int,
              polytropic: bool, exact: bool) -> None:
    """``steps`` RK4 steps of lanes 0..n-1 of a block, stage by stage (all with these flags;
    inlined, so that constant flags compile to a body of their own)."""
    B = LANE_BLOCK
    k1, k2, k3, k4, y, sixth = (scratch[4], scratch[5], scratch[6], scratch[7], scratch[8],
                                scratch[9])
    # Without the spool and the sensors the last four states stand still: skip them.
    m = N_STATES if fx & (FX_SPOOL | FX_SENSORS) else 5
    for t in range(len(x)):  # (states beyond m are read only when their effect is on)
        y[t] = x[t]
    for t in range(m * B):
        sixth[t] = dt[t] / 6.0  # (once, not every step: the same number, a division saved)
    for _ in range(steps):
        _rhs_block(x, vcmd, c, k1, n, lag, orifice, fx, polytropic, exact)
        _stage(y, x, dt, True, k1, m)
        _rhs_block(y, vcmd, c, k2, n, lag, orifice, fx, polytropic, exact)
        _stage(y, x, dt, True, k2, m)
        _rhs_block(y, vcmd, c, k3, n, lag, orifice, fx, polytropic, exact)
        _stage(y, x, dt, False, k3, m)
        _rhs_block(y, vcmd, c, k4, n, lag, orifice, fx, polytropic, exact)
        for t in range(m * B):
            x[t] += sixth[t] * (k1[t] + 2.0 * k2[t] + 2.0 * k3[t] + k4[t])
        if fx:
            _constrain(x, c, fx, n)


@njit(cache=True, inline='always', error_model='numpy')
def _constrain(x: np.ndarray, c: np.ndarray, fx: int, n: int) -> None:
    """Hold a block's states on their limits: pressures at the vapour level, the spool at its
    stroke (its rate toward the stop zeroed)."""
    B = LANE_BLOCK
    cavitation, spool = (fx & FX_CAVITATION) != 0, (fx & FX_SPOOL) != 0
    for j in range(n):
        pvap, limit = c[_PVAP * B + j], c[_VLIM * B + j]
        p1, p2 = x[2 * B + j], x[3 * B + j]
        x[2 * B + j] = pvap if cavitation and p1 < pvap else p1
        x[3 * B + j] = pvap if cavitation and p2 < pvap else p2
        pos, rate = x[4 * B + j], x[5 * B + j]
        x[5 * B + j] = (min(rate, 0.0) if pos > limit else
                        (max(rate, 0.0) if pos < -limit else rate)) if spool else rate
        x[4 * B + j] = (limit if pos > limit else (-limit if pos < -limit else pos)) \
            if spool else pos


@njit(cache=True)
def rk4_advance(x: np.ndarray, vcmd: float, c: np.ndarray, lag: bool, orifice: bool,
                dt: float, steps: int, stroke_m: float, fx: int = 0) -> bool:
    """Advance ``x`` in place by ``steps`` classical RK4 steps of ``dt`` [s] at constant command
    (:func:`rk4_lanes` with one lane).

    Returns False if the piston left +/- ``stroke_m`` or a pressure stopped being finite.
    """
    ints, floats = lane_settings(lag, orifice, dt, steps, stroke_m, fx, 1)
    ok = np.ones(1, dtype=np.bool_)
    rk4_lanes(x.reshape((1, N_STATES)), np.full(1, vcmd), c.reshape((1, c.shape[0])), ints,
              floats, ok, lanes_scratch())
    return bool(ok[0])


class Integrator(NamedTuple):
    """How the compiled kernels integrate one plant over a period (one record, not nine
    arguments; numba takes it as a tuple)."""

    lag: bool                # first-order valve lag
    orifice: bool            # orifice flow law
    dt_s: float              # RK4 step [s]
    steps: int               # RK4 steps a period
    stroke_m: float          # the piston's stroke: leaving +/- it ends the run [m]
    effects: int             # FX_* bits of the rig effects on
    voltage_limit_v: float   # the valve's command limit [V]


def integrator_of(p: PlantParameters, s: SimulationSettings,
                  e: RigEffects = PAPER) -> Integrator:
    """The plant's :class:`Integrator` at the settings' period and step."""
    steps = s.substeps()
    return Integrator(bool(s.valve_lag), bool(s.orifice_valve), float(s.period_s / steps),
                      int(steps), float(p.stroke_m), int(effect_flags(e)),
                      float(s.voltage_limit_v))


def rest_state(p: PlantParameters, s: SimulationSettings, force_n: float) -> np.ndarray:
    """The rig at rest holding ``force_n``: xp = F/ks, vp = 0, P1*A1 - P2*A2 = F, P2 given;
    the valve at 0 V and the sensors reading the rest values."""
    p1, p2 = operating_pressures(p, s, force_n)
    return np.array([force_n / p.spring_stiffness_n_per_m, 0.0, p1, p2, 0.0, 0.0, force_n, p1,
                     p2])



@njit(cache=True, inline='always')
def sensor_outputs(x: np.ndarray, c: np.ndarray, fx: int, out: np.ndarray) -> None:
    """The noise-free readings (F [N], P1 [Pa], P2 [Pa]) of state ``x`` into ``out[0:3]``:
    the sensor states with sensor dynamics, else the true values (what ``measure`` reads)."""
    if fx & FX_SENSORS:
        out[0], out[1], out[2] = x[6], x[7], x[8]
    else:
        out[0], out[1], out[2] = c[_KS] * x[0], x[2], x[3]


@njit(cache=True, inline='always')
def true_forces(x: np.ndarray, c: np.ndarray) -> tuple[float, float, float]:
    """Noise-free (x1 = ks xp [N], x2 = ks vp [N/s], x3 = P1 A1 - P2 A2 [N]) of state ``x``."""
    return c[_KS] * x[0], c[_KS] * x[1], x[2] * c[_A1] - x[3] * c[_A2]


@njit(cache=True)
def simulate_commands(x0: np.ndarray, volts: np.ndarray, c: np.ndarray, integ: Integrator,
                      out: np.ndarray, readings: np.ndarray, nudge_samples: int = 0,
                      nudge_gain: float = 0.0) -> int:
    """Run the plant from ``x0`` under a recorded command, sample by sample, as the simulator
    does: ``out[k]`` gets the readings of sample k, then ``volts[k]`` (saturated at +/-
    ``integ.voltage_limit_v``) is held for one period of ``integ.steps`` RK4 steps.

    For the first ``nudge_samples`` samples the recorded ``readings`` (N, 3) pull the state
    toward them (position and both pressures, true and sensed, by ``nudge_gain`` of each
    reading's error per sample): the actuator integrates its command, so errors of the start
    state in position and in the pressures' common level would otherwise never die away.
    Returns the number of samples simulated: ``len(volts)``, or fewer if the piston left its
    stroke or a state diverged (the rows after it are left as they were).
    (:func:`simulate_lanes` with one lane.)
    """
    n = len(volts)
    done = simulate_lanes(x0.reshape((1, N_STATES)), c.reshape((1, c.shape[0])),
                          np.zeros(1, dtype=np.int64), np.full(1, n, dtype=np.int64), volts,
                          readings, integ, nudge_samples, nudge_gain,
                          out.reshape((1, out.shape[0], out.shape[1])),
                          np.zeros(1, dtype=np.int64))
    return int(done[0])


@njit(cache=True)
def simulate_lanes(x0s: np.ndarray, c: np.ndarray, starts: np.ndarray, lengths: np.ndarray,
                   volts: np.ndarray, readings: np.ndarray, integ: Integrator,
                   nudge_samples: int, nudge_gain: float, out: np.ndarray,
                   out_of: np.ndarray) -> np.ndarray:
    """:func:`simulate_commands` for many runs at once, advanced together by
    :func:`rk4_lanes` (each lane's bits those of the lane alone): lane i starts from
    ``x0s[i]`` with coefficients ``c[i]`` at sample ``starts[i]`` of ``volts`` and
    ``readings`` and runs ``lengths[i]`` samples into ``out[out_of[i], starts[i]:...]``
    (``out`` is (R, N, 3): R results, such as one per parameter set). Returns the samples
    each lane simulated (fewer than its length if it left the stroke or diverged)."""
    lanes = x0s.shape[0]
    x = x0s.copy()
    fx = integ.effects
    limit_v = integ.voltage_limit_v
    sensors = (fx & FX_SENSORS) != 0
    ints, floats = lane_settings(integ.lag, integ.orifice, integ.dt_s, integ.steps,
                                 integ.stroke_m, fx, lanes)
    ok = np.ones(lanes, dtype=np.bool_)
    live = np.ones(lanes, dtype=np.bool_)
    v = np.zeros(lanes)
    done = lengths.copy()
    scratch = lanes_scratch()
    for k in range(lengths.max() if lanes else 0):
        for i in range(lanes):
            if not live[i] or k >= lengths[i]:
                v[i] = 0.0  # (stepped with the others, never read again)
                continue
            a = starts[i] + k
            row = out[out_of[i], a]
            sensor_outputs(x[i], c[i], fx, row)
            if k < nudge_samples:
                ef = nudge_gain * (readings[a, 0] - row[0])
                e1 = nudge_gain * (readings[a, 1] - row[1])
                e2 = nudge_gain * (readings[a, 2] - row[2])
                x[i, 0] += ef / c[i, _KS]
                x[i, 2] += e1
                x[i, 3] += e2
                if sensors:
                    x[i, 6] += ef
                    x[i, 7] += e1
                    x[i, 8] += e2
            vi = volts[a]
            if not math.isfinite(vi):
                vi = 0.0
            v[i] = min(max(vi, -limit_v), limit_v)
        rk4_lanes(x, v, c, ints, floats, ok, scratch)
        for i in range(lanes):
            if live[i] and k < lengths[i] and not ok[i]:
                done[i], live[i] = k + 1, False
    return done
