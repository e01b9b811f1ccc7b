"""The pure core: parameters, control law, reference, differentiator, metrics (no ROS)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ehs_common.metrics import episode_metrics
from ehs_common.model import ReducedModel
from ehs_common.parameters import (
    ParameterError,
    PlantParameters,
    SimulationSettings,
    parameter_file_text,
    replace_validated,
)
from ehs_controller.backstepping import BacksteppingController, Gains, Reference
from ehs_controller.reference import ReferenceSignal
from ehs_episodes.episode import EpisodeSpec
from ehs_observer.differentiator import FilteredDerivative

ROOT = Path(__file__).resolve().parents[1]
MODEL = ReducedModel.from_parameters(PlantParameters())


@pytest.mark.parametrize('change, words', [
    ({'piston_mass_kg': -5.0}, 'piston_mass_kg must be > 0'),
    ({'volume_head_m3': 0.0}, 'volume_head_m3 must be > 0'),
    ({'bulk_modulus_pa': float('nan')}, 'must be finite'),
    ({'stroke_m': 0.03}, 'rod-end chamber would vanish'),
])
def test_bad_plant_parameters_are_refused_with_a_reason(change: dict, words: str) -> None:
    with pytest.raises(ParameterError, match=words):
        replace_validated(PlantParameters(), **change)


def test_bad_simulation_settings_are_refused() -> None:
    with pytest.raises(ParameterError, match='period_s must be > 0'):
        replace_validated(SimulationSettings(), period_s=0.0)
    with pytest.raises(ParameterError, match='unknown setting'):
        replace_validated(SimulationSettings(), perod_s=1e-3)
    with pytest.raises(ParameterError, match=r'valve_bandwidth_hz must be <= 100000, got 1e\+06'):
        replace_validated(SimulationSettings(), valve_bandwidth_hz=1e6)


def test_table1_coefficients_match_the_notes() -> None:
    """PAPER-NOTES 1: psi1 = 100, psi2 = 4e4, phi1(0) = 568.9, B = phi2(0) = 3.352e5."""
    assert MODEL.psi1_per_s == pytest.approx(100.0)
    assert MODEL.psi2_per_s2 == pytest.approx(4e4)
    assert MODEL.phi1(0.0) == pytest.approx(568.9, rel=1e-3)
    assert MODEL.phi2(0.0) == pytest.approx(3.352e5, rel=1e-3)


def test_parameter_file_is_generated_from_the_records() -> None:
    committed = (ROOT / 'ehs_plant_sim' / 'config' / 'ehs_params.yaml').read_text()
    assert committed == parameter_file_text(), 'regenerate it: ./ehs params > ...ehs_params.yaml'


@pytest.mark.parametrize('text', ['1,2', '1,2,x', '1,-2,3', '0,1,1', 'inf,1,1'])
def test_bad_gains_are_refused(text: str) -> None:
    with pytest.raises(ParameterError):
        Gains.parse(text)


def test_gain_swap_is_all_or_nothing() -> None:
    law = BacksteppingController(MODEL, Gains(1.0, 2.0, 3.0))
    with pytest.raises(ParameterError):
        law.set_gains(Gains(5.0, -1.0, 5.0))
    assert law.gains == Gains(1.0, 2.0, 3.0)


def test_backstepping_error_dynamics_are_the_designed_cascade() -> None:
    """On the continuous reduced model (eq 11) under eq 12 the errors obey

        e1' = -k1 e1 + e2,   e2' = -k2 e2 + psi2 e3,   e3' = -k3 e3

    (the paper's V' = -sum k_i e_i^2 drops the cross terms e1 e2 and psi2 e2 e3, but the
    cascade is stable for any k_i > 0). Checked along a solve_ivp trajectory.
    """
    gains = Gains(40.0, 30.0, 20.0)
    law = BacksteppingController(MODEL, gains, voltage_limit_v=1e9)
    ref = Reference(1000.0)
    k1, k2, k3 = gains.k1, gains.k2, gains.k3
    psi1, psi2 = MODEL.psi1_per_s, MODEL.psi2_per_s2

    def f(_t: float, x: np.ndarray) -> list[float]:
        return list(MODEL.derivatives(*x, law.law(*x, ref)))

    def errors(x: np.ndarray) -> np.ndarray:
        x1, x2, x3 = x
        e1 = x1 - ref.force_n
        e2 = x2 + k1 * e1
        x3d = (psi2 * x1 + psi1 * x2 - k1 * x2 - k2 * e2) / psi2
        return np.array([e1, e2, x3 - x3d])

    sol = solve_ivp(f, (0.0, 1.0), [0.0, 0.0, 0.0], method='Radau', rtol=1e-10, atol=1e-8,
                    dense_output=True)
    assert sol.success
    assert sol.y[0, -1] == pytest.approx(1000.0, abs=0.5)
    e0 = errors(sol.sol(0.0))
    h = 1e-6
    for t in np.linspace(0.02, 0.3, 8):
        e = errors(sol.sol(t))
        de = (errors(sol.sol(t + h)) - errors(sol.sol(t - h))) / (2 * h)
        expected = np.array([-k1 * e[0] + e[1], -k2 * e[1] + psi2 * e[2], -k3 * e[2]])
        np.testing.assert_allclose(de, expected, rtol=1e-4, atol=1e-4 * np.abs(expected).max())
        assert e[2] == pytest.approx(e0[2] * math.exp(-k3 * t), rel=1e-4)


def test_a_lumped_error_cancelled_in_eq_12_leaves_the_designed_cascade() -> None:
    """The reduced model with a constant 3 kN/s in x3' that the valve does not explain (what an
    extended-state observer estimates, issue 26): eq 12 with it cancelled (u - d / phi2)
    settles on the reference, e3 decaying at k3 as without it; eq 12 as printed leaves an e3
    of d / k3 and an offset."""
    gains = Gains(40.0, 30.0, 20.0)
    law = BacksteppingController(MODEL, gains, voltage_limit_v=1e9)
    ref = Reference(1000.0)
    d = 3000.0

    def run(cancel: float) -> np.ndarray:
        def f(_t: float, x: np.ndarray) -> list[float]:
            dx = MODEL.derivatives(*x, law.law(*x, ref, cancel))
            return [dx[0], dx[1], dx[2] + d]
        sol = solve_ivp(f, (0.0, 1.0), [0.0, 0.0, 0.0], method='Radau', rtol=1e-10,
                        atol=1e-8)
        assert sol.success
        return sol.y[:, -1]

    assert run(d)[0] == pytest.approx(1000.0, abs=0.5)
    assert abs(run(0.0)[0] - 1000.0) > 5.0
    x = (990.0, 10.0, 995.0)
    u0, ud = law.law(*x, ref), law.law(*x, ref, d)
    assert ud == pytest.approx(u0 - d / MODEL.phi2(x[0]), rel=1e-12)
    assert law.compute(*x, ref, 0.0) == law.compute(*x, ref)  # eq 12 as printed, to the bit


def test_law_converts_u_to_valve_voltage_by_direction() -> None:
    assert MODEL.voltage_from_u(2.0, 1.0) == 2.0
    assert MODEL.voltage_from_u(2.0, -1.0) == pytest.approx(2.0 / MODEL.area_ratio)
    assert MODEL.u_from_voltage(MODEL.voltage_from_u(3.0, -5.0), -5.0) == pytest.approx(3.0)


def test_non_finite_state_gives_zero_volts() -> None:
    law = BacksteppingController(MODEL, Gains())
    out = law.compute(float('nan'), 0.0, 0.0, Reference(1000.0))
    assert out.voltage_v == 0.0


@pytest.mark.parametrize('spec', ['sine:500:200:2', 'ramp:0:1000:0.5', 'chirp:1000:300:1:40:0.2',
                                  'multisine:1000:300:0.5:40:12'])
def test_reference_derivatives_are_consistent(spec: str) -> None:
    sig = ReferenceSignal.parse(spec)
    h = 1e-6
    for t in (0.05, 0.13, 0.31):
        r0, r1 = sig.at(t - h), sig.at(t + h)
        for i in range(3):
            assert sig.at(t)[i + 1] == pytest.approx((r1[i] - r0[i]) / (2 * h), rel=1e-4, abs=1e-3)


def test_square_and_step_references() -> None:
    sq = ReferenceSignal.parse('square:200:1000:1')
    assert [sq.at(t).force_n for t in (0.0, 0.49, 0.5, 0.99, 1.0)] == [1000, 1000, 200, 200, 1000]
    assert ReferenceSignal.parse('step:1000').at(0.0) == Reference(1000.0)
    delayed = ReferenceSignal.parse('step:200:1000:0.3')
    assert [delayed.at(t).force_n for t in (0.0, 0.29, 0.3, 1.0)] == [200, 200, 1000, 1000]
    for bad in ('pulse:1', 'step:', 'square:1:2', 'sine:0:1:-1', 'step:nan'):
        with pytest.raises(ParameterError):
            ReferenceSignal.parse(bad)


def test_excitations_stay_within_their_amplitude_and_cover_their_band() -> None:
    t = np.arange(0.0, 4.0, 1e-4)
    ms = ReferenceSignal.parse('multisine:1000:300:0.5:40:12')
    f = np.array([ms.at(x).force_n for x in t])
    assert np.max(np.abs(f - 1000.0)) == pytest.approx(300.0, rel=2e-3)  # the peak is AMP
    # 12 lines, the lowest at 0.5 Hz and the highest at 40 Hz: the spectrum of two periods.
    spec = np.abs(np.fft.rfft(f - f.mean()))
    freqs = np.fft.rfftfreq(len(f), 1e-4)
    lines = freqs[spec > 0.05 * spec.max()]
    assert len(lines) == 12 and lines[0] == pytest.approx(0.5) and lines[-1] == pytest.approx(40)
    ch = ReferenceSignal.parse('chirp:0:1:2:10:1')
    # The instantaneous frequency at t is F0 + (F1 - F0) t / T: zero crossings 1/(2 f) apart.
    x = np.array([ch.at(v).force_n for v in t])
    zc = t[1:][np.diff(np.sign(x)) != 0]
    mid = (zc[1:] + zc[:-1]) / 2
    gaps = np.diff(zc)[mid < 1.0]
    assert 1.0 / (2.0 * gaps) == pytest.approx(2.0 + 8.0 * mid[mid < 1.0], rel=2e-2)
    pr = ReferenceSignal.parse('prbs:1000:200:0.01:5')
    levels = [pr.at(k * 0.01 + 0.005).force_n for k in range(31)]
    assert set(levels) == {800.0, 1200.0} and levels.count(1200.0) == 16  # a 5-bit m-sequence
    assert [pr.at(k * 0.01 + 0.005).force_n for k in range(31, 62)] == levels  # periodic
    for bad in ('chirp:0:1:5:2:1', 'multisine:0:1:1:5:6', 'multisine:0:1:1:5:2.5',
                'prbs:0:1:0', 'prbs:0:1:0.1:40', 'chirp:0:-1:1:2:1'):
        with pytest.raises(ParameterError):
            ReferenceSignal.parse(bad)


def test_bdf2_differentiator_is_exact_for_quadratics() -> None:
    d = FilteredDerivative(1e-3)
    d.reset(0.0)
    t = np.arange(50) * 1e-3
    f = 3.0 + 200.0 * t + 4000.0 * t ** 2  # starts moving at t = 0
    out = [d.update(v) for v in f]
    assert out[10:] == pytest.approx(list(200.0 + 8000.0 * t[10:]), rel=1e-9)


@pytest.mark.parametrize('cutoff_hz', [0.0, 50.0])
def test_lost_readings_are_spanned_by_the_derivative(cutoff_hz: float) -> None:
    """A ramp with readings 10..29 lost: told how many were lost, the derivative after the
    gap is what it is with all of them (the slope over the gap, the low-pass run through it);
    taken as one period, it read the 20 lost periods' rise as 21 times the rate."""
    period = 1e-3
    f = 5.0 + 3000.0 * np.arange(60) * period  # 3 kN/s
    whole, gapped, naive = (FilteredDerivative(period, cutoff_hz) for _ in range(3))
    for d in (whole, gapped, naive):
        d.reset(5.0)
    ref = [whole.update(v) for v in f]
    kept = [k for k in range(60) if not 10 <= k < 30]
    out = {k: gapped.update(f[k], 20 if k == 30 else 0) for k in kept}
    assert [out[k] for k in kept if k >= 30] == pytest.approx([ref[k] for k in kept if k >= 30],
                                                               rel=1e-9)
    first = [naive.update(f[k]) for k in kept][10]
    assert first > 2.0 * ref[30]


def test_low_pass_corner_has_its_gain() -> None:
    period, fc = 1e-3, 20.0
    d = FilteredDerivative(period, fc)
    d.reset(0.0)
    t = np.arange(4000) * period
    w = 2 * math.pi * fc
    out = np.array([d.update(math.sin(w * ti)) for ti in t])[2000:]
    # |H| at the corner is w/sqrt(2) for a low-passed derivative of sin(w t).
    assert np.max(np.abs(out)) == pytest.approx(w / math.sqrt(2), rel=0.03)
    with pytest.raises(ParameterError):
        FilteredDerivative(period, 600.0)


def test_itae_of_a_constant_error() -> None:
    t = np.linspace(0.0, 2.0, 2001)
    m = episode_metrics(t, np.full_like(t, 990.0), np.full_like(t, 1000.0))
    assert m.itae_n_s2 == pytest.approx(10.0 * 2.0 ** 2 / 2, rel=1e-9)
    assert m.iae_n_s == pytest.approx(20.0, rel=1e-9)
    assert m.steady_state_error_n == pytest.approx(10.0)


def test_rise_time_and_overshoot_of_a_known_response() -> None:
    t = np.linspace(0.0, 3.0, 30001)
    tau = 0.2
    y = 1000.0 * (1 - np.exp(-t / tau))
    m = episode_metrics(t, y, np.full_like(t, 1000.0))
    assert m.rise_time_s == pytest.approx(tau * math.log(9), abs=2e-4)  # 10 % -> 90 %
    assert m.overshoot_pct == 0.0
    y2 = 1000.0 * (1 + 0.2 * np.exp(-t) * np.sin(10 * t))
    assert episode_metrics(t, y2, np.full_like(t, 1000.0)).overshoot_pct > 10.0


def test_square_wave_metrics_use_the_step_at_t0() -> None:
    """A square wave starting high steps from rest at t = 0; figures are of that first level."""
    t = np.linspace(0.0, 1.0, 1001)
    r = np.where(t < 0.5, 1000.0, 200.0)
    y = np.minimum(t / 0.1, 1.0) * 1000.0
    y[t >= 0.5] = 200.0
    m = episode_metrics(t, y, r)
    assert m.rise_time_s == pytest.approx(0.08, abs=2e-3)
    assert m.steady_state_error_n == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize('kind', ['itae', 'iae', 'ise', 'itse'])
def test_each_fitness_kind_against_its_closed_form(kind: str) -> None:
    """Error e(t) = a + b t over [0, T] on a fine grid: each integral against its closed form."""
    from ehs_common.metrics import episode_metrics
    a, b, T = 30.0, 20.0, 2.0
    t = np.linspace(0.0, T, 200_001)
    m = episode_metrics(t, 1000.0 - (a + b * t), np.full_like(t, 1000.0))
    closed = {'iae': a * T + b * T**2 / 2,
              'itae': a * T**2 / 2 + b * T**3 / 3,
              'ise': a**2 * T + a * b * T**2 + b**2 * T**3 / 3,
              'itse': a**2 * T**2 / 2 + 2 * a * b * T**3 / 3 + b**2 * T**4 / 4}
    assert m.fitness(kind) == pytest.approx(closed[kind], rel=1e-9)


@pytest.mark.parametrize('kind', ['iae', 'ise', 'itse'])
def test_a_session_tunes_on_the_fitness_it_is_given(kind: str, tmp_path) -> None:
    """Every logged fitness is that kind of figure of its episode's bag."""
    from ehs_episodes.bag_io import read_episode
    from ehs_pso_tuner.evaluators import TwinEvaluator
    from ehs_pso_tuner.pso import PsoSettings
    from ehs_pso_tuner.session import run_session
    from ehs_pso_tuner.session_log import read_log
    from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings
    settings = TuningSettings(episode=EpisodeSpec(duration_s=0.2, mode='kalman'), fitness=kind,
                              backend=BackendOptions(kind='twin', twin_bags=True),
                              pso=PsoSettings(particles=2, iterations=1))
    run_session(tmp_path / 's', settings, TwinEvaluator)
    for e in read_log(tmp_path / 's'):
        metrics = read_episode(tmp_path / 's' / e.bag).metrics()
        assert e.fitness == metrics.fitness(kind) != metrics.itae_n_s2


def test_measured_states_are_the_force_its_bdf2_rate_and_the_net_piston_force() -> None:
    """x1 = F, x2 = (3 F_k - 4 F_k-1 + F_k-2) / 2T, x3 = P1 A1 - P2 A2 (Table 1's areas)."""
    from ehs_observer.measured import MeasuredStates
    p = PlantParameters()
    src = MeasuredStates(p, 1e-3)
    src.reset(100.0)
    src.update(100.0, 0.0, 0.0)
    src.update(110.0, 0.0, 0.0)
    est = src.update(130.0, 4.0e6, 1.5e6)
    assert est.x1_force_n == 130.0 and not est.estimated
    assert est.x2_force_rate_n_per_s == pytest.approx((3 * 130 - 4 * 110 + 100) / 2e-3)
    assert est.x3_net_force_n == pytest.approx(4.0e6 * p.area_head_m2 - 1.5e6 * p.area_rod_m2,
                                               rel=1e-12)


def test_iae_and_itae_count_errors_of_either_sign() -> None:
    """e = 100 sin(2 pi t) over one period: IAE = 200/pi N s (a signed integral would be 0);
    ITAE = integral t |e| dt = 100/pi N s^2 (by the symmetry of |sin| about each half)."""
    t = np.linspace(0.0, 1.0, 200_001)
    m = episode_metrics(t, 1000.0 - 100.0 * np.sin(2 * math.pi * t), np.full_like(t, 1000.0))
    assert m.iae_n_s == pytest.approx(200.0 / math.pi, rel=1e-6)
    assert m.itae_n_s2 == pytest.approx(100.0 / math.pi, rel=1e-6)
