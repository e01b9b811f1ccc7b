"""The compiled deployment end to end: realtime episodes whose every sample runs in the
compiled loop, recorded through the nodes' topics, equal to the twin to the last bit; the
controller's gains and reference and the observer's mode taken at runtime at one sample
boundary; what the loop cannot take refused; a continuous episode run until it is stopped."""
from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from ehs_interfaces.msg import EpisodeStatus
from ehs_interfaces.msg import Reference as ReferenceMsg
from std_srvs.srv import Trigger

from ehs_common import topics
from ehs_common.model import ReducedModel
from ehs_common.outcomes import EpisodeEnd
from ehs_common.parameters import PlantParameters
from ehs_common.ros_shell import LOOP_QOS
from ehs_controller.backstepping import BacksteppingController, Gains, Reference
from ehs_episodes.bag_io import _messages_rosbags, bag_topic, read_episode, typestore
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.graph import EpisodeRunner, GraphError
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.processes import GraphProcesses
from ehs_episodes.rt_loop import TABLE_ROWS
from ehs_episodes.twin import run_twin

pytestmark = pytest.mark.graph

RT_PRIORITY = 20  # the loop thread's; the rest of its process stays at normal priority
# 1 kHz, noise on: the loop's numbers do not depend on its timing (the simulated plant
# advances one period a sample), so any episode it completes is the twin's.
SPEC = EpisodeSpec(gains=Gains(2681.0, 500.0, 100.0), duration_s=0.5, period_s=1e-3,
                   mode='kalman', reference='step:1000', noise=True, seed=3)


@pytest.fixture(scope='module')
def graph(ros, tmp_path_factory):
    """One compiled graph for the module (its start-up is most of a test's time). Watchdogs
    of 1 s: what ends an episode on a loaded machine is a wake-up that late, and what is tested
    here is the loop's arithmetic and its parameters, not the machine."""
    watchdogs = tmp_path_factory.mktemp('compiled') / 'watchdogs.yaml'
    watchdogs.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'safety': {
        'command_timeout_periods': 1000, 'measurement_timeout_periods': 1000}}}}))
    ns = '/compiled'
    procs = GraphProcesses(namespace=ns, rig='sim', clock_mode='realtime',
                           deployment='compiled', params_file=str(watchdogs),
                           rt_priority=RT_PRIORITY)
    procs.start(SPEC)
    runner = EpisodeRunner(procs, ns)
    try:
        runner.wait_ready(120.0)
        yield runner, GraphRecords.from_file(str(watchdogs))
    finally:
        runner.close()
        procs.stop()


SCHED_FIFO = 1  # (sched(7); a thread's policy is field 41 of its /proc stat)


def _policies(pid: int) -> list[int]:
    """The scheduling policy of each thread of process ``pid``."""
    out = []
    for task in Path(f'/proc/{pid}/task').iterdir():
        stat = (task / 'stat').read_text()
        out.append(int(stat[stat.rindex(')') + 2:].split()[38]))
    return out


def _assert_equal(got: EpisodeData, want: EpisodeData) -> None:
    assert len(got) == len(want)
    for c in EpisodeData.COLUMNS:
        np.testing.assert_array_equal(getattr(got, c), getattr(want, c), err_msg=c)


@pytest.mark.parametrize('mode, gains', [('kalman', Gains(2681.0, 500.0, 100.0)),
                                         ('measured', Gains(1500.0, 300.0, 60.0)),
                                         ('eso', Gains(2681.0, 500.0, 100.0))])
def test_a_compiled_episode_is_the_twins_to_the_last_bit(graph, tmp_path: Path, mode: str,
                                                          gains: Gains) -> None:
    """Each recorded column (the measurement, the state, the command, the reference, the
    truth, the valve's drive, the stamps) equals run_twin's for the same options and records,
    on one graph, episode after episode; the rig reports the loop's own deadline figures."""
    runner, records = graph
    spec = EpisodeSpec(gains=gains, duration_s=SPEC.duration_s, period_s=SPEC.period_s,
                       mode=mode, reference=SPEC.reference, noise=True, seed=SPEC.seed)
    policies: list[list[int]] = []
    pid = runner.processes.procs['compiled'].pid
    res = runner.run_episode(spec, tmp_path / 'bag',
                             on_started=lambda _n: policies.append(_policies(pid)))
    want = run_twin(spec, records)
    assert want.end.ok
    _assert_equal(res.data, want)
    # The loop thread alone under SCHED_FIFO (the executor, the publisher, DDS: normal); on a
    # machine that refuses it, none, and the rig says why.
    refused = res.rig['loop_warnings']
    assert policies[0].count(SCHED_FIFO) == (0 if refused else 1) < len(policies[0]), \
        (policies, refused)
    assert res.rig['deployment'] == 'compiled'
    assert int(res.rig['deadline_periods']) == spec.samples == int(res.rig['periods'])
    assert int(res.rig['ring_drops']) == 0
    # The loop's own commands, heard back on the topic for the recorder, are echoes.
    assert int(res.rig['commands_repeated']) == 0 < int(res.rig['commands_echoed'])
    if mode == 'eso':
        _assert_published_disturbance(tmp_path / 'bag', res.data, spec, records)


def _assert_published_disturbance(bag: Path, data: EpisodeData, spec: EpisodeSpec,
                                  records: GraphRecords) -> None:
    """The lumped error the loop published with each state is the observer's own estimate:
    EsoStates replayed on the recorded readings and commands, to the last bit."""
    from ehs_common import topics
    from ehs_controller.reference import ReferenceSignal
    from ehs_episodes.bag_io import _messages_rosbags
    from ehs_observer.eso import EsoStates
    got = [m.disturbance_n_per_s for _t, m in _messages_rosbags(bag, {'/ehs/state': topics.STATE})]
    eso = EsoStates(records.observer_plant, spec.period_s, records.eso)
    eso.reset(ReferenceSignal.parse(spec.reference).initial_force_n)
    want = [eso.update(data.force_n[k], data.p1_pa[k], data.p2_pa[k],
                       data.voltage_v[k - 1] if k else 0.0).disturbance_n_per_s
            for k in range(len(data.force_n))]
    assert got == want and any(want)


def test_gains_set_mid_episode_land_whole_at_one_sample(graph, tmp_path: Path) -> None:
    """The controller's gains, set while the compiled loop runs, reach it as one set at a
    sample boundary: every recorded command is the law's for its state with the old gains up
    to one sample and with the new ones from it (never a mix). So does a reference set after
    them: the recorded reference is the old one up to one sample and the new one from it, and
    the observer's mode after that: the recorded states are the Kalman observer's (its
    variance) up to one sample and the ESO's from it. A design change mid-episode is refused
    (the loop's estimators were built for the episode), and the episode goes on."""
    runner, _ = graph
    old, new = Gains(2681.0, 500.0, 100.0), Gains(1800.0, 350.0, 70.0)
    # (the ESO's lumped error not cancelled: every command is the bare law's)
    spec = EpisodeSpec(gains=old, duration_s=2.0, period_s=SPEC.period_s, mode='kalman',
                       reference=SPEC.reference, noise=True, compensate_disturbance=False)
    refused: list[Exception] = []

    def change(_samples: int) -> None:
        runner.set_gains(new.k1, new.k2, new.k3)
        runner.set_node_parameters(topics.CONTROLLER_NODE, {'reference': 'step:500'},
                                   'reference step:500')
        runner.set_node_parameters(topics.OBSERVER_NODE, {'mode': 'eso'}, 'mode eso')
        try:
            runner.set_node_parameters(topics.OBSERVER_NODE, {'derivative_cutoff_hz': 30.0},
                                       'derivative_cutoff_hz 30')
        except GraphError as exc:
            refused.append(exc)

    res = runner.run_episode(spec, tmp_path / 'bag', on_started=change)
    d = res.data
    assert d.end.ok and len(d) == spec.samples
    assert len(refused) == 1 and 'mid-episode' in str(refused[0])
    moved = int(np.argmax(d.reference_n == 500.0))  # the first sample of the new reference
    assert 0 < moved < len(d) - 10, moved
    assert np.all(d.reference_n[:moved] == 1000.0) and np.all(d.reference_n[moved:] == 500.0)
    variance = [tuple(m.variance) for _t, m in
                _messages_rosbags(tmp_path / 'bag', {'/ehs/state': topics.STATE})]
    assert len(variance) == len(d)
    switched = next(k for k, v in enumerate(variance) if v != variance[0])
    assert moved <= switched < len(d) - 10, (moved, switched)
    assert set(variance[switched:]) == {variance[switched]}
    model = ReducedModel.from_parameters(PlantParameters())

    def law(g: Gains) -> np.ndarray:
        c = BacksteppingController(model, g)
        return np.array([c.compute(x1, x2, x3, Reference(r)).voltage_v for x1, x2, x3, r in
                         zip(d.x1_n, d.x2_n_per_s, d.x3_n, d.reference_n, strict=True)])

    by_old, by_new = d.voltage_v == law(old), d.voltage_v == law(new)
    switch = int(np.argmin(by_old))  # the first sample the old gains did not make
    assert 0 < switch < len(d) - 10, switch
    assert by_old[:switch].all() and by_new[switch:].all()


def _spin_until(runner: EpisodeRunner, done: Callable[[], bool], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, 'timed out'
        runner.spin_once(0.02)


def test_a_continuous_episode_runs_past_its_tables_and_takes_a_new_reference(graph) -> None:
    """duration 0 in the compiled loop: it runs on past its tables' length (the publisher
    thread tops them up), takes a reference set after that at one sample (as published:
    1000 N up to one sample, 500 N from it), and ends at the rig's stop: completed, stopped
    by a service call, the valve at 0 V."""
    runner, _ = graph
    spec = EpisodeSpec(gains=SPEC.gains, duration_s=1.0, period_s=SPEC.period_s, mode='kalman',
                       reference='step:1000', noise=True)
    heard: list[tuple[int, float]] = []
    sub = runner.create_subscription(ReferenceMsg, topics.REFERENCE,
                                     lambda m: heard.append((m.sample, m.force_n)), LOOP_QOS)
    stop = runner.create_client(Trigger, topics.PLANT_STOP)
    try:
        runner.prepare(spec)
        assert runner.start(0.0) == 0
        _spin_until(runner, lambda: bool(heard) and heard[-1][0] > TABLE_ROWS + 200, 120.0)
        runner.set_node_parameters(topics.CONTROLLER_NODE, {'reference': 'step:500'},
                                   'reference step:500')
        _spin_until(runner, lambda: heard[-1][1] == 500.0, 30.0)
        asked = heard[-1][0]
        _spin_until(runner, lambda: heard[-1][0] > asked + 100, 30.0)
        future = stop.call_async(Trigger.Request())
        _spin_until(runner, lambda: future.done() and runner.status is not None and
                    runner.status.status != EpisodeStatus.RUNNING, 30.0)
    finally:
        runner.destroy_subscription(sub)
        runner.destroy_client(stop)
    status = runner.status
    assert status is not None and status.status == EpisodeStatus.COMPLETED, status
    assert status.reason == 'stopped by a service call' and status.samples > asked
    samples, forces = zip(*heard, strict=True)
    assert list(samples) == sorted(samples)
    moved = forces.index(500.0)
    assert set(forces[:moved]) == {1000.0} and set(forces[moved:]) == {500.0}
    assert samples[moved - 1] > TABLE_ROWS


def test_the_loop_starts_from_the_rest_the_reset_made(graph, tmp_path: Path) -> None:
    """The runner's reset force, not the reference's first one, is where the loop's plant and
    its observer start (as in every other deployment): at 300 N the plant's truth at sample 0
    is 300 N and the Kalman estimate starts there."""
    runner, _ = graph
    spec = EpisodeSpec(gains=SPEC.gains, duration_s=0.1, period_s=SPEC.period_s, mode='kalman',
                       reference=SPEC.reference, noise=False)
    d = runner.run_episode(spec, tmp_path / 'bag', initial_force_n=300.0).data
    assert d.true_force_n[0] == pytest.approx(300.0, abs=1e-6)
    assert d.x1_n[0] == pytest.approx(300.0, abs=1e-3)


def test_a_diverging_candidate_ends_in_a_safe_hold_at_the_twins_sample(graph,
                                                                        tmp_path: Path) -> None:
    """Gains that make the Kalman observer diverge: the loop holds 0 V and ends the episode
    as a safe hold (a result of the gains) at the sample the twin does, its bag the twin's."""
    runner, records = graph
    spec = EpisodeSpec(gains=Gains(8000.0, 50.0, 100.0), duration_s=0.5, period_s=SPEC.period_s,
                       mode='kalman', reference=SPEC.reference, seed=SPEC.seed)
    want = run_twin(spec, records)
    assert want.end is EpisodeEnd.SAFE_HOLD and 0 < len(want) < spec.samples
    with pytest.raises(GraphError) as err:
        runner.run_episode(spec, tmp_path / 'held')
    assert err.value.end is EpisodeEnd.SAFE_HOLD
    _assert_equal(read_episode(tmp_path / 'held'), want)
    # The recorded commands say which one was the hold: the last, and only it.
    from rosbags.highlevel import AnyReader
    with AnyReader([tmp_path / 'held'], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == bag_topic(topics.VALVE_COMMAND)]
        held = [m.sample for m in (reader.deserialize(raw, c.msgtype) for c, _t, raw in
                                   reader.messages(connections=conns)) if m.safe_hold]
    assert held == [len(want) - 1]


def test_a_safety_limit_ends_the_episode_as_in_the_twin_and_latches(ros, tmp_path: Path) -> None:
    """A force limit below the step: the loop's supervisor ends the episode at the twin's
    sample, and the rig latches the fault by its kind, as the other deployments' rig does."""
    limits = tmp_path / 'limits.yaml'
    limits.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'safety': {
        'force_limit_n': 800.0, 'command_timeout_periods': 1000,
        'measurement_timeout_periods': 1000}}}}))
    records = GraphRecords.from_file(str(limits))
    spec = EpisodeSpec(gains=SPEC.gains, duration_s=0.5, period_s=SPEC.period_s, mode='kalman',
                       reference=SPEC.reference, seed=SPEC.seed)
    want = run_twin(spec, records)
    assert want.end is EpisodeEnd.SAFETY_LIMIT and 0 < len(want) < spec.samples
    ns = '/compiled_limit'
    procs = GraphProcesses(namespace=ns, rig='sim', clock_mode='realtime',
                           deployment='compiled', params_file=str(limits))
    procs.start(spec)
    runner = EpisodeRunner(procs, ns)
    try:
        runner.wait_ready(120.0)
        with pytest.raises(GraphError) as err:
            runner.run_episode(spec, tmp_path / 'limited')
        assert err.value.end is EpisodeEnd.SAFETY_LIMIT
        assert runner.diagnostics[topics.PLANT_NODE]['fault'] == 'force'
        _assert_equal(read_episode(tmp_path / 'limited'), want)
    finally:
        runner.close()
        procs.stop()


def test_a_bridge_episode_runs_in_the_loop_thread_and_hands_the_link_back(ros,
                                                                          tmp_path: Path) -> None:
    """The bridge to a simulated device, compiled: each episode's samples are the device's
    readings answered from the loop thread (every sample a command, the last word 0 V), its
    rows numbered by the device's own counter; between episodes the node's receiver has the
    link again (the next reset is acknowledged, the numbering goes on with no replay)."""
    watchdogs = tmp_path / 'watchdogs.yaml'
    watchdogs.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'safety': {
        'command_timeout_periods': 1000, 'measurement_timeout_periods': 1000}}}}))
    ns = '/compiled_bridge'
    # (measured states: a simulated device in Python, on a loaded machine, holds an old
    # command now and then, which a Kalman observer may take for a divergence)
    spec = EpisodeSpec(gains=SPEC.gains, duration_s=0.3, period_s=SPEC.period_s,
                       mode='measured', reference=SPEC.reference)
    procs = GraphProcesses(namespace=ns, rig='bridge', deployment='compiled',
                           params_file=str(watchdogs), rt_priority=RT_PRIORITY)
    procs.start(spec)
    runner = EpisodeRunner(procs, ns)
    try:
        runner.wait_ready(120.0)
        sent = 0
        for i in range(2):
            res = runner.run_episode(spec, tmp_path / f'bag{i}')
            d, rig = res.data, res.rig
            assert d.end.ok and len(d) == spec.samples
            assert rig['deployment'] == 'compiled'
            assert not [k for k in rig if k.startswith('stage_')]  # (no fused stages here)
            assert int(rig['loop_packets_sent']) == spec.samples  # n - 1 commands, then 0 V
            assert int(rig['loop_send_failed']) == 0
            counter = d.rig_sample
            assert np.all(np.diff(counter) >= 1) and counter[0] > 0  # the device's own count
            assert np.isnan(d.true_force_n).all()  # (a rig has no ground truth)
            assert (int(rig['replayed']), int(rig['forged'])) == (0, 0)
            assert int(rig['packets_sent']) > sent + spec.samples  # the node's too: resets...
            sent = int(rig['packets_sent'])
    finally:
        runner.close()
        procs.stop()
