"""Recording loss at a recorder crash: samples a bag lacks after a SIGKILL of the recorder.

A realtime graph (one process per node, the loop under SCHED_FIFO 20, the recorder at 19) runs 2 s
episodes at 1 ms; the recorder is killed with SIGKILL once the rig has published a random
sample (seeded), a new recorder is started, and what the cut bag holds is counted against what
the rig had published by the kill (by the samples' wall-clock stamps). In one run: today's
4 KiB chunks and, for comparison, 1 MiB chunks (the size the rosbags writer used).
Run: ./ehs bench recorder_kill [--kills 10] [--seed 0] [--chunk BYTES] [--busy]
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

from ehs_app.fault_drills import kill_recorder_at, start_realtime_graph
from ehs_common import topics
from ehs_controller.backstepping import Gains
from ehs_episodes.bag_io import CHUNK_BYTES
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import init_ros
from ehs_episodes.processes import GraphError

SPEC = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=2.0, mode='kalman')


def losses(chunk_bytes: int, kills: int, seed: int, tmp: Path) -> list[int]:
    """Samples lost per kill with recorder chunks of ``chunk_bytes``."""
    params = tmp / f'chunk{chunk_bytes}.yaml'
    params.write_text(yaml.safe_dump({'/**/recorder': {'ros__parameters': {
        'chunk_size_bytes': chunk_bytes}}, '/**': {'ros__parameters': {'safety': {
            'command_timeout_periods': 200, 'measurement_timeout_periods': 200}}}}))
    ns = f'/reckill{chunk_bytes}'
    procs, runner = start_realtime_graph(ns, SPEC, params_file=str(params), rt_priority=20)
    out = []
    try:
        for i, at in enumerate(np.random.default_rng(seed).integers(50, SPEC.samples - 50,
                                                                    kills)):
            try:
                published, kept = kill_recorder_at(procs, runner, SPEC, tmp / f'{ns[1:]}-{i}',
                                                   int(at))
            except GraphError as exc:  # the loop failed by itself before the kill
                print(f'    kill {i} not made: {str(exc).splitlines()[0][:120]}')
                procs.respawn(topics.RECORDER_NODE) if procs.dead() else None
                continue
            out.append(published - kept)
    finally:
        runner.close()
        procs.stop()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--kills', type=int, default=10)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--busy', action='store_true', help='keep a core busy meanwhile')
    ap.add_argument('--chunk', type=int, default=CHUNK_BYTES,
                    help='chunk size to measure against 1 MiB [bytes] (default %(default)s)')
    a = ap.parse_args()
    init_ros()
    hog = subprocess.Popen([sys.executable, '-c', 'while True: pass']) if a.busy else None
    try:
        report(a)
    finally:
        if hog is not None:
            hog.kill()


def report(a: argparse.Namespace) -> None:
    """Measure and print."""
    period_ms = SPEC.period_s * 1e3
    with tempfile.TemporaryDirectory() as tmp:
        print(f'recorder SIGKILL at {a.kills} random samples of a 2 s episode at '
              f'{period_ms:g} ms (realtime graph, one process per node, SCHED_FIFO'
              f'{", a core busy" if a.busy else ""}):')
        rows = {}
        for chunk in (a.chunk, 2**20):
            lost = losses(chunk, a.kills, a.seed, Path(tmp)) or [0]
            rows[chunk] = lost
            print(f'  chunks of {chunk // 1024:5d} KiB: samples lost median '
                  f'{statistics.median(lost):6.1f} ({statistics.median(lost) * period_ms:g} ms), '
                  f'worst {max(lost):4d} ({max(lost) * period_ms:g} ms)   all: {lost}')
        ratio = statistics.median(rows[2**20]) / max(statistics.median(rows[a.chunk]), 1)
        print(f'  median loss, 1 MiB against {a.chunk // 1024} KiB chunks: {ratio:.1f}x; '
              f'target: at most 50 ms')


if __name__ == '__main__':
    main()
