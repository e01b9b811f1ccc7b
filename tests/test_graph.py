"""The ROS graph as real processes: equals the twin, records readable bags, refuses bad gains,
and names a silent node. Each test graph runs under its own namespace in this run's domain."""
from __future__ import annotations

import dataclasses
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import EpisodeRunner
from ehs_episodes.processes import GraphError, GraphProcesses
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_batch import BatchEpisode, run_twin_batch

SPEC = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=0.5, noise=True, seed=7)


def _graph(deployment: str, namespace: str):
    procs = GraphProcesses(namespace=namespace, deployment=deployment)
    procs.start(SPEC)
    runner = EpisodeRunner(procs, namespace)
    try:
        runner.wait_ready(120.0)
        yield procs, runner
    finally:
        runner.close()
        procs.stop()


@pytest.fixture(scope='module')
def separate(ros):
    yield from _graph('separate', '/sep')


@pytest.fixture(scope='module')
def composed(ros):
    yield from _graph('composed', '/comp')


def _twin(spec: EpisodeSpec, records=None):
    """The per-sample twin's episode, checked equal to the last bit to the batched twin's."""
    from ehs_episodes.episode import EpisodeData
    from ehs_episodes.node_parameters import GraphRecords
    twin = run_twin(spec, records)
    (batch,) = run_twin_batch([BatchEpisode(spec, records or GraphRecords())])
    for column in EpisodeData.COLUMNS:
        np.testing.assert_array_equal(getattr(batch, column), getattr(twin, column), column)
    assert (batch.end, batch.notes) == (twin.end, twin.notes)
    return twin


def _assert_equals_twin(runner: EpisodeRunner, bag: Path, spec: EpisodeSpec = SPEC) -> None:
    res = runner.run_episode(spec, bag)
    twin = _twin(spec)
    assert res.samples == spec.samples == len(twin.force_n) == len(res.data.force_n)
    np.testing.assert_array_less(np.abs(res.data.force_n - twin.force_n), 1e-6)
    np.testing.assert_array_less(np.abs(res.data.true_force_n - twin.true_force_n), 1e-6)
    assert res.data.metrics().itae_n_s2 == pytest.approx(twin.metrics().itae_n_s2, abs=1e-9)
    assert not res.data.notes


def test_separate_processes_equal_the_twin(separate, tmp_path: Path) -> None:
    _assert_equals_twin(separate[1], tmp_path / 'sep')


def test_composed_equals_the_twin(composed, tmp_path: Path) -> None:
    _assert_equals_twin(composed[1], tmp_path / 'comp')


def test_kalman_mode_switched_at_runtime_equals_the_twin(separate, tmp_path: Path) -> None:
    """The same running graph, observer switched to kalman by a parameter, square wave."""
    spec = EpisodeSpec(gains=SPEC.gains, duration_s=0.5, noise=True, seed=3, mode='kalman',
                       reference='square:200:1000:4')
    _assert_equals_twin(separate[1], tmp_path / 'kalman', spec)
    _assert_equals_twin(separate[1], tmp_path / 'measured-again', SPEC)


def test_eso_mode_and_its_compensation_switched_at_runtime_equal_the_twin(
        separate, tmp_path: Path) -> None:
    """The observer switched to eso and the law's cancellation of its estimate off and on by
    parameters: each episode the twins'; the state carries the estimate, the bag the option."""
    from ehs_common import topics
    from ehs_episodes.bag_io import _messages_rosbags, episode_options
    spec = EpisodeSpec(gains=SPEC.gains, duration_s=0.5, noise=True, seed=3, mode='eso',
                       reference='square:200:1000:4')
    for comp in (False, True):
        bag = tmp_path / f'eso-{comp}'
        _assert_equals_twin(separate[1], bag, dataclasses.replace(
            spec, compensate_disturbance=comp))
        episode = episode_options(bag)
        assert episode is not None and episode['mode'] == 'eso'
        assert episode['compensate_disturbance'] is comp
    d = [m.disturbance_n_per_s for _t, m in _messages_rosbags(bag, {'/ehs/state': topics.STATE})]
    assert len(d) == spec.samples and max(map(abs, d)) > 0.0


def test_bag_reads_back_with_mcap(separate, tmp_path: Path) -> None:
    """The recorder writes with rosbags; mcap + mcap-ros2-support read it from its schemas."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = tmp_path / 'readback'
    res = separate[1].run_episode(SPEC, bag)
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == 'mcap'
    files = list(bag.glob('*.mcap'))
    assert len(files) == 1
    forces, encodings = {}, set()
    # Log times on the wall clock (viewers show the real date), headers in simulated time.
    offset = int(meta['custom_data']['ehs.log_time_offset_ns'])
    assert abs(meta['starting_time']['nanoseconds_since_epoch'] - time.time_ns()) < 3600e9
    with files[0].open('rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, _channel, message, decoded in reader.iter_decoded_messages(
                topics=['/ehs/measurement']):
            encodings.add(schema.encoding)
            forces.setdefault(decoded.sample, decoded.force_n)
            assert message.log_time == decoded.header.stamp.sec * 10**9 + \
                decoded.header.stamp.nanosec + offset
    assert encodings == {'ros2msg'}
    got = np.array([forces[k] for k in range(res.samples)])
    np.testing.assert_array_equal(got, res.data.force_n)


def test_bad_gains_are_refused_and_the_old_ones_stay(separate) -> None:
    from rcl_interfaces.srv import GetParameters
    runner = separate[1]
    runner.set_gains(1500.0, 400.0, 90.0)
    with pytest.raises(GraphError, match=r'k2 out of range'):   # rclpy's descriptor range
        runner.set_gains(1000.0, -5.0, 80.0)
    with pytest.raises(GraphError, match=r'k3 must be > 0'):    # our validation: strictly > 0
        runner.set_gains(1000.0, 5.0, 0.0)
    with pytest.raises(GraphError, match=r'k1 out of range.*nan'):
        runner.set_gains(float('nan'), 5.0, 1.0)
    client = runner.create_client(GetParameters, 'controller/get_parameters')
    res = runner._call(client, GetParameters.Request(names=['k1', 'k2', 'k3']))
    assert [v.double_value for v in res.values] == [1500.0, 400.0, 90.0]


def test_a_second_controller_stops_the_reset_naming_both(separate, tmp_path: Path) -> None:
    import subprocess

    from ehs_common.outcomes import EpisodeEnd
    from ehs_episodes.processes import executable
    procs, runner = separate
    log = (tmp_path / 'second.log').open('wb')
    second = subprocess.Popen([executable('ehs_controller', 'controller'), '--ros-args', '-r',
                               '__ns:=/sep'], stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while runner.count_publishers('ehs/valve_command') < 2:
            assert time.monotonic() < deadline and second.poll() is None
            runner.spin_once(0.05)
        # Each node sees the newcomer when its own discovery does, which may be after the
        # runner's: until then an episode may run (the newcomer silent, or refused mid-way
        # as a conflict). Once the rig sees it, the reset refuses, naming the publishers.
        short = EpisodeSpec(gains=SPEC.gains, duration_s=0.05, noise=True, seed=7)
        while True:
            assert time.monotonic() < deadline, 'the second controller was never refused'
            try:
                runner.run_episode(short, tmp_path / f'two{time.monotonic_ns()}')
            except GraphError as exc:
                if exc.end is EpisodeEnd.CONFLICT:
                    continue  # caught mid-episode; the reset check is what this test is for
                # (the second one's name may not be discovered yet: shown as not named yet)
                assert re.search(r'has 2 publishers \((?=.*/sep/controller).*\), '
                                 r'the loop allows 1', str(exc)), exc
                break
    finally:
        second.send_signal(signal.SIGINT)  # a clean exit unregisters it at once (a kill
        try:                               # would leave it to the DDS lease, ~20 s)
            second.wait(10)
        except subprocess.TimeoutExpired:
            second.kill()
            second.wait(10)
    deadline = time.monotonic() + 60
    while runner.count_publishers('ehs/valve_command') > 1:
        assert time.monotonic() < deadline, 'the second controller never went away'
        runner.spin_once(0.05)
    _assert_equals_twin(runner, tmp_path / 'one-again')


def test_a_diverging_candidate_ends_the_same_way_in_the_graph_and_the_twin(separate,
                                                                           tmp_path: Path) -> None:
    """Gains that make the Kalman observer diverge: the controller holds 0 V, and the episode
    ends there as a safe hold (a result of the gains), at the same sample in both."""
    from ehs_common.outcomes import EpisodeEnd
    spec = EpisodeSpec(gains=Gains(8732.4, 47.1, 43.3), duration_s=1.0, mode='kalman')
    twin = _twin(spec)
    assert twin.end is EpisodeEnd.SAFE_HOLD and 0 < len(twin) < spec.samples
    with pytest.raises(GraphError, match=rf'safe hold: the controller held 0 V at sample '
                                         rf'{len(twin) - 1}.*observer diverged') as err:
        separate[1].run_episode(spec, tmp_path / 'diverged')
    assert err.value.end is EpisodeEnd.SAFE_HOLD and err.value.end.candidate_caused
    # Every node answered every sample that went out: the bag is whole up to the hold.
    assert err.value.bag_complete is True
    _assert_equals_twin(separate[1], tmp_path / 'after', SPEC)  # the next episode is clean


def test_silent_controller_is_named_and_nothing_hangs(separate, tmp_path: Path) -> None:
    """Runs last on this graph: it kills the controller."""
    procs, runner = separate
    ctl = procs.procs.pop('controller')
    runner.processes = None  # judge from the plant and the recorder alone, as on a rig

    def kill_controller(_samples: int) -> None:
        os.killpg(ctl.pid, signal.SIGKILL)
        ctl.wait(10)

    t0 = time.monotonic()
    with pytest.raises(GraphError, match=r'no valve command for sample \d+ within 2 s.*'
                                         r'silent node: /sep/controller') as err:
        runner.run_episode(SPEC, tmp_path / 'silent', on_started=kill_controller)
    assert time.monotonic() - t0 < 30.0
    assert err.value.bag_complete is False  # the commands stopped at the kill


def _one_episode(procs: GraphProcesses, spec: EpisodeSpec, bag: Path):
    """Start the graph, run one episode, stop the graph."""
    procs.start(spec)
    runner = EpisodeRunner(procs, procs.namespace)
    try:
        runner.wait_ready(120.0)
        return runner.run_episode(spec, bag)
    finally:
        runner.close()
        procs.stop()


def test_a_parameter_file_that_changes_the_physics_gives_the_twin_the_same(ros,
                                                                           tmp_path: Path) -> None:
    """Plant, observer and controller each read their own sections of one file (the plant
    softer and with a valve lag; the observer and the controller keep Table 1: model error),
    and the twin loaded from the same file follows the graph to the last bit."""
    from ehs_episodes.node_parameters import GraphRecords
    params = tmp_path / 'rig.yaml'
    params.write_text('/**/plant_sim:\n  ros__parameters:\n    bulk_modulus_pa: 0.5e9\n'
                      '    valve_lag: true\n    safety:\n      force_limit_n: 3700\n'
                      '/**/observer:\n  ros__parameters:\n    process_noise_v: 0.05\n')
    spec = EpisodeSpec(gains=SPEC.gains, duration_s=0.5, noise=True, seed=5, mode='kalman')
    records = GraphRecords.from_file(params, '/params')
    assert (records.plant.bulk_modulus_pa, records.observer_plant.bulk_modulus_pa) == (5e8, 1.5e9)
    assert records.safety.force_limit_n == 3700.0 and records.kalman.process_noise_v == 0.05
    res = _one_episode(GraphProcesses(namespace='/params', params_file=str(params)), spec,
                       tmp_path / 'bag')
    twin = _twin(spec, records)
    np.testing.assert_array_equal(res.data.force_n, twin.force_n)
    np.testing.assert_array_equal(res.data.x2_n_per_s, twin.x2_n_per_s)
    np.testing.assert_array_equal(res.data.voltage_v, twin.voltage_v)
    nominal = _twin(spec)
    assert np.max(np.abs(nominal.force_n - twin.force_n)) > 10.0  # the file did change it


def test_the_rig_plant_in_the_graph_is_the_rig_plant_of_the_twin(ros, tmp_path: Path) -> None:
    """--plant rig with a file that overrides one of its values: the graph's plant node (its
    profile, then the file) and the twin's records agree to the last bit, and the rig plant is
    not the paper's."""
    from ehs_episodes.graph_options import GraphOptions
    from ehs_episodes.node_parameters import GraphRecords
    params = tmp_path / 'friction.yaml'
    params.write_text('/**/plant_sim:\n  ros__parameters:\n    coulomb_friction_n: 70.0\n')
    options = GraphOptions(plant='rig', params_file=str(params))
    records = GraphRecords.for_graph(options, '/rigp')
    assert records.effects.friction and records.effects.coulomb_friction_n == 70.0
    assert records.simulation.orifice_valve and records.observer_plant == records.plant
    spec = EpisodeSpec(gains=SPEC.gains, duration_s=0.5, noise=True, seed=3)
    res = _one_episode(GraphProcesses('/rigp', options), spec, tmp_path / 'bag')
    twin = _twin(spec, records)
    np.testing.assert_array_equal(res.data.force_n, twin.force_n)
    np.testing.assert_array_equal(res.data.p1_pa, twin.p1_pa)
    np.testing.assert_array_equal(res.data.voltage_v, twin.voltage_v)
    assert res.rig.get('plant_profile') == 'rig'
    paper = _twin(spec)
    assert np.max(np.abs(paper.force_n - twin.force_n)) > 10.0


@pytest.mark.pure
def test_free_ports_come_from_the_domains_slice_above_the_kernels_own(monkeypatch) -> None:
    """A chosen bridge port is never one the kernel hands a socket by itself, each ROS domain
    has its own ports, successive calls differ and a port in use is passed over."""
    import socket

    from ehs_episodes import processes
    lo, hi = (int(v) for v in Path('/proc/sys/net/ipv4/ip_local_port_range').read_text().split())
    chosen: dict[int, list[int]] = {}
    for domain in (0, 11, 12, 232):
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
        chosen[domain] = [processes.free_udp_port() for _ in range(3)]
    ports = [p for ps in chosen.values() for p in ps]
    assert len(set(ports)) == len(ports), chosen
    assert all(not lo <= p <= hi and p < 65536 for p in ports), (chosen, lo, hi)
    assert max(chosen[11]) < min(chosen[12]), chosen
    # Held by another socket: no call in two rounds of the slice hands it out.
    monkeypatch.setenv('ROS_DOMAIN_ID', '11')
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(('127.0.0.1', processes.free_udp_port()))
        again = {processes.free_udp_port() for _ in range(2 * processes.PORTS_PER_DOMAIN)}
        assert held.getsockname()[1] not in again
        assert len(again) == processes.PORTS_PER_DOMAIN - 1


def test_episodes_of_two_periods_are_refused_before_a_graph_starts(tmp_path: Path) -> None:
    """One graph runs one period (fixed at its start): run_graph_episodes refuses a list of
    two, by type, before it starts any process."""
    from ehs_episodes.graph import run_graph_episodes
    fast = dataclasses.replace(SPEC, period_s=5e-4)
    with pytest.raises(ValueError, match='one period'):
        run_graph_episodes([(SPEC, tmp_path / 'a'), (fast, tmp_path / 'b')],
                           namespace='/two_periods')
    assert not list(tmp_path.iterdir())
