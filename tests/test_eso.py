"""The extended-state observer's core (issue 26): its gain against the Kalman recursion run to
its limit, and its lumped-error estimate against solve_ivp of a rig whose pressure dynamics
the model gets wrong by a known amount."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ehs_common.parameters import ParameterError, PlantParameters, validated
from ehs_observer.eso import EsoSettings, EsoStates, design
from ehs_observer.kalman import KalmanSettings, KalmanStates, linearise
from ehs_observer.state_step import ObserverStep

pytestmark = pytest.mark.pure
PERIOD_S = 1e-3
PLANT = PlantParameters()


@pytest.mark.parametrize('pressure_noise_n', [0.0, 100.0])
def test_the_gain_is_the_kalman_recursions_limit(pressure_noise_n: float) -> None:
    """The time-varying Kalman filter of the same model, iterated from a vague prior, ends at
    the design's steady-state covariance and gain; the error dynamics are stable."""
    s = EsoSettings(pressure_noise_n=pressure_noise_n)
    d = design(PLANT, s, PERIOD_S)
    q = s.process_noise_v ** 2 * np.outer(d.bu, d.bu)
    q[3, 3] += s.disturbance_noise ** 2 * PERIOD_S
    r = np.diag([s.measurement_noise_n ** 2] + [pressure_noise_n ** 2] * (pressure_noise_n > 0))
    p = np.diag([1e4, 1e10, 1e8, 1e10])
    for _ in range(20_000):
        k = p @ d.c.T @ np.linalg.inv(d.c @ p @ d.c.T + r)
        p = d.ad @ (np.eye(4) - k @ d.c) @ p @ d.ad.T + q
    k = p @ d.c.T @ np.linalg.inv(d.c @ p @ d.c.T + r)
    np.testing.assert_allclose(k, d.gain, rtol=1e-6, atol=1e-12)
    assert np.all(np.abs(d.poles()) < 1.0)
    assert d.gain.shape == (4, 1 + (pressure_noise_n > 0))


@pytest.mark.parametrize('pressure_noise_n', [0.0, 100.0])
def test_the_lumped_error_is_found_on_a_rig_the_model_gets_wrong(pressure_noise_n: float) -> None:
    """The linearised model with a constant 2 kN/s the valve does not explain in x3' (a leak,
    a wrong bulk modulus: issue 26), integrated by solve_ivp at 1e-12: the observer's d settles
    on it and its x1, x2, x3 on the rig's; the Kalman observer of the same model, without d,
    keeps an innovation that does not go away."""
    d0 = 2000.0
    a, _b, _c = linearise(PLANT, KalmanSettings())
    f0 = 1000.0
    x0 = np.array([f0, 0.0, f0])
    t = np.arange(3000) * PERIOD_S
    sol = solve_ivp(lambda _t, x: a @ x + np.array([0.0, 0.0, d0]), (0.0, t[-1]), x0,
                    t_eval=t, method='DOP853', rtol=1e-12, atol=1e-9)
    truth = sol.y.T
    eso = EsoStates(PLANT, PERIOD_S, EsoSettings(pressure_noise_n=pressure_noise_n))
    kal = KalmanStates(PLANT, PERIOD_S, KalmanSettings())
    eso.reset(f0)
    kal.reset(f0)
    area = PLANT.area_head_m2  # the net force as the pressures give it: P1 alone, P2 = 0
    nus = []
    for x in truth:
        est = eso.update(x[0], x[2] / area, 0.0, 0.0)
        nus.append(kal.update(x[0], 0.0, 0.0, 0.0).innovation_n)
    assert eso.disturbance_n_per_s == pytest.approx(d0, rel=1e-6)
    np.testing.assert_allclose(est[:3], truth[-1], rtol=1e-7)
    assert abs(est.innovation_n) < 1e-6
    assert min(abs(n) for n in nus[-500:]) > 1e-3  # the Kalman never catches up


def test_it_is_a_state_source_the_observer_step_predicts_over_gaps() -> None:
    """Through the observer's step, readings 20-24 lost: the step moves it over them."""
    step = ObserverStep(EsoStates(PLANT, PERIOD_S, EsoSettings()), 'applied')
    step.reset(500.0)
    for k in [j for j in range(40) if not 20 <= j < 25]:
        (s,) = step.measurement(k, 500.0 + k, 0.0, 0.0, applied_v=0.5)
        assert s.valid
    assert step.counts['lost_predicted'] == 5


def test_a_design_without_a_disturbance_bandwidth_is_refused() -> None:
    with pytest.raises(ParameterError, match='disturbance_noise'):
        validated(dataclasses.replace(EsoSettings(), disturbance_noise=0.0))


@pytest.mark.parametrize('bulk, flow', [(0.7, 1.3), (1.3, 0.7), (0.7, 0.7), (1.3, 1.3)])
def test_on_a_rig_30_percent_off_the_eso_loop_holds_where_the_kalman_loop_fails(
        bulk: float, flow: float) -> None:
    """The rig plant's bulk modulus and flow gain +/-30 % (the nodes keep the nominal model),
    reproduce's Kalman gains on a 2 s step: the paper's Kalman loop ends in the safe hold; the
    ESO loop completes within ITAE 28 N s^2 with no steady-state error left, where eq 12 on
    the same estimates (compensation off) keeps 12-15 N of it."""
    from ehs_common.outcomes import EpisodeEnd
    from ehs_common.parameters import replace_validated
    from ehs_controller.backstepping import Gains
    from ehs_episodes.episode import EpisodeSpec
    from ehs_episodes.graph_options import GraphOptions
    from ehs_episodes.node_parameters import GraphRecords
    from ehs_episodes.twin_batch import BatchEpisode, run_twin_batch
    rig = GraphRecords.for_graph(GraphOptions(plant='rig'))
    p = rig.plant
    records = dataclasses.replace(rig, plant=replace_validated(
        p, bulk_modulus_pa=p.bulk_modulus_pa * bulk,
        valve_flow_gain_m3_per_s_v=p.valve_flow_gain_m3_per_s_v * flow))
    gains = Gains(3592.0, 500.0, 100.0)
    kalman, eso, plain = run_twin_batch([
        BatchEpisode(EpisodeSpec(gains=gains, mode=mode, compensate_disturbance=comp), records)
        for mode, comp in (('kalman', True), ('eso', True), ('eso', False))])
    assert kalman.end is EpisodeEnd.SAFE_HOLD
    assert eso.end.ok and plain.end.ok
    m, m_plain = eso.metrics(), plain.metrics()
    assert m.itae_n_s2 < 28.0 and m.itae_n_s2 < 0.8 * m_plain.itae_n_s2
    assert abs(m.steady_state_error_n) < 1.0 < 10.0 < abs(m_plain.steady_state_error_n)
