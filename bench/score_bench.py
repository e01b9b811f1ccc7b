"""Scoring benchmark: time to compute ITAE from one episode bag, and messages read per second.

Writes a 2 s episode bag of the twin (every topic the recorder writes but diagnostics) and
reads it back --repeats times. Run: ./ehs bench score_bench [--repeats N]
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from rosbags.highlevel import AnyReader

from ehs_episodes.bag_io import read_episode, typestore
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_bag import write_twin_bag


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeats', type=int, default=10)
    a = ap.parse_args()
    spec = EpisodeSpec(duration_s=2.0, mode='kalman')
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'bag'
        write_twin_bag(run_twin(spec), bag, spec)
        with AnyReader([bag], default_typestore=typestore()) as r:
            messages = r.message_count
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            read_episode(bag).metrics().fitness('itae')
            times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    print(f'score one 2 s episode bag ({messages} messages, {bag.name}): median {med * 1e3:.0f} ms '
          f'-> {messages / med:,.0f} messages/s (read, deserialise, align, ITAE)')


if __name__ == '__main__':
    main()
