"""Robust sessions: the rules, the scenario set, and a twin session over scenarios whose every
scenario is logged, re-scored from its bag by ``./ehs score``, and resumed exactly. No ROS."""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from ehs_common.parameters import ParameterError
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_pso_tuner.evaluators import TwinEvaluator
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.robust import RobustSettings
from ehs_pso_tuner.session import fitness_of, run_session
from ehs_pso_tuner.session_check import check_session
from ehs_pso_tuner.session_log import read_log
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings

VARY = (('bulk_modulus_pa', 0.3), ('valve_flow_gain_m3_per_s_v', 0.2))


@pytest.mark.parametrize('rule, expect', [('mean', 5.5), ('worst', 10.0), ('cvar:0.2', 9.5),
                                          ('cvar:0.25', 9.0), ('cvar:1', 5.5)])
def test_the_rules(rule: str, expect: float) -> None:
    # cvar:0.25 of ten scores: the worst ceil(2.5) = 3 of them, (10 + 9 + 8) / 3
    scores = [3.0, 10.0, 1.0, 7.0, 2.0, 9.0, 4.0, 8.0, 6.0, 5.0]
    assert RobustSettings(rule=rule).aggregate(scores) == pytest.approx(expect)


def test_failures_then_cvar_ranks_by_failed_scenarios_first_then_by_the_cvar() -> None:
    rule, penalty = RobustSettings(rule='failures-then-cvar:0.5'), 1e9

    def f(scores: list[float], failed: list[bool]) -> float:
        return rule.aggregate(scores, failed, penalty)
    good = [20.0, 21.0, 22.0, 23.0]
    assert f(good, [False] * 4) == RobustSettings(rule='cvar:0.5').aggregate(good) == 22.5
    none_failed_but_poor = f([900.0, 950.0, 990.0, 999.0], [False] * 4)
    one_failed = f([20.0, 21.0, 22.0, penalty], [False, False, False, True])
    two_failed = f([20.0, 21.0, penalty, penalty], [False, False, True, True])
    all_failed = f([penalty] * 4, [True] * 4)
    assert f(good, [False] * 4) < none_failed_but_poor < one_failed < two_failed < all_failed
    # Among equal failure counts the CVaR decides (at level 1: the mean of all three).
    c = RobustSettings(rule='failures-then-cvar:1')
    assert c.aggregate([20.0, 21.0, penalty], [False, False, True], penalty) < \
        c.aggregate([20.0, 500.0, penalty], [False, False, True], penalty)
    with pytest.raises(ValueError, match='failed flag per score'):
        rule.aggregate(good)


@pytest.mark.parametrize('bad, why', [
    ({'rule': 'median'}, 'mean, worst, cvar:ALPHA or failures-then-cvar:ALPHA'),
    ({'rule': 'cvar'}, 'cvar:ALPHA'), ({'rule': 'failures-then-cvar'}, 'cvar:ALPHA'),
    ({'rule': 'failures-then-cvar:2'}, 'in \\(0, 1\\]'),
    ({'rule': 'cvar:0'}, 'in \\(0, 1\\]'), ({'rule': 'cvar:1.5'}, 'in \\(0, 1\\]'),
    ({'rule': 'worst:0.2'}, 'mean, worst, cvar'), ({'seeds': (1, 2)}, 'need a rule'),
    ({'rule': 'mean', 'plant_draws': 3}, 'need ranges'),
    ({'rule': 'mean', 'plant_draws': 3, 'vary': (('bulk_modulus_pa', 1.5),)}, 'in \\(0, 1\\)'),
])
def test_bad_robust_settings_are_refused_with_the_reason(bad: dict, why: str) -> None:
    with pytest.raises(ParameterError, match=why):
        RobustSettings(**bad)


def test_robust_sessions_run_in_the_twin_only() -> None:
    with pytest.raises(ParameterError, match='run in the twin'):
        TuningSettings(robust=RobustSettings(rule='mean'))  # the graph backend


def test_the_scenario_set_moves_only_the_simulated_plant() -> None:
    nominal = GraphRecords.for_graph(GraphOptions(plant='rig'))
    robust = RobustSettings(rule='mean', plant_draws=4, vary=VARY, seeds=(0, 5),
                            references=('step:1000', 'square:200:1800:1'))
    scenarios = robust.scenarios(nominal, 0, 'step:1500')
    assert len(scenarios) == 4 * 2 * 2 and [s.index for s in scenarios] == list(range(16))
    assert {(s.seed, s.reference) for s in scenarios} == {
        (a, b) for a in (0, 5) for b in ('step:1000', 'square:200:1800:1')}
    draws = {s.plant_values for s in scenarios}
    assert len(draws) == 4
    for values in draws:
        for (name, fraction), (got_name, value) in zip(VARY, values, strict=True):
            assert got_name == name
            assert abs(value / getattr(nominal.plant, name) - 1.0) <= fraction
    moved = scenarios[0].records(nominal)
    assert moved.plant.bulk_modulus_pa == dict(scenarios[0].plant_values)['bulk_modulus_pa']
    # The observer and the controller keep the model the gains are tuned on.
    assert moved.observer_plant == nominal.observer_plant
    assert moved.controller_plant == nominal.controller_plant
    assert robust.scenarios(nominal, 0, 'step:1500') == scenarios  # fixed by the settings
    nominal_only = RobustSettings(rule='worst').scenarios(nominal, 7, 'step:1500')
    assert [(s.seed, s.reference, s.plant_values) for s in nominal_only] == [
        (7, 'step:1500', ())]


def test_plant_draws_within_identified_intervals(tmp_path: Path) -> None:
    """Draws within identification's 95 % intervals (from the file ./ehs identify writes
    beside its parameter file), together with a relative range, each value once."""
    from ehs_identification.parameter_out import intervals_path, read_intervals
    nominal = GraphRecords.for_graph(GraphOptions(plant='rig'))
    params = tmp_path / 'identified.yaml'
    params.write_text('{}\n')
    intervals_path(params).write_text(json.dumps({'intervals': {
        'bulk_modulus_pa': {'value': 1.2e9, 'low': 1.1e9, 'high': 1.3e9},
        'coulomb_friction_n': {'value': 40.0, 'low': 35.0, 'high': 50.0}}}))
    intervals = read_intervals(params)
    assert intervals == (('bulk_modulus_pa', 1.1e9, 1.3e9), ('coulomb_friction_n', 35.0, 50.0))
    robust = RobustSettings(rule='mean', plant_draws=6, intervals=intervals,
                            vary=(('valve_flow_gain_m3_per_s_v', 0.1),))
    scenarios = robust.scenarios(nominal, 0, 'step:1000')
    assert len(scenarios) == 6
    kv = nominal.plant.valve_flow_gain_m3_per_s_v
    for sc in scenarios:
        values = dict(sc.plant_values)
        assert 1.1e9 <= values['bulk_modulus_pa'] <= 1.3e9
        assert 35.0 <= values['coulomb_friction_n'] <= 50.0
        assert abs(values['valve_flow_gain_m3_per_s_v'] / kv - 1.0) <= 0.1
        moved = sc.records(nominal)
        assert moved.effects.coulomb_friction_n == values['coulomb_friction_n']
    # A Latin hypercube: each of the 6 equal slices of an interval holds one draw.
    slices = sorted(int((dict(sc.plant_values)['bulk_modulus_pa'] - 1.1e9) / 0.2e9 * 6)
                    for sc in scenarios)
    assert slices == list(range(6))
    assert RobustSettings.from_json(robust.to_json()) == robust
    with pytest.raises(ParameterError, match='low < high'):
        RobustSettings(rule='mean', plant_draws=2, intervals=(('bulk_modulus_pa', 2.0, 1.0),))
    with pytest.raises(ParameterError, match='varies once'):
        RobustSettings(rule='mean', plant_draws=2, intervals=intervals,
                       vary=(('bulk_modulus_pa', 0.1),))
    with pytest.raises(ParameterError, match='written by ./ehs identify'):
        read_intervals(tmp_path / 'other.yaml')


ROBUST = TuningSettings(
    episode=EpisodeSpec(duration_s=0.3, mode='measured', derivative_cutoff_hz=50.0),
    pso=PsoSettings(particles=3, iterations=2, seed=4),
    backend=BackendOptions(kind='twin', twin_bags=True, graph=GraphOptions(plant='rig')),
    robust=RobustSettings(rule='cvar:0.5', plant_draws=2, vary=VARY, seeds=(1, 2)))


def test_a_robust_session_logs_every_scenario_and_score_rechecks_them(tmp_path: Path) -> None:
    session = tmp_path / 's'
    settings = dataclasses.replace(ROBUST, pso=dataclasses.replace(ROBUST.pso, iterations=1))
    r = run_session(session, settings, TwinEvaluator)
    entries = read_log(session)
    assert len(entries) == 3 and r.evaluations == 3
    nominal = GraphRecords.for_graph(ROBUST.backend.graph)
    scenarios = ROBUST.robust.scenarios(nominal, ROBUST.episode.seed, ROBUST.episode.reference)
    e = entries[0]
    assert [s['scenario'] for s in e.scenarios] == [0, 1, 2, 3]
    # Each scenario's score is its own episode's (run here again, independently of the
    # evaluator), and the fitness the rule's: the worst half's mean.
    for logged, sc in zip(e.scenarios, scenarios, strict=True):
        spec = dataclasses.replace(ROBUST.spec(Gains(*e.gains)), seed=sc.seed)
        assert logged['fitness'] == fitness_of(run_twin(spec, sc.records(nominal)),
                                               ROBUST).fitness
    worst_half = sorted((s['fitness'] for s in e.scenarios), reverse=True)[:2]
    assert e.fitness == pytest.approx(float(np.mean(worst_half)), rel=1e-15)
    assert len({s['fitness'] for s in e.scenarios}) == 4  # the scenarios do differ
    assert not any(s['failed'] for s in e.scenarios)
    check = check_session(session, log=lambda _m: None)
    assert check.problems == [] and check.rescored == 3 * 4
    # A scenario's score changed in the log is found, with its line and scenario.
    log = session / 'evaluations.jsonl'
    lines = log.read_text().splitlines()
    first = json.loads(lines[0])
    first['scenarios'][2]['fitness'] *= 1.5
    log.write_text('\n'.join([json.dumps(first), *lines[1:]]) + '\n')
    problems = check_session(session, log=lambda _m: None).problems
    assert any(p.startswith('line 1 (evaluation 0), scenario 2') and 'the bag gives' in p
               for p in problems), problems
    assert any(p.startswith('line 1 (evaluation 0): logged fitness') for p in problems)


def test_a_robust_session_resumes_exactly(tmp_path: Path) -> None:
    settings = dataclasses.replace(ROBUST, backend=dataclasses.replace(ROBUST.backend,
                                                                       twin_bags=False))
    whole = run_session(tmp_path / 'whole', settings, TwinEvaluator)

    class Stopping(TwinEvaluator):
        left = 4

        def evaluate(self, candidates, session, done) -> None:
            def counted(c, o) -> None:
                if Stopping.left == 0:
                    raise KeyboardInterrupt
                Stopping.left -= 1
                done(c, o)
            super().evaluate(candidates, session, counted)

    with pytest.raises(KeyboardInterrupt):
        run_session(tmp_path / 'stopped', settings, Stopping)
    again = run_session(tmp_path / 'stopped', settings, TwinEvaluator, resume=True)
    assert again.new_evaluations == 2
    assert (again.best_gains, again.best_fitness) == (whole.best_gains, whole.best_fitness)
    assert [(e.gains, e.fitness, e.scenarios) for e in read_log(tmp_path / 'stopped')] == \
        [(e.gains, e.fitness, e.scenarios) for e in read_log(tmp_path / 'whole')]
    assert math.isfinite(again.best_fitness)


def test_a_failures_first_session_logs_each_failure_and_score_rechecks_the_count(
        tmp_path: Path) -> None:
    """A force limit no episode keeps: every scenario fails, is flagged so in the log, and the
    fitness is the count times (penalty + 1) plus the CVaR; a flag changed in the log is
    found."""
    session = tmp_path / 's'
    settings = dataclasses.replace(
        ROBUST, force_limit_n=10.0, pso=dataclasses.replace(ROBUST.pso, iterations=1),
        robust=dataclasses.replace(ROBUST.robust, rule='failures-then-cvar:0.5'))
    run_session(session, settings, TwinEvaluator)
    e = read_log(session)[0]
    assert [s['failed'] for s in e.scenarios] == [True] * 4
    assert e.fitness == 4 * (settings.penalty + 1.0) + settings.penalty
    assert check_session(session, log=lambda _m: None).problems == []
    log = session / 'evaluations.jsonl'
    lines = log.read_text().splitlines()
    first = json.loads(lines[0])
    first['scenarios'][1]['failed'] = False
    log.write_text('\n'.join([json.dumps(first), *lines[1:]]) + '\n')
    problems = check_session(session, log=lambda _m: None).problems
    assert any(p.startswith('line 1 (evaluation 0): logged fitness') for p in problems)
