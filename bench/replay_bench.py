"""Replay timing: lateness of each publication against its recorded stamp, at 1 kHz.

Replays the measurement topic of a 2 s episode bag (1 kHz), then all of its topics
(~6 kHz), at the recorded pace, and prints median, p99 and max lateness from this run.
Run: ./ehs bench replay_bench [--bag DIR]
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from ehs_app.replay import BagPlayer
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import init_ros
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_bag import write_twin_bag


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--bag', help='an episode bag (default: a 2 s twin episode)')
    a = ap.parse_args()
    init_ros()
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(a.bag) if a.bag else Path(tmp) / 'bag'
        if not a.bag:
            spec = EpisodeSpec(duration_s=2.0, mode='kalman')
            write_twin_bag(run_twin(spec), bag, spec)
        for label, topics in (('measurement only (1 kHz)', ['/ehs/measurement']),
                              ('every topic', None)):
            player = BagPlayer(bag, topics=topics, namespace='/replay_bench')
            try:
                stats = player.play()
            finally:
                player.destroy_node()
            late = np.array(stats.lateness_s) * 1e6
            print(f'{label:26s} {stats.messages:6d} messages in {stats.duration_s:.3f} s: '
                  f'lateness median {np.median(late):6.0f} us, p99 {np.percentile(late, 99):6.0f}'
                  f' us, max {late.max():7.0f} us')


if __name__ == '__main__':
    main()
