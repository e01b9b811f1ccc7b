"""The Kalman observer: design against the paper, convergence, bad settings, divergence."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ehs_common.parameters import ParameterError, PlantParameters
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.twin import run_twin
from ehs_observer.kalman import KalmanSettings, KalmanStates, _detectable, design

P = PlantParameters()


def test_table1_gives_the_papers_gain_with_its_linearisation() -> None:
    """Eq 18 with 0.0589 read as 0.589 (PAPER-NOTES 2), to three significant figures."""
    d = design(P, KalmanSettings(linearisation='eq13'), 1e-3)
    np.testing.assert_allclose(d.a[2, 1], -568.9, rtol=1e-4)
    np.testing.assert_allclose(d.b[2, 0], 3.352e5, rtol=1e-3)
    k = d.k_continuous.ravel()
    assert [float(f'{v:.3g}') for v in k] == [0.590, 0.174, -0.395]
    # Not eq 14: with the printed matrices the same computation gives a gain ~1e-4 (notes).
    poles = np.sort_complex(d.observer_poles())
    assert poles[-1].real == pytest.approx(-0.59, abs=0.01)


def test_exact_linearisation_at_1000_n() -> None:
    d = design(P, KalmanSettings(), 1e-3)  # default: exact at x1 = 1000 N
    assert d.a[2, 1] == pytest.approx(-554.2, rel=1e-3)
    assert d.k_continuous.ravel()[2] == pytest.approx(-0.370, abs=5e-4)


@pytest.mark.parametrize('linearisation', ['eq13', 'exact'])
def test_gain_equals_python_controls_lqe(linearisation: str) -> None:
    """K against an independent solver: python-control's MATLAB-style lqe on the same
    matrices (Q = q^2 B B^T through G = B, R = r^2), and the filter stable in discrete time."""
    import control
    d = design(P, KalmanSettings(linearisation=linearisation), 1e-3)
    k, _p, poles = control.lqe(d.a, d.b, d.c, 0.01 ** 2, 10.0 ** 2)
    np.testing.assert_allclose(d.k_continuous, k, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(np.sort_complex(d.observer_poles()), np.sort_complex(poles),
                               rtol=1e-6)
    assert np.all(np.abs(d.discrete_poles()) < 1.0)


@pytest.mark.parametrize('change, words', [
    ({'measurement_noise_n': 0.0}, 'positive definite'),
    ({'process_noise_v': -1.0}, 'semi-definite'),
    ({'operating_force_n': 5000.0}, 'outside the stroke'),
])
def test_impossible_designs_are_refused(change: dict, words: str) -> None:
    with pytest.raises(ParameterError, match=words):
        design(P, dataclasses.replace(KalmanSettings(), **change), 1e-3)


def test_detectability_check() -> None:
    a = np.diag([-1.0, 2.0, -3.0])
    assert not _detectable(a, np.array([[1.0, 0.0, 0.0]]))   # the unstable mode is hidden
    assert _detectable(a, np.array([[0.0, 1.0, 0.0]]))


def _spec(noise: bool, reference: str = 'step:1000') -> EpisodeSpec:
    return EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=2.0, noise=noise, seed=5,
                       mode='kalman', reference=reference)


TRANSIENT_S = 0.3  # after each reference edge the ~760 Hz hydraulic ringing has died out


def _settled_errors(d) -> tuple[float, float]:
    """Worst RMS of x2, x3 estimation errors over the settled part of each half-period."""
    worst2 = worst3 = 0.0
    for start in (0.0, 0.5, 1.0, 1.5):
        keep = (d.t_s >= start + TRANSIENT_S) & (d.t_s < start + 0.5)
        e2 = d.x2_n_per_s[keep] - d.true_x2_n_per_s[keep]
        e3 = d.x3_n[keep] - d.true_x3_n[keep]
        worst2 = max(worst2, float(np.sqrt(np.mean(e2 * e2))))
        worst3 = max(worst3, float(np.sqrt(np.mean(e3 * e3))))
    return worst2, worst3


@pytest.mark.parametrize('reference', ['step:1000', 'square:200:1000:1'])
def test_estimates_converge_without_noise(reference: str) -> None:
    d = run_twin(_spec(False, reference))
    rms2, rms3 = _settled_errors(d)
    assert rms2 < 1.0 and rms3 < 5.0, (rms2, rms3)   # of ~10 kN/s and 800 N swings
    assert not d.notes


@pytest.mark.parametrize('reference', ['step:1000', 'square:200:1000:1'])
def test_estimates_stay_bounded_with_noise(reference: str) -> None:
    d = run_twin(_spec(True, reference))
    rms2, rms3 = _settled_errors(d)
    assert rms2 < 5.0 and rms3 < 10.0, (rms2, rms3)
    assert d.metrics().steady_state_error_n == pytest.approx(0.0, abs=5.0)


def test_a_wrong_measurement_is_declared_divergence() -> None:
    k = KalmanStates(P, 1e-3, KalmanSettings(divergence_samples=50))
    k.reset(0.0)
    for _ in range(100):
        k.update(0.0)
    assert not k.diverged
    for _ in range(49):
        k.update(3000.0)  # the load cell says 3 kN, nothing drove it there
    assert not k.diverged
    k.update(3000.0)
    assert k.diverged
    k.reset(0.0)
    assert not k.diverged


def test_each_update_is_the_discrete_kalman_predictor_corrector() -> None:
    """x+ = x- + L (y - C x-), x- = Ad x + Bd u, written out with numpy from the design's
    matrices, for random states, forces and commands of both directions."""
    from ehs_common.model import ReducedModel
    obs = KalmanStates(P, 1e-3, KalmanSettings())
    d, model = obs.design, ReducedModel.from_parameters(P)
    rng = np.random.default_rng(3)
    for _ in range(50):
        x = rng.normal([1000.0, 0.0, 1000.0], [300.0, 5000.0, 300.0])
        force, volts = rng.normal(1000.0, 300.0), rng.uniform(-10.0, 10.0)
        obs.start_from(*x)
        est = obs.update(force, voltage_v=volts)
        prior = d.ad @ x + d.bd.ravel() * model.u_from_voltage(volts, x[1])
        want = prior + d.l_discrete.ravel() * (force - prior[0])
        got = [est.x1_force_n, est.x2_force_rate_n_per_s, est.x3_net_force_n]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
        assert est.innovation_n == pytest.approx(force - prior[0], rel=1e-12)


def test_divergence_needs_its_misses_in_a_row() -> None:
    """An innovation within the limit starts the count again: scattered outliers (one every
    other sample, as many as the divergence count) never declare divergence."""
    from ehs_observer.kalman import count_misses
    assert [count_misses(3, v, 10.0) for v in (10.0, 10.5, -11.0, 0.0)] == [0, 4, 4, 0]
    obs = KalmanStates(P, 1e-3, KalmanSettings())
    obs.reset(1000.0)
    n = obs.settings.divergence_samples
    for k in range(2 * n + 2):
        far = obs.x[0] + (3.0 * obs.miss_limit_n if k % 2 == 0 else 0.0)
        obs.update(far)
        assert obs.misses == (1 if k % 2 == 0 else 0), k
    assert not obs.diverged


def test_the_observers_discretisation_is_scipy_signals() -> None:
    """zero_order_hold and bilinear_low_pass (written out: scipy.signal costs a node 0.9 s to
    import) against cont2discrete: the Kalman's and the ESO's models to the bit, the
    derivative's low-pass (unit gain at DC) over corners up to Nyquist."""
    from scipy.signal import cont2discrete

    from ehs_observer.discretise import bilinear_low_pass, zero_order_hold
    from ehs_observer.eso import EsoSettings
    from ehs_observer.eso import design as eso_design
    from ehs_observer.kalman import linearise
    p = PlantParameters()
    a, b, c = linearise(p, KalmanSettings())
    for period in (1e-3, 5e-4, 2e-3):
        want = cont2discrete((a, b, c, np.zeros((1, 1))), period, method='zoh')
        got = zero_order_hold(a, b, period)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
        es = EsoSettings()
        e = eso_design(p, es, period)
        a3, b3, _ = linearise(p, KalmanSettings(operating_force_n=es.operating_force_n))
        a4 = np.zeros((4, 4))
        a4[:3, :3], a4[2, 3] = a3, 1.0
        b4 = np.vstack((b3, [[0.0]]))
        want4 = cont2discrete((a4, b4, e.c, np.zeros((e.c.shape[0], 1))), period, method='zoh')
        assert np.array_equal(e.ad, want4[0]) and np.array_equal(e.bu, want4[1].ravel())
        for fc in (0.3, 20.0, 50.0, 0.49 / period):
            num, den, _ = cont2discrete(([1.0], [1 / (2 * np.pi * fc), 1.0]), period,
                                        method='bilinear')
            n, d = num.ravel(), den.ravel()
            b0, b1, a1 = bilinear_low_pass(fc, period)
            # (cont2discrete goes through a state-space form, which loses digits at low
            # corners: its b0 and b1, equal in exact arithmetic, differ there by 1e-13)
            assert (b0, b1, a1) == pytest.approx((n[0] / d[0], n[1] / d[0], d[1] / d[0]),
                                                 rel=1e-12, abs=0)
            assert b0 == b1 and (b0 + b1) / (1.0 + a1) == pytest.approx(1.0, rel=1e-14)
