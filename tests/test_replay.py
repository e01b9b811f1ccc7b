"""Replay into a live observer (offline re-estimation), and bags readable without this project."""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import time
from pathlib import Path

import cli_process
import numpy as np
import pytest
import yaml

from ehs_app.reestimate import reestimate
from ehs_app.replay import BagPlayer
from ehs_controller.backstepping import Gains
from ehs_episodes.bag_io import BagError, read_episode
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_bag import write_twin_bag

SPEC = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=0.3, noise=True, seed=4,
                   mode='kalman')


@pytest.fixture(scope='module')
def kalman_twin() -> EpisodeData:
    return run_twin(SPEC)


@pytest.fixture(scope='module')
def kalman_bag(tmp_path_factory, kalman_twin: EpisodeData) -> Path:
    path = tmp_path_factory.mktemp('bags') / 'kalman'
    write_twin_bag(kalman_twin, path, SPEC)
    return path


def test_the_bag_reads_back_the_twins_samples_times_and_metrics(kalman_twin: EpisodeData,
                                                                kalman_bag: Path) -> None:
    """Written by the episode writer, read by read_episode: every sample at k T from its
    header stamp, and the metrics (ITAE, ...) of the episode that was written."""
    twin = kalman_twin
    back = read_episode(kalman_bag)
    np.testing.assert_allclose(back.t_s, np.arange(SPEC.samples) * SPEC.period_s, rtol=0,
                               atol=1e-12)
    np.testing.assert_array_equal(back.force_n, twin.force_n)
    assert back.metrics() == twin.metrics()


def test_a_retransmitted_sample_keeps_the_first_recording(kalman_bag: Path,
                                                         tmp_path: Path) -> None:
    """Twenty records from the middle written again at the end (retransmissions): the bag
    reads the same, the copies ignored."""
    from ehs_episodes.bag_io import EpisodeBagWriter, stream_records, typestore
    ts = typestore()
    again = tmp_path / 'again'
    writer = EpisodeBagWriter(again, episode=SPEC.as_dict())
    records = list(stream_records(kalman_bag, []))
    for topic, _type, t, data in records:
        writer.write(topic.lstrip('/'), data, t)
    middle = len(records) // 2
    for topic, msgtype, t, data in records[middle:middle + 20]:
        msg = ts.deserialize_cdr(bytes(data), msgtype)
        if hasattr(msg, 'force_n'):  # the copy says otherwise: only the first may count
            msg.force_n += 1000.0
        writer.write(topic.lstrip('/'), ts.serialize_cdr(msg, msgtype), t + 1)
    writer.close()
    a, b = read_episode(kalman_bag), read_episode(again)
    assert len(a) == len(b) == SPEC.samples
    np.testing.assert_array_equal(a.force_n, b.force_n)
    np.testing.assert_array_equal(a.t_s, b.t_s)


def test_replay_into_the_observer_reproduces_the_recorded_estimates(ros, kalman_bag: Path) -> None:
    recorded = read_episode(kalman_bag)
    same = reestimate(kalman_bag, ['mode:=kalman'], namespace='/replay_same')
    np.testing.assert_array_equal(same.x2_n_per_s, recorded.x2_n_per_s)
    np.testing.assert_array_equal(same.x3_n, recorded.x3_n)
    assert same.rms_x2_new == same.rms_x2_recorded and same.against == 'ground truth'
    other = reestimate(kalman_bag, ['mode:=kalman', 'process_noise_v:=0.3'],
                       namespace='/replay_other')
    assert np.max(np.abs(other.x2_n_per_s - recorded.x2_n_per_s)) > 1.0  # other settings
    assert np.isfinite(other.rms_x2_new) and other.rms_x2_new != same.rms_x2_new
    with pytest.raises(BagError, match='refused its settings'):
        reestimate(kalman_bag, ['mode:=kalman', 'measurement_noise_n:=0.0'],
                   namespace='/replay_bad')


def test_reestimate_in_measured_mode_on_a_bag_without_ground_truth(ros, tmp_path: Path) -> None:
    """A bag as a bridge records it (no ground truth): the new estimates are compared with the
    recorded states, and measured mode with the episode's own settings gives them back."""
    from ehs_common import topics
    from ehs_episodes.bag_io import EpisodeBagWriter, bag_topic, stream_records
    spec = dataclasses.replace(SPEC, mode='measured')
    full = tmp_path / 'full'
    write_twin_bag(run_twin(spec), full, spec)
    bridge_like = tmp_path / 'no_truth'
    writer = EpisodeBagWriter(bridge_like, episode=spec.as_dict())
    for topic, _type, t, data in stream_records(full, []):
        if topic != bag_topic(topics.GROUND_TRUTH):
            writer.write(topic.lstrip('/'), data, t)
    writer.close()
    assert np.all(np.isnan(read_episode(bridge_like).true_force_n))
    r = reestimate(bridge_like, ['mode:=measured'], namespace='/replay_measured')
    assert r.against == 'recorded states'
    np.testing.assert_array_equal(r.x2_n_per_s, read_episode(full).x2_n_per_s)
    assert r.rms_x2_new == r.rms_x2_recorded == 0.0


def test_replay_paces_at_the_recorded_rate(ros, kalman_bag: Path) -> None:
    """At 2x: never a message before its time (the pace is a lower bound a loaded machine
    cannot break), and a subscriber hears exactly the recorded samples, in order."""
    import rclpy
    from ehs_interfaces.msg import Measurement
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from ehs_common.ros_shell import SpinThread

    player = BagPlayer(kalman_bag, topics=['/ehs/measurement'], rate=2.0, namespace='/pace')
    listener = rclpy.create_node('pace_listener', namespace='/pace')
    heard: list[tuple[int, float]] = []
    listener.create_subscription(Measurement, 'ehs/measurement',
                                 lambda m: heard.append((m.sample, m.force_n)),
                                 QoSProfile(depth=10_000,
                                            reliability=ReliabilityPolicy.RELIABLE))
    spinner = SpinThread(listener)
    try:
        pub = player.pubs['/ehs/measurement']
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() < 1:
            assert time.monotonic() < deadline, 'the listener never matched'
            time.sleep(0.01)
        stats = player.play()
        recorded = read_episode(kalman_bag)
        deadline = time.monotonic() + 30
        while len(heard) < SPEC.samples and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        spinner.stop()
        player.destroy_node()
        listener.destroy_node()
    assert min(stats.lateness_s) >= 0.0  # nothing published before its time
    assert stats.duration_s >= SPEC.duration_s / 2.0 - 1e-6
    assert [k for k, _f in heard] == list(range(SPEC.samples))
    np.testing.assert_array_equal([f for _k, f in heard], recorded.force_n)


class _FakeClock:
    """A wall clock that moves only when the player sleeps (and a little when it polls)."""

    def __init__(self) -> None:
        self.t = 100.0

    def now(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += max(dt, 1e-5)


@pytest.mark.parametrize('rate', [0.5, 2.0])
def test_replay_publishes_each_message_at_its_log_time_over_the_rate(ros, kalman_bag: Path,
                                                                     rate: float) -> None:
    """On an injected clock: message k goes out (t_k - t_0) / rate after the start, within
    1 ms and never before; the log times are read by the mcap library, not the player's
    reader."""
    from mcap.reader import make_reader
    player = BagPlayer(kalman_bag, rate=rate, namespace='/pace_clock')
    clock = _FakeClock()
    sent: list[tuple[float, str, bytes]] = []

    class Pub:
        def __init__(self, topic: str) -> None:
            self.topic = topic

        def publish(self, raw: bytes) -> None:
            sent.append((clock.now(), self.topic, bytes(raw)))
    try:
        player._pubs.by_topic = {t: Pub(t) for t in player.pubs}
        start = clock.now()
        stats = player.play(now=clock.now, sleep=clock.sleep)
    finally:
        player.destroy_node()
    (mcap_file,) = kalman_bag.glob('*.mcap')
    with mcap_file.open('rb') as f:
        recorded = [(m.log_time, c.topic, bytes(m.data))
                    for _s, c, m in make_reader(f).iter_messages(log_time_order=True)]
    assert len(sent) == len(recorded) == stats.messages
    t0 = recorded[0][0]
    for topic in {c for _t, c, _d in recorded}:  # in each topic's own order
        out = [(t - start, raw) for t, c, raw in sent if c == topic]
        want = [((t - t0) * 1e-9 / rate, raw) for t, c, raw in recorded if c == topic]
        assert [r for _t, r in out] == [r for _t, r in want], topic
        offsets, due = np.array([t for t, _r in out]), np.array([t for t, _r in want])
        assert np.all(offsets >= due - 1e-12), f'{topic}: a message went out before its time'
        assert np.all(offsets < due + 1e-3), f'{topic}: a message went out over 1 ms late'


def test_replay_refuses_what_is_not_a_bag(ros, tmp_path: Path) -> None:
    with pytest.raises(BagError, match='not a rosbag2 directory'):
        BagPlayer(tmp_path)
    (tmp_path / 'metadata.yaml').write_text('not: a bag')
    with pytest.raises(BagError, match='cannot read'):
        BagPlayer(tmp_path)


def test_metadata_is_valid_rosbag2_metadata(kalman_bag: Path) -> None:
    info = yaml.safe_load((kalman_bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert [Path(p).suffix for p in info['relative_file_paths']] == ['.mcap']
    assert all((kalman_bag / p).is_file() for p in info['relative_file_paths'])
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    assert counts['/ehs/measurement'] == SPEC.samples
    assert info['message_count'] == sum(counts.values())
    for t in info['topics_with_message_count']:
        meta = t['topic_metadata']
        assert meta['serialization_format'] == 'cdr' and '/msg/' in meta['type']
        assert meta['type_description_hash'].startswith('RIHS01_')
    assert info['duration']['nanoseconds'] == pytest.approx(SPEC.duration_s * 1e9)


@pytest.mark.graph
def test_custom_messages_decode_from_the_bag_alone(kalman_bag: Path) -> None:
    """In a Python that cannot import ehs_interfaces, both readers decode from the schemas."""
    code = '''
import sys
try:
    import ehs_interfaces.msg
    sys.exit('ehs_interfaces is importable: the test would prove nothing')
except ImportError:
    pass
from pathlib import Path
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
bag = Path(sys.argv[1])
with open(next(bag.glob('*.mcap')), 'rb') as f:
    a = [m.force_n for _s, _c, _m, m in make_reader(f, decoder_factories=[DecoderFactory()])
         .iter_decoded_messages(topics=['/ehs/measurement'])]
with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
    conns = [c for c in r.connections if c.topic == '/ehs/state']
    b = [r.deserialize(raw, c.msgtype).x3_net_force_n for c, _t, raw in r.messages(conns)]
print(len(a), len(b), a[5], b[5])
'''
    env = {k: v for k, v in os.environ.items() if k not in ('PYTHONPATH', 'AMENT_PREFIX_PATH')}
    out = subprocess.run([sys.executable, '-c', code, str(kalman_bag)], env=env,
                         cwd=kalman_bag.parent, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    n_a, n_b, f5, x35 = out.stdout.split()
    data = read_episode(kalman_bag)
    assert int(n_a) == int(n_b) == SPEC.samples
    assert float(f5) == data.force_n[5] and float(x35) == data.x3_n[5]


def test_truncated_and_partial_bags_are_reported(tmp_path: Path) -> None:
    """A recorder killed mid-write leaves no index: read up to the last complete chunk, which
    is at most one 4 KiB chunk (~5 ms of samples) short of what the file got."""
    import shutil
    spec = EpisodeSpec(gains=SPEC.gains, duration_s=2.0, mode='kalman')
    full = tmp_path / 'full'
    write_twin_bag(run_twin(spec), full, spec)
    mcap = next(full.glob('*.mcap'))
    size = mcap.stat().st_size
    for fraction in (0.9, 0.3, 0.05, 200 / size):
        cut = tmp_path / f'cut{fraction}'
        shutil.copytree(full, cut)
        (cut / 'metadata.yaml').unlink()  # a killed writer has not written it yet
        part = next(cut.glob('*.mcap'))
        part.write_bytes(part.read_bytes()[: int(size * fraction)])
        if fraction > 0.01:
            data = read_episode(cut)
            assert fraction * spec.samples - 50 <= len(data) < spec.samples
            assert any('cut short' in n for n in data.notes)
            np.testing.assert_array_equal(data.force_n, read_episode(full).force_n[:len(data)])
        else:  # not even the first chunk
            with pytest.raises(BagError, match='cannot read'):
                read_episode(cut)
    (tmp_path / 'notabag').mkdir()
    (tmp_path / 'notabag' / 'x.txt').write_text('hello')
    with pytest.raises(BagError, match='not a rosbag2 directory'):
        read_episode(tmp_path / 'notabag')


def check_session_replay(session: Path, namespace: str) -> None:
    """Every episode of ``session`` is heard whole and in log order, and so is every
    episode's TuningEvaluation (each topic's order; DDS orders nothing across topics)."""
    from session_listener import replay_session

    from ehs_pso_tuner.session_log import read_log
    entries = sorted(read_log(session), key=lambda e: e.evaluation)
    forces = [read_episode(session / e.bag).force_n for e in entries]
    played, evaluations, episodes = replay_session(
        session, namespace, len(entries) + sum(len(f) for f in forces))
    assert played == len(entries)
    assert evaluations == [(e.iteration, e.particle) for e in entries]
    assert len(episodes) == len(entries)
    for heard, recorded in zip(episodes, forces, strict=True):
        np.testing.assert_array_equal(heard, recorded)


def test_a_twin_session_replays_episode_by_episode(ros, tmp_path: Path) -> None:
    from ehs_pso_tuner.evaluators import TwinEvaluator
    from ehs_pso_tuner.pso import PsoSettings
    from ehs_pso_tuner.session import run_session
    from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings
    session = tmp_path / 'twin'
    run_session(session, TuningSettings(episode=EpisodeSpec(duration_s=0.2, mode='kalman', seed=3),
                                        backend=BackendOptions(kind='twin', twin_bags=True),
                                        pso=PsoSettings(particles=2, iterations=2, seed=5)),
                TwinEvaluator)
    check_session_replay(session, '/replay_twin_session')
    out = cli_process.run('replay', str(session), '--rate', '50', '--namespace', '/replay_cli')
    assert out.returncode == 0 and 'replayed 4 episodes' in out.stdout, out.stdout + out.stderr
