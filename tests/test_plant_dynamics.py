"""The plant simulator against an independent solution of eqs 1-5 (scipy solve_ivp: DOP853,
eighth order, at rtol 1e-10; Radau gives the same to 1e-6 N at 15 times the cost)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ehs_common.parameters import PlantParameters, SimulationSettings
from ehs_plant_sim.dynamics import rest_state
from ehs_plant_sim.simulator import PlantSimulator

P = PlantParameters()


def reference_rhs(p: PlantParameters, s: SimulationSettings, vin: float):
    """Eqs 1-5 with the PAPER-NOTES corrections, written out again from the paper."""
    gamma = p.area_head_m2 / p.area_rod_m2

    def f(_t: float, y: np.ndarray) -> np.ndarray:
        xp, vp, p1, p2 = y
        if vp > 0:       # extending: eqs 4-5 first branch
            q1, q2 = p.valve_flow_gain_m3_per_s_v * vin, p.valve_flow_gain_m3_per_s_v * vin / gamma
        elif vp < 0:     # retracting: second branch
            q1, q2 = gamma * p.valve_flow_gain_m3_per_s_v * vin, p.valve_flow_gain_m3_per_s_v * vin
        else:            # at rest the simulator takes the extending branch
            q1, q2 = p.valve_flow_gain_m3_per_s_v * vin, p.valve_flow_gain_m3_per_s_v * vin / gamma
        v1 = p.volume_head_m3 + p.area_head_m2 * xp
        v2 = p.volume_rod_m3 - p.area_rod_m2 * xp     # rod-end chamber shrinks (notes item 4)
        return np.array([
            vp,
            (p1 * p.area_head_m2 - p2 * p.area_rod_m2 - p.viscous_damping_n_s_per_m * vp
             - p.spring_stiffness_n_per_m * xp) / p.piston_mass_kg,
            p.bulk_modulus_pa / v1 * (q1 - p.area_head_m2 * vp),
            p.bulk_modulus_pa / v2 * (p.area_rod_m2 * vp - q2),
        ])
    return f


def varied_command(k: int, period_s: float) -> float:
    """Steps, a sweep and reversals within +/- 10 V (held for one period each)."""
    t = k * period_s
    return float(np.clip(2.0 + 6.0 * math.sin(2 * math.pi * 2 * t)
                         + 3.0 * math.sin(2 * math.pi * 17 * t)
                         + (4.0 if 0.2 < t < 0.3 else 0.0), -10, 10))


@pytest.mark.parametrize('period_s', [1e-3, 5e-4])
def test_trajectory_matches_solve_ivp(period_s: float) -> None:
    s = SimulationSettings(period_s=period_s, noise=False)
    sim = PlantSimulator(P, s)
    sim.reset(0.0)
    y = rest_state(P, s, 0.0)[:4]
    n = int(round(0.5 / period_s))
    ours, ref = [], []
    for k in range(n):
        v = varied_command(k, period_s)
        sim.advance(v)
        sol = solve_ivp(reference_rhs(P, s, v), (0.0, period_s), y, method='DOP853',
                        rtol=1e-10, atol=[1e-12, 1e-10, 1e-2, 1e-2])
        assert sol.success, sol.message
        y = sol.y[:, -1]
        ours.append(sim.truth().x1_force_n)
        ref.append(P.spring_stiffness_n_per_m * y[0])
    ours, ref = np.array(ours), np.array(ref)
    force_range = ref.max() - ref.min()
    assert force_range > 500.0, 'the command should move the piston a fair way'
    worst = np.max(np.abs(ours - ref))
    print(f'worst error {worst:.3g} N of a {force_range:.4g} N range')
    assert worst <= 1e-3 * force_range, f'worst error {worst:.3g} N of {force_range:.4g} N range'


def test_rest_state_is_an_equilibrium() -> None:
    s = SimulationSettings(noise=False)
    sim = PlantSimulator(P, s)
    sim.reset(1000.0)
    for _ in range(200):
        sim.advance(0.0)
    tr = sim.truth()
    assert tr.x1_force_n == pytest.approx(1000.0, abs=1e-6)
    assert tr.x3_net_force_n == pytest.approx(1000.0, abs=1e-6)


def test_steady_flow_gives_the_valve_limited_speed() -> None:
    """At +10 V the piston speed tends to Kv*V/A1 minus what the spring compresses (notes)."""
    s = SimulationSettings(noise=False)
    sim = PlantSimulator(P, s)
    sim.reset(0.0)
    for _ in range(20):
        sim.advance(10.0)
    # Flow into the head end at rest-ish pressures is Kv*10 V = 3.7e-5 m^3/s: 29.5 mm/s at most.
    vmax = P.valve_flow_gain_m3_per_s_v * 10.0 / P.area_head_m2
    assert 0.5 * vmax < sim.truth().vp_m_per_s <= 1.05 * vmax


def test_saturation_and_bad_command() -> None:
    sim = PlantSimulator(P, SimulationSettings(noise=False))
    assert sim.saturate(25.0) == 10.0
    assert sim.saturate(-25.0) == -10.0
    assert sim.saturate(float('nan')) == 0.0


def _mean_force(**options: bool) -> float:
    sim = PlantSimulator(P, SimulationSettings(noise=False, **options))
    sim.reset(0.0)
    forces = []
    for _ in range(30):
        sim.advance(5.0)
        forces.append(sim.truth().x1_force_n)
    return float(np.mean(forces))


def test_valve_lag_delays_the_response() -> None:
    base, lagged = _mean_force(), _mean_force(valve_lag=True)
    # A 100 Hz lag (tau = 1.6 ms) delays the ramp by about tau: ~1.6 ms of 5 V flow.
    assert 0.8 * base < lagged < base


def test_orifice_valve_depends_on_pressure() -> None:
    base, orifice = _mean_force(), _mean_force(orifice_valve=True)
    assert abs(orifice - base) > 0.05 * base


def test_noise_is_seeded_and_switchable() -> None:
    def first_readings(seed: int, noise: bool) -> list[float]:
        sim = PlantSimulator(P, SimulationSettings(noise=noise, seed=seed))
        sim.reset(0.0)
        return [sim.measure().force_n for _ in range(2000)]
    a, b, c = first_readings(3, True), first_readings(3, True), first_readings(4, True)
    assert a == b and a != c
    assert np.std(a) == pytest.approx(10.0, rel=0.1)
    assert first_readings(3, False) == [0.0] * 2000


def test_the_paper_plant_is_integrated_as_the_paper_divides_to_the_last_bit() -> None:
    """rk4_advance on the paper's model is classical RK4 of eqs 1-5 written with the paper's
    divisions (Q2 = Kv u / gamma, (forces) / m, beta / V (flows)), operation for operation: the
    same bits as this Python RK4. The rig's right-hand side multiplies by reciprocals instead
    (a few ulp apart); the paper's must not, or ./ehs reproduce's Table 3 moves."""
    from ehs_plant_sim import dynamics as dyn
    s = SimulationSettings()
    c = dyn.pack_coefficients(P, s)
    gamma, kv = P.area_ratio, P.valve_flow_gain_m3_per_s_v
    a1, a2, m, ks = P.area_head_m2, P.area_rod_m2, P.piston_mass_kg, P.spring_stiffness_n_per_m

    def rhs(y: list[float], vin: float) -> list[float]:
        xp, vp, p1, p2 = y
        u = vin if vp >= 0.0 else gamma * vin
        q1, q2 = kv * u, kv * u / gamma
        force = p1 * a1 - p2 * a2 - P.viscous_damping_n_s_per_m * vp - ks * xp
        return [vp, force / m, P.bulk_modulus_pa / (P.volume_head_m3 + a1 * xp) * (q1 - a1 * vp),
                P.bulk_modulus_pa / (P.volume_rod_m3 - a2 * xp) * (a2 * vp - q2)]

    dt, steps = s.period_s / s.substeps(), s.substeps()
    x = rest_state(P, s, 800.0)
    y = [float(v) for v in x[:4]]
    for k in range(40):
        vin = (0.4 if k < 20 else -0.3) * (1.0 + 0.01 * k)  # extending, then retracting
        assert dyn.rk4_advance(x, vin, c, False, False, dt, steps, P.stroke_m)
        for _ in range(steps):
            k1 = rhs(y, vin)
            k2 = rhs([y[i] + 0.5 * dt * k1[i] for i in range(4)], vin)
            k3 = rhs([y[i] + 0.5 * dt * k2[i] for i in range(4)], vin)
            k4 = rhs([y[i] + dt * k3[i] for i in range(4)], vin)
            y = [y[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(4)]
        assert list(x[:4]) == y, f'sample {k}'  # every bit
    assert x[1] < 0.0  # the retracting branch was taken


@pytest.mark.parametrize('plant', ['paper', 'paper+lag', 'rig', 'rig+adiabatic'])
def test_lanes_advance_each_plant_exactly_as_alone(plant: str) -> None:
    """rk4_lanes (how the batched twin advances its episodes together, in blocks of 8) gives
    every lane the very bits rk4_advance (what the plant node calls) gives it alone, whatever
    its neighbours do: other coefficients, commands and step sizes, one that leaves its stroke,
    and (rig+adiabatic) neighbours whose air is adiabatic while its own is isothermal."""
    import dataclasses

    from ehs_plant_sim import dynamics as dyn
    from ehs_plant_sim.rig_effects import PAPER, profile_defaults
    s, e = profile_defaults('rig') if plant.startswith('rig') else (SimulationSettings(), PAPER)
    if plant == 'paper+lag':
        s = SimulationSettings(valve_lag=True)
    lanes, steps, fx = dyn.LANE_BLOCK + 3, s.substeps(), dyn.effect_flags(e)
    c = np.array([dyn.pack_coefficients(
        PlantParameters(bulk_modulus_pa=P.bulk_modulus_pa * (0.8 + 0.05 * j)), s,
        dataclasses.replace(e, polytropic_index=1.4) if plant == 'rig+adiabatic' and j % 2
        else e) for j in range(lanes)])
    x = np.array([rest_state(P, s, 500.0 + 100.0 * j) for j in range(lanes)])
    alone = x.copy()
    ints = np.zeros((lanes, 4), dtype=np.int64)
    ints[:, dyn.LANE_LAG], ints[:, dyn.LANE_ORIFICE] = s.valve_lag, s.orifice_valve
    ints[:, dyn.LANE_STEPS], ints[:, dyn.LANE_FX] = steps, fx
    floats = np.zeros((lanes, 2))
    floats[:, dyn.LANE_DT] = [s.period_s / steps * (1.0 - 0.01 * j) for j in range(lanes)]
    floats[:, dyn.LANE_STROKE] = P.stroke_m
    floats[3, dyn.LANE_STROKE] = 1e-4 + abs(x[3, 0])  # lane 3 leaves this short stroke
    ok = np.ones(lanes, dtype=np.bool_)
    scratch = dyn.lanes_scratch()
    left = set()
    for k in range(120):
        v = np.array([varied_command(k + 7 * j, s.period_s) for j in range(lanes)])
        dyn.rk4_lanes(x, v, c, ints, floats, ok, scratch)
        for j in range(lanes):
            assert ok[j] == dyn.rk4_advance(alone[j], v[j], c[j], s.valve_lag, s.orifice_valve,
                                            floats[j, dyn.LANE_DT], steps,
                                            floats[j, dyn.LANE_STROKE], fx)
            if not ok[j]:
                left.add(j)
        assert np.array_equal(x, alone)  # every bit of every lane
    assert left == {3}
    ints[5, dyn.LANE_STEPS] += 1
    with pytest.raises(ValueError):
        dyn.rk4_lanes(x, v, c, ints, floats, ok, scratch)


def _valve_state_after_steps(volts: float, periods: int, **kwargs) -> tuple[np.ndarray, float]:
    """The valve state (x[4]) after each period of a held command, and the period [s]."""
    from ehs_plant_sim.rig_effects import PAPER
    effects = kwargs.pop('effects', PAPER)
    s = SimulationSettings(noise=False, **kwargs)
    sim = PlantSimulator(P, s, effects)
    sim.reset(0.0)
    out = []
    for _ in range(periods):
        sim.advance(volts)
        out.append(float(sim.x[4]))
    return np.array(out), s.period_s


@pytest.mark.parametrize('bandwidth_hz', [50.0, 100.0, 300.0])
def test_valve_lag_is_the_first_order_step_response_of_its_corner(bandwidth_hz: float) -> None:
    """Closed form: v(t) = V (1 - exp(-2 pi f_c t)) for a step held from rest."""
    got, dt = _valve_state_after_steps(5.0, 20, valve_lag=True, valve_bandwidth_hz=bandwidth_hz)
    t = dt * np.arange(1, 21)
    np.testing.assert_allclose(got, 5.0 * (1.0 - np.exp(-2 * math.pi * bandwidth_hz * t)),
                               rtol=1e-6, atol=1e-9)


def test_spool_is_the_second_order_step_response_of_its_frequency_and_damping() -> None:
    """Closed form of x'' = wn^2 (V - x) - 2 zeta wn x' from rest, underdamped."""
    import dataclasses

    from ehs_plant_sim.rig_effects import PAPER
    fn, zeta = 120.0, 0.6
    effects = dataclasses.replace(PAPER, spool_dynamics=True, spool_natural_frequency_hz=fn,
                                  spool_damping=zeta)
    got, dt = _valve_state_after_steps(4.0, 25, effects=effects)
    wn = 2 * math.pi * fn
    wd = wn * math.sqrt(1 - zeta ** 2)
    t = dt * np.arange(1, 26)
    want = 4.0 * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t)
                                                + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t)))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)


def _ulps(ours: np.ndarray, libm: np.ndarray) -> np.ndarray:
    """|ours - libm| in units of the last place of libm's result."""
    return np.abs(ours - libm) / np.spacing(np.abs(libm))


def test_the_plants_exp_and_tanh_are_libms_within_two_ulps_in_lanes_and_alone() -> None:
    """elementary.exp and tanh (what the friction calls in every lane): within 2 ulp of libm
    over the range the plant uses and well beyond, and the very same bits
    from the compiled (vectorised) loop and from one call at a time."""
    from numba import njit

    from ehs_plant_sim import elementary

    @njit
    def each(f, xs: np.ndarray) -> np.ndarray:  # (a loop LLVM vectorises)
        out = np.empty_like(xs)
        for i in range(xs.size):
            out[i] = f(xs[i])
        return out

    @njit
    def one_exp(x: float) -> float:
        return elementary.exp(x)

    @njit
    def one_tanh(x: float) -> float:
        return elementary.tanh(x)

    rng = np.random.default_rng(0)
    xs = np.concatenate([np.linspace(-708.0, 709.0, 400_001), rng.uniform(-40.0, 1.0, 100_000),
                         [0.0, -0.0, 1e-300, -1e-300, 0.5 * math.log(2.0)]])
    ours = each(one_exp, xs)
    assert _ulps(ours, np.exp(xs)).max() <= 2.0
    assert each(one_exp, np.array([-1e4]))[0] == ours[0] > 0.0  # held at exp(-708), not 0
    ts = np.concatenate([np.linspace(-30.0, 30.0, 400_001), rng.normal(0.0, 1.0, 100_000),
                         np.geomspace(1e-300, 0.7, 2000), -np.geomspace(1e-300, 0.7, 2000),
                         [0.625, -0.625, 400.0, -400.0, 1e300]])
    ours_t = each(one_tanh, ts)
    assert _ulps(ours_t, np.tanh(ts)).max() <= 2.0
    few = ts[::997]
    assert np.array_equal(ours_t[::997], [one_tanh(t) for t in few])  # scalar = vector bits
    assert np.array_equal(ours[::997], [one_exp(x) for x in xs[::997]])
