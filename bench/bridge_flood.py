"""Bridge episodes with and without a flood of hostile UDP traffic at the bridge's port.

The bridge (observer and controller in one process: deployment ``loop``) drives the simulated
device at 1 kHz under SCHED_FIFO; a flood thread sends random bytes, measurements with a wrong
MAC, packets without a MAC, empty and 60 KB datagrams from other loopback addresses. In one
run: the same episodes without and with the flood, deadline misses per 10 000 periods and p99
loop latency, watchdog trips, and how many datagrams the kernel dropped for want of a socket
(the bridge's socket is connected to its device: the flood never reaches it).
Run: ./ehs bench bridge_flood [--episodes 10] [--rate 3000] [--busy]
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from ehs_app.fault_drills import Flood, udp_no_ports
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import EpisodeRunner, init_ros
from ehs_episodes.processes import GraphError, GraphProcesses, free_udp_port

SPEC = EpisodeSpec(gains=Gains(2681.0, 500.0, 100.0), duration_s=2.0, mode='kalman',
                   reference='sine:1000:300:2')


def run(episodes: int, rate: float, tmp: Path) -> dict[str, list]:
    port = free_udp_port()
    procs = GraphProcesses(namespace='/flood_bench', rig='bridge', deployment='loop',
                           bridge_port=port, rt_priority=20)
    procs.start(SPEC)
    runner = EpisodeRunner(procs, '/flood_bench')
    rows: dict[str, list] = {}
    try:
        runner.wait_ready(120.0)
        for label, flood_rate in (('no flood', 0.0), (f'flood {rate:g}/s', rate)):
            flood = Flood(port, flood_rate) if flood_rate else None
            dropped0 = udp_no_ports()
            out = []
            for i in range(episodes):
                try:
                    res = runner.run_episode(SPEC, tmp / f'{label[:2]}{i}')
                    out.append((float(res.rig['misses_per_10k']),
                                float(res.rig['latency_p99_ms']), 'ok'))
                except GraphError as exc:
                    out.append((float('nan'), float('nan'), str(exc).splitlines()[0][:80]))
            sent = flood.stop() if flood else 0
            rows[label] = [out, sent, udp_no_ports() - dropped0]
    finally:
        runner.close()
        procs.stop()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--episodes', type=int, default=10)
    ap.add_argument('--rate', type=float, default=3000.0, help='flood datagrams per second')
    ap.add_argument('--busy', action='store_true', help='keep a core busy meanwhile')
    a = ap.parse_args()
    init_ros()
    hog = subprocess.Popen([sys.executable, '-c', 'while True: pass']) if a.busy else None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            rows = run(a.episodes, a.rate, Path(tmp))
    finally:
        if hog is not None:
            hog.kill()
    print(f'bridge, deployment loop, 1 kHz, SCHED_FIFO 20, {a.episodes} episodes of 2 s each'
          f'{", a core busy" if a.busy else ""}:')
    for label, (out, sent, dropped) in rows.items():
        ok = [o for o in out if o[2] == 'ok']
        failed = [o[2] for o in out if o[2] != 'ok']
        misses = statistics.median(o[0] for o in ok) if ok else float('nan')
        p99 = statistics.median(o[1] for o in ok) if ok else float('nan')
        print(f'  {label:14s} completed {len(ok):2d}/{len(out)}; misses per 10 000 median '
              f'{misses:7.1f}, p99 latency median {p99:6.3f} ms; datagrams sent {sent}, '
              f'dropped by the kernel {dropped}')
        for f in failed:
            print(f'    failed: {f}')


if __name__ == '__main__':
    main()
