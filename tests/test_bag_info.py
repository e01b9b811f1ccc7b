"""``./ehs bag info``: what ros2 bag info tells, for a whole bag and for one cut short; log
times on the wall clock for a simulated-time episode. No ROS graph."""
from __future__ import annotations

import shutil
import time
from pathlib import Path

import pytest

from ehs_app.cli import main
from ehs_common import topics
from ehs_episodes.bag_info import bag_info
from ehs_episodes.bag_io import bag_topic
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_bag import write_twin_bag

SPEC = EpisodeSpec(duration_s=0.5)


@pytest.fixture(scope='module')
def bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp('info') / 'episode'
    write_twin_bag(run_twin(SPEC), path, SPEC)
    return path


def test_info_of_a_whole_bag(bag: Path) -> None:
    info = bag_info(bag)
    by = {t.name: t for t in info.topics}
    for name in topics.PER_SAMPLE_TOPICS:
        assert by[bag_topic(name)].count == SPEC.samples
        assert by[bag_topic(name)].msgtype == topics.TOPIC_TYPES[name]
    assert by[bag_topic(topics.EPISODE_STATUS)].qos == 'reliable, transient_local, keep_last 1'
    assert by[bag_topic(topics.MEASUREMENT)].qos == 'reliable, volatile, keep_last 500'
    assert not info.cut_short
    assert info.duration_s == pytest.approx(SPEC.duration_s)
    # Simulated time from 0 in the headers, the wall clock in the log times.
    assert abs(info.start_ns - time.time_ns()) < 3600 * 10**9 and info.log_time_offset_ns > 0
    assert info.episode is not None and info.episode['reference'] == SPEC.reference


def test_info_of_a_bag_cut_short_and_the_command(bag: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    cut = tmp_path / 'cut'
    shutil.copytree(bag, cut)
    (cut / 'metadata.yaml').unlink()
    mcap = next(cut.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    info = bag_info(cut)
    assert info.cut_short and 0 < info.messages < bag_info(bag).messages
    assert main(['bag', 'info', str(cut)]) == 0
    out = capsys.readouterr().out
    assert 'Cut short:         yes' in out and f'Topic: {bag_topic(topics.MEASUREMENT)}' in out
    assert main(['bag', 'info', str(tmp_path / 'none')]) == 1
    assert 'not a rosbag2 directory' in capsys.readouterr().err
