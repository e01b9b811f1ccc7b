"""The rig effects against independent solutions: closed forms, and solve_ivp (DOP853 at rtol
1e-10 on the whole rig model, Radau on the held chambers) on the model written out again here
from its equations."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from ehs_common.parameters import PlantParameters, SimulationSettings
from ehs_plant_sim import dynamics as dyn
from ehs_plant_sim.rig_effects import PAPER, RIG, RIG_SIMULATION, RigEffects, profile_defaults
from ehs_plant_sim.simulator import PlantFault, PlantSimulator, SensorNoise

P = PlantParameters()
QUIET = dataclasses.replace(RIG_SIMULATION, noise=False)


def _rhs(x: np.ndarray, v: float, e: RigEffects, s: SimulationSettings = QUIET) -> np.ndarray:
    """The kernel's derivative (lag off, orifice as ``s`` says)."""
    out = np.empty(dyn.N_STATES)
    dyn.plant_rhs(x, v, dyn.pack_coefficients(P, s, e), s.valve_lag, s.orifice_valve, out,
                  dyn.effect_flags(e))
    return out


def _only(**switches: bool) -> RigEffects:
    return dataclasses.replace(PAPER, **switches)


def test_orifice_flow_is_the_orifice_formula_and_kv_at_the_operating_point() -> None:
    """Q through the metering edge in use = Kv V sqrt(dp / dp at 1000 N): the same small-signal
    gain as the paper's linear valve at 1000 N, sqrt(dp)-scaled away from it."""
    e = _only(orifice_at_operating_point=True)
    paper = dataclasses.replace(QUIET, orifice_valve=False)
    p1op, p2op = dyn.operating_pressures(P, QUIET, 1000.0)
    ps, pt = QUIET.supply_pressure_pa, QUIET.tank_pressure_pa
    kv, beta = P.valve_flow_gain_m3_per_s_v, P.bulk_modulus_pa
    for force, volts in ((1000.0, 0.5), (1000.0, -0.5), (3000.0, 2.0), (-200.0, -3.0),
                         (200.0, 7.0)):
        p1, p2 = dyn.operating_pressures(P, QUIET, force)
        x = dyn.rest_state(P, QUIET, force)
        x[0] = 0.0  # piston at mid-stroke: the volumes are V01, V02
        x[4] = volts
        q1 = _rhs(x, volts, e)[2] * P.volume_head_m3 / beta
        q2 = -_rhs(x, volts, e)[3] * P.volume_rod_m3 / beta
        drop1, drop1_op = (ps - p1, ps - p1op) if volts > 0 else (p1 - pt, p1op - pt)
        drop2, drop2_op = (p2 - pt, p2op - pt) if volts > 0 else (ps - p2, ps - p2op)
        assert q1 == pytest.approx(kv * volts * math.sqrt(drop1 / drop1_op), rel=1e-12)
        assert q2 == pytest.approx(kv * volts / P.area_ratio * math.sqrt(drop2 / drop2_op),
                                   rel=1e-12)
        linear = _rhs(x, volts, PAPER, paper)[2] * P.volume_head_m3 / beta
        if force == 1000.0:
            assert q1 == pytest.approx(linear, rel=1e-12)  # the models agree at 1000 N
        else:
            assert abs(q1 / linear - 1.0) > 0.05  # and part away from it


def test_spool_step_response_is_the_second_order_one() -> None:
    e = _only(spool_dynamics=True)
    c = dyn.pack_coefficients(P, QUIET, e)
    wn, zeta = 2 * math.pi * e.spool_natural_frequency_hz, e.spool_damping
    wd = wn * math.sqrt(1 - zeta ** 2)
    x = dyn.rest_state(P, QUIET, 0.0)
    dt, step = 1e-5, 2.0
    for k in range(1, 301):
        dyn.rk4_advance(x, step, c, False, True, dt, 1, P.stroke_m, dyn.effect_flags(e))
        t = k * dt
        want = step * (1 - math.exp(-zeta * wn * t) * (math.cos(wd * t) + zeta
                                                         / math.sqrt(1 - zeta ** 2)
                                                         * math.sin(wd * t)))
        assert x[4] == pytest.approx(want, abs=1e-9 * step)
    # Its stroke: a command beyond it leaves the spool at its end, not past it.
    for _ in range(2000):
        dyn.rk4_advance(x, 1e3, c, False, True, dt, 1, P.stroke_m, dyn.effect_flags(e))
        assert x[4] <= QUIET.voltage_limit_v
    assert x[4] == QUIET.voltage_limit_v


def _held_piston_pressures(e: RigEffects, p1: float, p2: float, t_end: float) -> np.ndarray:
    """P1, P2 with the piston held at mid-stroke and 0 V, through the kernel's derivative."""
    def f(_t: float, y: np.ndarray) -> np.ndarray:
        x = dyn.rest_state(P, QUIET, 0.0)
        x[0], x[2], x[3] = 0.0, y[0], y[1]
        d = _rhs(x, 0.0, e)
        return d[2:4]
    sol = solve_ivp(f, (0.0, t_end), [p1, p2], method='Radau', rtol=1e-10, atol=1e-3)
    assert sol.success
    return sol.y[:, -1]


def test_leak_down_across_the_piston_is_the_closed_form() -> None:
    """Held piston: P1 - P2 decays with tau = 1 / (C beta (1/V1 + 1/V2)), V1 P1 + V2 P2 stays."""
    e = _only(piston_leakage=True)
    v1, v2, beta = P.volume_head_m3, P.volume_rod_m3, P.bulk_modulus_pa
    tau = 1.0 / (e.piston_leakage_m3_per_s_pa * beta * (1 / v1 + 1 / v2))
    p1, p2 = 4e6, 1e6
    for t in (0.5 * tau, tau, 3 * tau):
        q1, q2 = _held_piston_pressures(e, p1, p2, t)
        assert q1 - q2 == pytest.approx((p1 - p2) * math.exp(-t / tau), rel=1e-6)
        assert v1 * q1 + v2 * q2 == pytest.approx(v1 * p1 + v2 * p2, rel=1e-9)
    print(f'piston leak-down time constant {tau:.3f} s')


def test_valve_leakage_takes_a_closed_valve_to_mid_pressure() -> None:
    """Held piston, 0 V: each chamber leaks to (Ps + Pt) / 2 with tau = V / (2 K beta)."""
    e = _only(valve_leakage=True)
    mid = 0.5 * (QUIET.supply_pressure_pa + QUIET.tank_pressure_pa)
    k, beta = e.valve_leakage_m3_per_s_pa, P.bulk_modulus_pa
    t = 0.05
    q1, q2 = _held_piston_pressures(e, 1e6, 6e6, t)
    for got, start, v in ((q1, 1e6, P.volume_head_m3), (q2, 6e6, P.volume_rod_m3)):
        assert got == pytest.approx(mid + (start - mid) * math.exp(-2 * k * beta * t / v),
                                    rel=1e-6)


def test_entrained_air_softens_the_oil_at_low_pressure_only() -> None:
    beta, a = P.bulk_modulus_pa, RIG.air_fraction
    assert dyn.effective_bulk_modulus(beta, 1e9, a, 1.0) == pytest.approx(beta, rel=1e-3)
    # At atmospheric pressure the mixture law reduces to beta (1 + a) / (1 + a beta / p0).
    p0 = dyn.ATMOSPHERE_PA
    assert dyn.effective_bulk_modulus(beta, 0.0, a, 1.0) == pytest.approx(
        beta * (1 + a) / (1 + a * beta / p0), rel=1e-12)
    values = [dyn.effective_bulk_modulus(beta, p, a, 1.0) for p in (0.0, 1e5, 1e6, 7e6)]
    assert values == sorted(values) and values[0] < 0.1 * beta < values[-1]


def test_friction_is_stribeck_and_smooth_through_zero() -> None:
    c = dyn.pack_coefficients(P, QUIET, RIG)
    e = RIG
    assert dyn.friction_force_n(0.0, c) == 0.0
    for v in (1e-4, 2e-3, 5e-3, 0.02):
        stribeck = e.coulomb_friction_n + (e.static_friction_n - e.coulomb_friction_n) \
            * math.exp(-(v / e.stribeck_velocity_m_per_s) ** 2)
        assert dyn.friction_force_n(v, c) == pytest.approx(
            stribeck * math.tanh(v / e.friction_smoothing_m_per_s), rel=1e-12)
    # Breakaway: above Coulomb at low speed (the smoothing takes the peak below static).
    peak = max(dyn.friction_force_n(v, c) for v in np.linspace(1e-4, 0.02, 400))
    assert e.coulomb_friction_n + 0.6 * (e.static_friction_n - e.coulomb_friction_n) < peak
    assert dyn.friction_force_n(1.0, c) == pytest.approx(e.coulomb_friction_n, rel=1e-6)
    assert dyn.friction_force_n(-1.0, c) == pytest.approx(-e.coulomb_friction_n, rel=1e-6)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.one_of(st.floats(-10.0, 10.0), st.sampled_from([-1e3, 1e3, 0.0])),
                min_size=20, max_size=300))
def test_chamber_pressures_stay_between_vapour_and_relief(commands: list[float]) -> None:
    """Whatever the command, no pressure below the vapour level, none far above the relief."""
    sim = PlantSimulator(P, QUIET, RIG)
    sim.reset(0.0)
    # The relief's override: the most the valve can push into a chamber, through its slope.
    top = RIG.relief_pressure_pa + 2 * P.valve_flow_gain_m3_per_s_v * QUIET.voltage_limit_v \
        * P.area_ratio / RIG.relief_gain_m3_per_s_pa
    for v in commands:
        try:
            sim.advance(v)
        except PlantFault:
            break  # out of the stroke: a safety stop, checked elsewhere
        for p in sim.x[2:4]:
            assert RIG.vapour_pressure_pa <= p <= top


def reference_rig_rhs(e: RigEffects, s: SimulationSettings, vcmd: float):
    """The rig model written out again from its equations (dynamics.py's docstring)."""
    kv, gamma, ks = P.valve_flow_gain_m3_per_s_v, P.area_ratio, P.spring_stiffness_n_per_m
    a1, a2 = P.area_head_m2, P.area_rod_m2
    v01, v02 = P.volume_head_m3 + e.hose_volume_m3, P.volume_rod_m3 + e.hose_volume_m3
    ps, pt = s.supply_pressure_pa, s.tank_pressure_pa
    p1op, p2op = dyn.operating_pressures(P, s, e.operating_force_n)
    wn, zeta = 2 * math.pi * e.spool_natural_frequency_hz, e.spool_damping
    wf, wp = 2 * math.pi * e.force_sensor_bandwidth_hz, 2 * math.pi * e.pressure_sensor_bandwidth_hz

    def beta(p: float) -> float:
        pa = max(p + dyn.ATMOSPHERE_PA, 1e3)
        r = (dyn.ATMOSPHERE_PA / pa) ** (1 / e.polytropic_index)
        b = P.bulk_modulus_pa
        return b * (1 + e.air_fraction * r) / (1 + e.air_fraction * r * b
                                               / (e.polytropic_index * pa))

    def root(dp: float, ref: float) -> float:  # signed sqrt, laminar below 1 kPa
        lam = 1e3
        f = abs(dp) / math.sqrt(lam * ref) if abs(dp) < lam else math.sqrt(abs(dp) / ref)
        return math.copysign(f, dp)

    def f(_t: float, y: np.ndarray) -> np.ndarray:
        xp, vp, p1s, p2s, xv, xvd, fs, p1m, p2m = y
        p1, p2 = max(p1s, e.vapour_pressure_pa), max(p2s, e.vapour_pressure_pa)
        open_v = math.copysign(max(abs(xv) - e.overlap_v, 0.0), xv)
        u = open_v if vp >= 0 else gamma * open_v
        if open_v >= 0:
            q1 = kv * u * root(ps - p1, ps - p1op)
            q2 = kv * u / gamma * root(p2 - pt, p2op - pt)
        else:
            q1 = kv * u * root(p1 - pt, p1op - pt)
            q2 = kv * u / gamma * root(ps - p2, ps - p2op)
        kil = e.valve_leakage_m3_per_s_pa
        q1 += kil * (ps - p1) - kil * (p1 - pt)
        q2 -= kil * (ps - p2) - kil * (p2 - pt)
        q1 -= e.relief_gain_m3_per_s_pa * max(p1 - e.relief_pressure_pa, 0.0)
        q2 += e.relief_gain_m3_per_s_pa * max(p2 - e.relief_pressure_pa, 0.0)
        leak = e.piston_leakage_m3_per_s_pa * (p1 - p2)
        q1, q2 = q1 - leak, q2 - leak
        friction = (e.coulomb_friction_n + (e.static_friction_n - e.coulomb_friction_n)
                    * math.exp(-(vp / e.stribeck_velocity_m_per_s) ** 2)) \
            * math.tanh(vp / e.friction_smoothing_m_per_s)
        dp1 = beta(p1) / (v01 + a1 * xp) * (q1 - a1 * vp)
        dp2 = beta(p2) / (v02 - a2 * xp) * (a2 * vp - q2)
        if p1s <= e.vapour_pressure_pa and dp1 < 0:
            dp1 = 0.0
        if p2s <= e.vapour_pressure_pa and dp2 < 0:
            dp2 = 0.0
        return np.array([
            vp,
            (p1 * a1 - p2 * a2 - P.viscous_damping_n_s_per_m * vp - ks * xp - friction)
            / P.piston_mass_kg,
            dp1, dp2,
            xvd, wn * wn * (vcmd - xv) - 2 * zeta * wn * xvd,
            wf * (ks * xp - fs), wp * (p1s - p1m), wp * (p2s - p2m)])
    return f


def varied_command(k: int, period_s: float) -> float:
    """A sweep, a step and reversals well inside the spool's stroke (held one period each)."""
    t = k * period_s
    return 3.0 * math.sin(2 * math.pi * 3 * t) + 1.0 * math.sin(2 * math.pi * 23 * t) \
        + (2.0 if 0.10 < t < 0.15 else 0.0)


def test_the_rig_right_hand_side_is_its_equations_within_a_few_ulps() -> None:
    """The kernel's derivative of the whole rig (which multiplies by reciprocals of its
    coefficients and folds the two chambers' divisions into one) against the model written
    out again with its divisions, at states that reach every branch: each metering edge in
    its laminar band (|dp| < 1 kPa) and beyond, both directions of the spool and the piston,
    inside the overlap, at the vapour level, over the relief's cracking pressure."""
    e, s = RIG, QUIET
    ps, pt = s.supply_pressure_pa, s.tank_pressure_pa
    rng = np.random.default_rng(7)
    worst = 0.0
    laminar = 0
    for k in range(400):
        x = dyn.rest_state(P, s, 1000.0)
        x[0] = rng.uniform(-0.3, 0.3) * P.stroke_m
        x[1] = rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-5, -1)
        x[2], x[3] = rng.uniform(0.0, ps, 2)
        if k % 4 == 0:  # an edge's drop within the laminar band
            x[2] = ps - rng.uniform(-900.0, 900.0) if k % 8 == 0 else pt + rng.uniform(0, 900)
            laminar += 1
        if k % 10 == 1:
            x[3] = e.vapour_pressure_pa - 1.0
        if k % 10 == 2:
            x[2] = e.relief_pressure_pa + 1e5
        x[4] = rng.choice([-1.0, 1.0]) * (rng.uniform(0, e.overlap_v) if k % 5 == 0
                                          else rng.uniform(e.overlap_v, 8.0))
        x[5] = rng.uniform(-100.0, 100.0)
        x[6:] = x[[0, 2, 3]] * [P.spring_stiffness_n_per_m, 1.0, 1.0] + rng.normal(0, 10, 3)
        v = rng.uniform(-8.0, 8.0)
        got = _rhs(x, v, e)
        want = reference_rig_rhs(e, s, v)(0.0, x)
        scale = np.array([1.0, 1e4, 1e8, 1e8, 10.0, 1e5, 1e5, 1e8, 1e8])  # each state's rate
        err = np.abs(got - want) / np.maximum(np.abs(want), scale * 1e-6)
        worst = max(worst, float(err.max()))
    print(f'worst relative error {worst:.2g} ({laminar} states with a laminar edge)')
    assert worst < 1e-11


def test_the_whole_rig_model_matches_solve_ivp() -> None:
    e, s = RIG, QUIET
    sim = PlantSimulator(P, s, e)
    sim.reset(500.0)
    y = sim.x.copy()
    period = s.period_s
    worst = np.zeros(3)
    forces = []
    for k in range(250):
        v = varied_command(k, period)
        sim.advance(v)
        sol = solve_ivp(reference_rig_rhs(e, s, v), (0.0, period), y, method='DOP853',
                        rtol=1e-10, atol=[1e-12, 1e-10, 1e-1, 1e-1, 1e-9, 1e-6, 1e-4, 1e-1,
                                          1e-1])
        assert sol.success, sol.message
        y = sol.y[:, -1]
        x = sim.x
        worst = np.maximum(worst, [abs(P.spring_stiffness_n_per_m * (x[0] - y[0])),
                                   abs(x[2] - y[2]), abs(x[6] - y[6])])
        forces.append(P.spring_stiffness_n_per_m * y[0])
    span = max(forces) - min(forces)
    print(f'force span {span:.0f} N; worst errors: force {worst[0]:.3g} N, P1 {worst[1]:.3g} '
          f'Pa, sensed force {worst[2]:.3g} N')
    assert span > 200.0, 'the command should move the piston a fair way'
    assert worst[0] <= 1e-3 * span and worst[2] <= 1e-3 * span
    assert worst[1] <= 1e-3 * 1e6


def test_adiabatic_air_is_integrated_with_its_index_at_low_pressure() -> None:
    """rk4_advance (the plant node's step) with n = 1.4 against solve_ivp on the model written
    out again, from chambers near atmospheric pressure, where the air's index sets the oil's
    stiffness: the isothermal law's pressures would be off by far more than the tolerance."""
    e = dataclasses.replace(RIG, polytropic_index=1.4)
    iso = dataclasses.replace(RIG, polytropic_index=1.0)
    s = QUIET
    c = dyn.pack_coefficients(P, s, e)
    integ = dyn.integrator_of(P, s, e)
    x = dyn.rest_state(P, s, 0.0)
    x[2:4], x[7:9] = 2e5, 2e5
    y, y_iso = x.copy(), x.copy()
    atol = [1e-12, 1e-10, 1e-1, 1e-1, 1e-9, 1e-6, 1e-4, 1e-1, 1e-1]
    worst = apart = 0.0
    for k in range(20):
        v = 0.3 * math.sin(2 * math.pi * 20 * k * s.period_s)
        assert dyn.rk4_advance(x, v, c, integ.lag, integ.orifice, integ.dt_s, integ.steps,
                               integ.stroke_m, integ.effects)
        y = solve_ivp(reference_rig_rhs(e, s, v), (0.0, s.period_s), y, method='DOP853',
                      rtol=1e-10, atol=atol).y[:, -1]
        y_iso = solve_ivp(reference_rig_rhs(iso, s, v), (0.0, s.period_s), y_iso,
                          method='DOP853', rtol=1e-10, atol=atol).y[:, -1]
        worst = max(worst, abs(x[2] - y[2]), abs(x[3] - y[3]))
        apart = max(apart, abs(y_iso[2] - y[2]), abs(y_iso[3] - y[3]))
    print(f'P1, P2 worst error {worst:.3g} Pa; the isothermal law {apart:.3g} Pa away')
    assert apart > 1e4 and worst < 1e-2 * apart


def test_band_limited_noise_keeps_its_rms_and_is_correlated() -> None:
    pole = math.exp(-2 * math.pi * 200.0 * 1e-3)
    n = SensorNoise(3, 10.0, 4.25e4, True, pole)
    draws = np.array([n.draw() for _ in range(40000)])
    assert np.std(draws[:, 0]) == pytest.approx(10.0, rel=0.05)
    assert np.std(draws[:, 1]) == pytest.approx(4.25e4, rel=0.05)
    lag1 = np.corrcoef(draws[:-1, 0], draws[1:, 0])[0, 1]
    assert lag1 == pytest.approx(pole, abs=0.02)  # first order: the lag-1 correlation is the pole
    white = SensorNoise(3, 10.0, 4.25e4, True)
    w = np.array([white.draw() for _ in range(20000)])
    assert abs(np.corrcoef(w[:-1, 0], w[1:, 0])[0, 1]) < 0.03


def test_adc_steps_ranges_and_delay() -> None:
    e = dataclasses.replace(PAPER, adc=True, sensor_delay_samples=2)
    s = dataclasses.replace(SimulationSettings(), noise=False)
    sim = PlantSimulator(P, s, e)
    sim.reset(1234.567)
    first = sim.measure()
    assert first.force_n == pytest.approx(round(1234.567 / e.adc_force_lsb_n) * e.adc_force_lsb_n)
    assert first.force_n != 1234.567 and abs(first.force_n - 1234.567) <= e.adc_force_lsb_n / 2
    readings = [first]
    for _ in range(4):
        sim.advance(3.0)
        readings.append(sim.measure())
    truth_after_one = None
    sim2 = PlantSimulator(P, s, dataclasses.replace(e, sensor_delay_samples=0))
    sim2.reset(1234.567)
    undelayed = [sim2.measure()]
    for _ in range(4):
        sim2.advance(3.0)
        undelayed.append(sim2.measure())
    assert readings[2:] == undelayed[:3]  # two samples late
    assert readings[0] == readings[1] == undelayed[0]  # the first reading fills the delay
    del truth_after_one
    # Gauge transducers read no vacuum; the load cell clips at its range.
    sim3 = PlantSimulator(P, s, e)
    sim3.x[2], sim3.x[0] = -5e4, 1.0
    low = sim3.measure()
    assert low.p1_pa == 0.0 and low.force_n == e.force_range_n


def test_the_paper_profile_is_every_effect_off() -> None:
    sim, effects = profile_defaults('paper')
    assert effects == RigEffects() and dyn.effect_flags(effects) == 0
    assert sim == SimulationSettings()
    rig_sim, rig = profile_defaults('rig')
    assert rig.any_state_effect() and rig_sim.orifice_valve
