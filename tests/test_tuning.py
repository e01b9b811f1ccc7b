"""Tuning sessions: the graph equals the twin, Dask graph workers (one killed) equal serial,
resume after SIGKILL, retry on a dead plant, score checks the log, and the session bag reads
back."""
from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import cli_process
import numpy as np
import pytest
from dask_kill import KillsOneMidTask

from ehs_episodes.episode import EpisodeSpec
from ehs_pso_tuner.distributed import graphs_on_worker
from ehs_pso_tuner.evaluators import GraphEvaluator, TwinEvaluator
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.session import run_session
from ehs_pso_tuner.session_log import Candidate, Outcome, SessionLog, read_log
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings

ROOT = Path(__file__).resolve().parents[1]
SMALL = TuningSettings(episode=EpisodeSpec(duration_s=0.3, mode='kalman', noise=True, seed=2),
                       pso=PsoSettings(particles=3, iterations=2, seed=11))


def _results(session: Path) -> dict[tuple[int, int], tuple[list[float], float]]:
    return {(e.iteration, e.particle): (e.gains, e.fitness) for e in read_log(session)}


@pytest.fixture(scope='module')
def twin_reference(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp('twin') / 'session'
    run_session(path, SMALL, TwinEvaluator)
    return path


def test_twin_session_log_and_bag(twin_reference: Path) -> None:
    from rosbags.highlevel import AnyReader

    from ehs_episodes.bag_io import typestore
    entries = read_log(twin_reference)
    assert len(entries) == 6
    assert [e.best_fitness for e in entries] == list(np.minimum.accumulate(
        [e.fitness for e in entries]))
    with AnyReader([twin_reference / 'log'], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == '/ehs/tuning/evaluation']
        msgs = [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(conns)]
    assert [(m.iteration, m.particle, m.fitness) for m in msgs] == \
        [(e.iteration, e.particle, e.fitness) for e in entries]
    assert msgs[0].pbest_mode == 'personal' and msgs[0].fitness_kind == 'itae'
    # A finished session's log has its final name, inside and out.
    assert [p.name for p in (twin_reference / 'log').glob('*.mcap')] == ['log.mcap']
    assert 'log.mcap' in (twin_reference / 'log' / 'metadata.yaml').read_text()
    assert not (twin_reference / '.log-writing').exists()


class KillingAWorker(KillsOneMidTask):
    """SIGKILLs the Dask worker process running candidate (1, 0), mid-task (its graph
    instance dies with it): the task must run again on a graph elsewhere."""

    domains: list[str] = []  # the ROS domain of each worker with a graph, at the end

    def evaluate(self, candidates, session, done) -> None:
        super().evaluate(candidates, session, done)
        KillingAWorker.domains = sorted(domain for domain, graphs in self.client.run(
            graphs_on_worker).values() if graphs)


def test_graph_session_equals_the_twin_and_dask_workers_equal_serial(
        ros, tmp_path: Path, twin_reference: Path) -> None:
    """Serially on one graph here, and on two Dask workers, each with a graph instance in a
    ROS domain of its own, one of them killed mid-session: the twin's result every time."""
    serial, parallel = tmp_path / 'serial', tmp_path / 'parallel'
    run_session(serial, SMALL, GraphEvaluator)
    from dataclasses import replace
    KillsOneMidTask.marker, KillsOneMidTask.killed = str(tmp_path / 'stalled.pid'), []
    run_session(parallel, replace(SMALL, backend=BackendOptions(workers=2)), KillingAWorker)
    assert KillsOneMidTask.killed, 'the task meant to stall never started'
    assert KillsOneMidTask.killed[0][1]  # the worker was in the middle of a task
    domains = KillingAWorker.domains
    assert domains and len(set(domains)) == len(domains), domains
    assert os.environ['ROS_DOMAIN_ID'] not in domains
    ref = _results(twin_reference)
    for path in (serial, parallel):
        got = _results(path)
        assert got.keys() == ref.keys()
        for key, (gains, fitness) in ref.items():
            assert got[key][0] == gains
            assert got[key][1] == pytest.approx(fitness, rel=1e-9, abs=1e-9)
    out = cli_process.run('score', str(serial))
    assert out.returncode == 0 and '6 re-scored' in out.stdout, out.stdout + out.stderr
    from test_replay import check_session_replay
    check_session_replay(serial, '/replay_graph_session')


@pytest.fixture(scope='module')
def bagged_twin_session(tmp_path_factory) -> Path:
    from dataclasses import replace
    path = tmp_path_factory.mktemp('bagged') / 'session'
    run_session(path, replace(SMALL, backend=BackendOptions(kind='twin', twin_bags=True)),
                TwinEvaluator)
    return path


def _tamper(session: Path, how: str) -> None:
    log = session / 'evaluations.jsonl'
    lines = log.read_text().splitlines()
    first = json.loads(lines[0])
    if how == 'fitness':
        first['fitness'] += 1.0
    elif how == 'fitness and bag':
        first['fitness'] -= 1.0
        first['bag'] = ''
    elif how == 'gains':
        first['gains'][0] += 1.0
    elif how == 'status':
        first['status'] = 'ok, trust me'
    if how == 'session bag short':  # the session bag rewritten from all but the last line
        from ehs_pso_tuner.session_bag import write_session_bag
        log.write_text('\n'.join(lines[:-1]) + '\n')
        write_session_bag(session, TuningSettings.from_json(json.loads(
            (session / 'settings.json').read_text())))
        first = json.loads(lines[0])
    if how == 'first line':
        lines[0] = lines[0][:40] + '#' + lines[0][41:]
    elif how == 'line removed':
        del lines[2]
    else:
        lines[0] = json.dumps(first)
    log.write_text('\n'.join(lines) + '\n')


@pytest.mark.parametrize('how, words', [
    ('fitness', r'line 1 \(evaluation 0, episodes/it0000_p0\): logged fitness'),
    ('fitness and bag', r'line 1 \(evaluation 0, no bag\): no bag, but this session keeps'),
    ('first line', r'line 1 is not a complete evaluation'),
    ('gains', r'line 1 .*: logged gains \[\d+\.\d+, .* but the bag recorded'),
    ('status', r'line 1: evaluations.jsonl has .* the session bag'),
    ('line removed', r'line 3 is evaluation 3, expected 2'),
    ('session bag short', r'session bag: \d+ evaluations, evaluations.jsonl \d+'),
])
def test_score_fails_on_every_tampering_naming_the_line(bagged_twin_session: Path,
                                                       tmp_path: Path, how: str,
                                                       words: str) -> None:
    import re
    import shutil

    from ehs_pso_tuner.session_check import check_session
    assert check_session(bagged_twin_session, log=lambda _m: None).problems == []
    session = tmp_path / 'tampered'
    shutil.copytree(bagged_twin_session, session)
    _tamper(session, how)
    problems = check_session(session, log=lambda _m: None).problems
    assert any(re.search(words, p) for p in problems), problems


@pytest.mark.graph
def test_score_exits_1_on_a_tampered_session(bagged_twin_session: Path, tmp_path: Path) -> None:
    import shutil
    session = tmp_path / 'tampered'
    shutil.copytree(bagged_twin_session, session)
    ok = cli_process.run('score', str(session))
    assert ok.returncode == 0 and '0 problems' in ok.stdout, ok.stdout + ok.stderr
    _tamper(session, 'fitness and bag')
    out = cli_process.run('score', str(session))
    assert out.returncode == 1 and 'no bag, but' in out.stdout, out.stdout + out.stderr


def test_resume_after_sigkill_mid_episode(ros, tmp_path: Path, twin_reference: Path) -> None:
    """Kill the tuner (and with it its graph) in the middle of an episode, resume, compare."""
    session = tmp_path / 'killed'
    args = ['tune', '--particles', '3',
            '--iterations', '2', '--duration', '0.3', '--mode', 'kalman', '--seed', '2',
            '--pso-seed', '11', '--session', str(session)]
    env = {**os.environ, 'ROS_DOMAIN_ID': str((int(os.environ['ROS_DOMAIN_ID']) + 7) % 90 + 10)}
    # (its output to a file: a full pipe would block the tuner)
    proc = cli_process.start(args, tmp_path / 'tuner.log', env=env)
    try:
        deadline = time.monotonic() + 120
        # Wait for two logged evaluations and the third episode's bag being written.
        while time.monotonic() < deadline:
            if len(read_log(session)) >= 2 and (session / 'episodes' / 'it0000_p2').exists():
                break
            assert proc.poll() is None, (tmp_path / 'tuner.log').read_text()
            time.sleep(0.01)
        else:
            pytest.fail('the session never reached its third episode')
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    before = read_log(session)
    assert 2 <= len(before) < 6
    out = cli_process.run('tune', '--resume', str(session), env=env, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    after = read_log(session)
    assert len(after) == 6
    assert [(e.iteration, e.particle, e.fitness) for e in after[:len(before)]] == \
        [(e.iteration, e.particle, e.fitness) for e in before]   # nothing re-run or lost
    ref = _results(twin_reference)
    got = _results(session)
    for key, (gains, fitness) in ref.items():
        assert got[key][0] == gains and got[key][1] == pytest.approx(fitness, rel=1e-9)
    summary = json.loads((session / 'summary.json').read_text())
    assert summary['new_evaluations'] == 6 - len(before)


def test_a_dead_plant_is_retried_on_a_fresh_instance(ros, tmp_path: Path,
                                                     twin_reference: Path) -> None:
    from dataclasses import replace
    settings = replace(SMALL, pso=PsoSettings(particles=1, iterations=1, seed=11))
    ev = GraphEvaluator(settings)
    try:
        worker = ev.graph
        real = worker.runner.run_episode

        def run_and_kill_plant(spec, bag, **kw):
            plant = worker.procs.procs['plant_sim']
            worker.runner.run_episode = real  # only the first attempt
            return real(spec, bag, on_started=lambda _n: os.killpg(plant.pid, signal.SIGKILL),
                        **kw)

        worker.runner.run_episode = run_and_kill_plant
        gains = tuple(read_log(twin_reference)[0].gains)
        outcomes = []
        ev.evaluate([Candidate(0, 0, 0, gains)], tmp_path, lambda c, o: outcomes.append(o))
        assert worker.restarts == 1
        assert outcomes[0].status == 'ok'
        assert outcomes[0].fitness == pytest.approx(read_log(twin_reference)[0].fitness,
                                                    rel=1e-9)
    finally:
        ev.close()


def test_a_candidate_that_fails_the_loop_is_scored_once_not_retried(ros, tmp_path: Path) -> None:
    """A diverging observer (these gains) is the candidate's result: the same penalty and
    reason in the twin and on the graph, and no fresh graph tried for it."""
    from dataclasses import replace
    settings = replace(SMALL, episode=replace(SMALL.episode, duration_s=1.0, seed=0),
                       pso=PsoSettings(particles=1, iterations=1, seed=11))
    candidate = Candidate(0, 0, 0, (8732.4, 47.1, 43.3))
    twin: list = []
    TwinEvaluator(settings).evaluate([candidate], tmp_path, lambda c, o: twin.append(o))
    ev = GraphEvaluator(settings)
    graph: list = []
    try:
        ev.evaluate([candidate], tmp_path, lambda c, o: graph.append(o))
        assert ev.graph.restarts == 0
    finally:
        ev.close()
    for o in (twin[0], graph[0]):
        assert o.fitness == settings.penalty
        assert o.status.startswith('penalty: safe_hold: ') and 'sample 277' in o.status


@pytest.mark.graph
@pytest.mark.pure
def test_each_log_line_is_one_write_call(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The guarantee the SIGKILL test below relies on, checked where a kill cannot show it:
    every evaluation reaches the file in exactly one write(2) carrying one whole line (a kill
    between two writes would leave a torn line that read_log drops, or worse, merges)."""
    log = SessionLog(tmp_path, [])
    calls: list[bytes] = []
    real_write = os.write

    def spy(fd: int, data: bytes) -> int:
        if fd == log._fd:
            calls.append(bytes(data))
        return real_write(fd, data)
    monkeypatch.setattr(os, 'write', spy)
    for k in range(3):
        log.append(Candidate(k, 0, k, (1000.0 + k, 500.0, 100.0)), Outcome(10.0 - k))
    log.close()
    assert len(calls) == 3
    for k, data in enumerate(calls):
        assert data.endswith(b'\n') and data.count(b'\n') == 1
        assert json.loads(data)['evaluation'] == k
    assert [e.fitness for e in read_log(tmp_path)] == [10.0, 9.0, 8.0]


@pytest.mark.graph
def test_a_killed_tuner_leaves_every_log_line_whole(tmp_path: Path) -> None:
    """SIGKILL of a twin session at random moments: each evaluation line is whole or absent,
    and the resumed session ends as an uninterrupted one. The resumes run on the graph (this
    run's backend): it logs one candidate at a time, so the kills land inside iterations,
    where the twin logs a whole swarm at once."""
    import random
    args = ['--twin', '--particles', '5', '--iterations', '6', '--duration', '0.2',
            '--mode', 'kalman', '--pso-seed', '3']
    whole = tmp_path / 'whole'
    ref = cli_process.run('tune', *args, '--session', str(whole), timeout=300)
    assert ref.returncode == 0, ref.stderr
    session = tmp_path / 'killed'
    rng = random.Random(5)
    for kill in range(3):
        cmd = ['tune', '--resume', str(session)] if kill else \
            ['tune', *args, '--session', str(session)]
        proc = cli_process.start(cmd, tmp_path / f'tuner{kill}.log')
        before = len(read_log(session)) if (session / 'evaluations.jsonl').exists() else 0
        target = before + rng.randint(1, 6)
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            if (session / 'evaluations.jsonl').exists() and \
                    len(read_log(session)) >= target:
                break
            time.sleep(rng.uniform(0.0, 0.01))
        proc.send_signal(signal.SIGKILL)
        # ended by the kill (or done before it), never by an error of its own
        assert proc.wait(10) in (0, -signal.SIGKILL), (tmp_path / f'tuner{kill}.log').read_text()
        text = (session / 'evaluations.jsonl').read_text()
        assert text.endswith('\n') and len(read_log(session)) == text.count('\n')
    done = cli_process.run('tune', '--resume', str(session), timeout=300)
    assert done.returncode == 0, done.stderr
    assert _results(session) == _results(whole)
    assert len(read_log(session)) == len(read_log(whole))  # nothing run twice


def test_a_resumed_session_keeps_what_decides_its_result_and_takes_how_to_run() -> None:
    """The one merge the CLI describes and the session runs: the saved episode, fitness,
    swarm, rig, clock and plant; this run's backend, deployment and where the device is."""
    import dataclasses

    from ehs_episodes.graph_options import Deployment, GraphOptions, Rig
    from ehs_pso_tuner.session_settings import resumed_settings
    saved = TuningSettings(episode=EpisodeSpec(duration_s=0.5, mode='kalman'),
                           pso=PsoSettings(particles=5, iterations=3, seed=4), fitness='iae',
                           backend=BackendOptions(kind='graph', graph=GraphOptions(
                               rig=Rig.BRIDGE, device='10.0.0.2:47111', key_file='/k',
                               plant='paper')))
    now = TuningSettings(episode=EpisodeSpec(duration_s=2.0), pso=PsoSettings(particles=7),
                         backend=BackendOptions(kind='graph', workers=1, graph=GraphOptions(
                             deployment='loop', rig='bridge', key_file='/other',
                             rt_priority=20)))
    r = resumed_settings(saved, now)
    assert (r.episode, r.pso, r.fitness) == (saved.episode, saved.pso, saved.fitness)
    g = r.backend.graph
    assert (g.rig, g.device, g.plant) == (Rig.BRIDGE, '10.0.0.2:47111', 'paper')
    assert (g.deployment, g.key_file, g.rt_priority) == (Deployment.LOOP, '/other', 20)
    assert r.backend == dataclasses.replace(now.backend, graph=g)
    assert resumed_settings(saved, r) == r  # merging again changes nothing
