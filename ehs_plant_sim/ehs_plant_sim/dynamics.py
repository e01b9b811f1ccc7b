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

from ehs_common.parameters import PlantParameters, SimulationSettings
from ehs_plant_sim.rig_effects import PAPER, RigEffects

# Indices into the packed coefficient vector handed to the compiled kernels.
(_BETA, _C, _A1, _A2, _V01, _V02, _M, _KV, _KS, _GAMMA, _PS, _PT, _DPR, _WV,
 _DPR1S, _DPR1T, _DPR2S, _DPR2T, _WN, _ZETA, _VLIM, _OVL, _KIL, _PVAP, _PREL, _KREL, _AIR,
 _NPOLY, _CLP, _FC, _FS, _VS, _VEPS, _WF, _WP) = range(35)
N_COEFFS = 35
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
    """The plant, valve and rig-effect coefficients as one float64 vector for the kernels."""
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
def effective_bulk_modulus(beta_oil_pa: float, p_gauge_pa: float, air_fraction: float,
                           n: float) -> float:
    """Bulk modulus of oil with entrained air at a gauge pressure [Pa].

    The usual mixture law (Merritt; the isothermal liquid of Simscape): beta = beta_oil
    (1 + a r) / (1 + a r beta_oil / (n p)), r = (p0 / p)^(1/n), p absolute, a the air fraction
    at p0 = one atmosphere.
    """
    p = max(p_gauge_pa + ATMOSPHERE_PA, 1.0e3)
    # (isothermal air, the default: pow(x, 1) is x exactly, and a pow costs as much as the
    # rest of the right-hand side; the result is the same to the last bit)
    r = ATMOSPHERE_PA / p if n == 1.0 else math.pow(ATMOSPHERE_PA / p, 1.0 / n)
    return beta_oil_pa * (1.0 + air_fraction * r) / (1.0 + air_fraction * r * beta_oil_pa
                                                      / (n * p))


@njit(cache=True)
def friction_force_n(vp: float, c: np.ndarray) -> float:
    """Coulomb + Stribeck friction at piston velocity ``vp`` [N], smooth through v = 0."""
    level = c[_FC] + (c[_FS] - c[_FC]) * math.exp(-(vp / c[_VS]) ** 2)
    return float(level * math.tanh(vp / c[_VEPS]))


@njit(cache=True, inline='always')
def plant_rhs(x: np.ndarray, vcmd: float, c: np.ndarray, lag: bool, orifice: bool,
              out: np.ndarray, fx: int = 0) -> None:
    """Time derivative of the plant state ``x`` under the (saturated) command ``vcmd`` [V].

    ``fx`` = 0 is the paper's model exactly (the terms of the effects are not even computed).
    """
    xp, vp, p1, p2, veff = x[0], x[1], x[2], x[3], x[4]
    spool = (fx & FX_SPOOL) != 0
    vin = veff if (lag or spool) else vcmd
    if fx & FX_OVERLAP:
        d = abs(vin) - c[_OVL]
        vin = 0.0 if d <= 0.0 else (d if vin > 0.0 else -d)
    if fx & FX_CAVITATION:  # the flows see no pressure below the vapour level
        p1 = max(p1, c[_PVAP])
        p2 = max(p2, c[_PVAP])
    u = vin if vp >= 0.0 else c[_GAMMA] * vin
    q1 = c[_KV] * u
    q2 = c[_KV] * u / c[_GAMMA]
    if orifice:
        if vin >= 0.0:
            q1 *= _orifice_factor(c[_PS] - p1, c[_DPR1S])
            q2 *= _orifice_factor(p2 - c[_PT], c[_DPR2T])
        else:
            q1 *= _orifice_factor(p1 - c[_PT], c[_DPR1T])
            q2 *= _orifice_factor(c[_PS] - p2, c[_DPR2S])
    force = p1 * c[_A1] - p2 * c[_A2] - c[_C] * vp - c[_KS] * xp
    beta1 = beta2 = c[_BETA]
    if fx:
        if fx & FX_VALVE_LEAK:  # into each chamber from supply, out of it to tank
            q1 += c[_KIL] * ((c[_PS] - p1) - (p1 - c[_PT]))
            q2 -= c[_KIL] * ((c[_PS] - p2) - (p2 - c[_PT]))
        if fx & FX_RELIEF:
            if p1 > c[_PREL]:
                q1 -= c[_KREL] * (p1 - c[_PREL])
            if p2 > c[_PREL]:
                q2 += c[_KREL] * (p2 - c[_PREL])
        if fx & FX_PISTON_LEAK:
            q_lp = c[_CLP] * (p1 - p2)
            q1 -= q_lp
            q2 -= q_lp
        if fx & FX_AIR:
            beta1 = effective_bulk_modulus(c[_BETA], p1, c[_AIR], c[_NPOLY])
            beta2 = effective_bulk_modulus(c[_BETA], p2, c[_AIR], c[_NPOLY])
        if fx & FX_FRICTION:
            force -= friction_force_n(vp, c)
    out[0] = vp
    out[1] = force / c[_M]
    out[2] = beta1 / (c[_V01] + c[_A1] * xp) * (q1 - c[_A1] * vp)
    out[3] = beta2 / (c[_V02] - c[_A2] * xp) * (c[_A2] * vp - q2)
    if spool:
        out[4] = x[5]
        out[5] = c[_WN] * (c[_WN] * (vcmd - veff) - 2.0 * c[_ZETA] * x[5])
    else:
        out[4] = c[_WV] * (vcmd - veff) if lag else 0.0
        out[5] = 0.0
    if fx & FX_CAVITATION:  # held at the vapour level, not integrated through it
        if x[2] <= c[_PVAP] and out[2] < 0.0:
            out[2] = 0.0
        if x[3] <= c[_PVAP] and out[3] < 0.0:
            out[3] = 0.0
    if fx & FX_SENSORS:
        out[6] = c[_WF] * (c[_KS] * xp - x[6])
        out[7] = c[_WP] * (x[2] - x[7])
        out[8] = c[_WP] * (x[3] - x[8])
    else:
        out[6] = out[7] = out[8] = 0.0


@njit(cache=True, inline='always')
def _constrain(x: np.ndarray, c: np.ndarray, fx: int) -> None:
    """Hold the states on their limits: pressures at the vapour level, the spool at its stroke."""
    if fx & FX_CAVITATION:
        if x[2] < c[_PVAP]:
            x[2] = c[_PVAP]
        if x[3] < c[_PVAP]:
            x[3] = c[_PVAP]
    if fx & FX_SPOOL:
        if x[4] > c[_VLIM]:
            x[4] = c[_VLIM]
            x[5] = min(x[5], 0.0)
        elif x[4] < -c[_VLIM]:
            x[4] = -c[_VLIM]
            x[5] = max(x[5], 0.0)


# The columns of the lanes' settings (:func:`rk4_lanes`): integers, then floats.
LANE_LAG, LANE_ORIFICE, LANE_STEPS, LANE_FX = range(4)
LANE_DT, LANE_STROKE = range(2)


@njit(cache=True)
def rk4_lanes(x: np.ndarray, vcmd: np.ndarray, c: np.ndarray, ints: np.ndarray,
              floats: np.ndarray, ok: np.ndarray, scratch: np.ndarray) -> None:
    """Advance each lane j of ``x`` (L, N_STATES) in place by ``ints[0, LANE_STEPS]`` classical
    RK4 steps of ``floats[j, LANE_DT]`` [s] at the constant command ``vcmd[j]`` [V], with lane
    j's coefficients ``c[j]``; the lag, orifice and effect flags and the step count (columns
    LANE_* of ``ints``) must be the same in every lane (ValueError if not).

    ``ok[j]`` becomes False if lane j's piston left +/- ``floats[j, LANE_STROKE]`` or a pressure
    stopped being finite. ``scratch`` is (5, L, N_STATES) of work space. Each lane's arithmetic
    is that of the lane run alone, operation for operation, so a lane's result never depends on
    the other lanes. The lanes go stage by stage together, so the CPU overlaps (and the
    compiler vectorises) their independent chains of divisions; for the paper's model the flags
    are compiled in as constants, so that no effect's branch stands in the way. Measured for
    the paper's plant: 26 ns a step and lane with 8 lanes, 70 ns with one, ~150 ns with the
    flags at run time. (With the rig's effects on, their branches and libm calls keep the lanes
    apart: ~260-300 ns a step either way.)
    """
    lanes = x.shape[0]
    for j in range(1, lanes):
        for col in (LANE_LAG, LANE_ORIFICE, LANE_STEPS, LANE_FX):
            if ints[j, col] != ints[0, col]:
                raise ValueError('rk4_lanes: every lane needs the same flags and step count')
    lag, orifice = ints[0, LANE_LAG] != 0, ints[0, LANE_ORIFICE] != 0
    steps, fx = ints[0, LANE_STEPS], ints[0, LANE_FX]
    if fx == 0 and not lag and not orifice:  # the paper's model, compiled with them as constants
        _lockstep(x, vcmd, c, floats, steps, scratch, False, False, 0)
    else:
        _lockstep(x, vcmd, c, floats, steps, scratch, lag, orifice, fx)
    for j in range(lanes):
        if not lag and not (fx & FX_SPOOL):
            x[j, 4] = vcmd[j]
        ok[j] = (abs(x[j, 0]) < floats[j, LANE_STROKE] and math.isfinite(x[j, 2])
                 and math.isfinite(x[j, 3]))


@njit(cache=True, inline='always')
def _lockstep(x: np.ndarray, vcmd: np.ndarray, c: np.ndarray, floats: np.ndarray, steps: int,
              scratch: np.ndarray, lag: bool, orifice: bool, fx: int) -> None:
    """``steps`` RK4 steps of every lane of ``x``, stage by stage across the lanes (all with
    these flags; inlined, so that constant flags compile to a body of their own)."""
    lanes = x.shape[0]
    k1, k2, k3, k4, y = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4]
    # Without the spool and the sensors the last four states stand still: skip them.
    n = N_STATES if fx & (FX_SPOOL | FX_SENSORS) else 5
    for j in range(lanes):
        y[j, :] = x[j]  # (states beyond n are read only when their effect is on)
    for _ in range(steps):
        for j in range(lanes):
            plant_rhs(x[j], vcmd[j], c[j], lag, orifice, k1[j], fx)
        for j in range(lanes):
            h2 = 0.5 * floats[j, LANE_DT]
            for i in range(n):
                y[j, i] = x[j, i] + h2 * k1[j, i]
        for j in range(lanes):
            plant_rhs(y[j], vcmd[j], c[j], lag, orifice, k2[j], fx)
        for j in range(lanes):
            h2 = 0.5 * floats[j, LANE_DT]
            for i in range(n):
                y[j, i] = x[j, i] + h2 * k2[j, i]
        for j in range(lanes):
            plant_rhs(y[j], vcmd[j], c[j], lag, orifice, k3[j], fx)
        for j in range(lanes):
            dt = floats[j, LANE_DT]
            for i in range(n):
                y[j, i] = x[j, i] + dt * k3[j, i]
        for j in range(lanes):
            plant_rhs(y[j], vcmd[j], c[j], lag, orifice, k4[j], fx)
        for j in range(lanes):
            dt = floats[j, LANE_DT]
            for i in range(n):
                x[j, i] += dt / 6.0 * (k1[j, i] + 2.0 * k2[j, i] + 2.0 * k3[j, i] + k4[j, i])
            if fx:
                _constrain(x[j], c[j], fx)


@njit(cache=True)
def rk4_advance(x: np.ndarray, vcmd: float, c: np.ndarray, lag: bool, orifice: bool,
                dt: float, steps: int, stroke_m: float, fx: int = 0) -> bool:
    """Advance ``x`` in place by ``steps`` classical RK4 steps of ``dt`` [s] at constant command
    (:func:`rk4_lanes` with one lane).

    Returns False if the piston left +/- ``stroke_m`` or a pressure stopped being finite.
    """
    ints = np.empty((1, 4), dtype=np.int64)
    ints[0, LANE_LAG], ints[0, LANE_ORIFICE] = int(lag), int(orifice)
    ints[0, LANE_STEPS], ints[0, LANE_FX] = steps, fx
    floats = np.empty((1, 2))
    floats[0, LANE_DT], floats[0, LANE_STROKE] = dt, stroke_m
    ok = np.ones(1, dtype=np.bool_)
    rk4_lanes(x.reshape((1, N_STATES)), np.full(1, vcmd), c.reshape((1, c.shape[0])), ints,
              floats, ok, np.empty((5, 1, N_STATES)))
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



@njit(cache=True)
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
    """
    x = x0.copy()
    fx = integ.effects
    limit_v = integ.voltage_limit_v
    sensors = (fx & FX_SENSORS) != 0
    for k in range(len(volts)):
        row = out[k]
        sensor_outputs(x, c, fx, row)
        if k < nudge_samples:
            ef = nudge_gain * (readings[k, 0] - row[0])
            e1 = nudge_gain * (readings[k, 1] - row[1])
            e2 = nudge_gain * (readings[k, 2] - row[2])
            x[0] += ef / c[_KS]
            x[2] += e1
            x[3] += e2
            if sensors:
                x[6] += ef
                x[7] += e1
                x[8] += e2
        v = volts[k]
        if not math.isfinite(v):
            v = 0.0
        v = min(max(v, -limit_v), limit_v)
        if not rk4_advance(x, v, c, integ.lag, integ.orifice, integ.dt_s, integ.steps,
                           integ.stroke_m, fx):
            return k + 1
    return len(volts)
