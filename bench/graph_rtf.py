"""Graph benchmark: real-time factor of lockstep episodes at a 1 ms period, per deployment.

For each deployment (one process per node; all nodes composed in one process) and each
executor (events, single-threaded), it starts a graph, runs a warm-up episode and then
--episodes episodes of --duration seconds, and prints the loop's real-time factor
(simulated s / wall s) and the CPU each process spent per sample, all from this run.
Run: ./ehs bench graph_rtf [--episodes N] [--duration S] [--executors events,single]
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile
from pathlib import Path

from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import EpisodeRunner, init_ros
from ehs_episodes.processes import GraphProcesses


def cpu_s(pid: int) -> float:
    """User + system CPU of a process so far [s]."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def bench(deployment: str, executor: str, spec: EpisodeSpec, episodes: int, out: Path) -> dict:
    """Run the episodes on one graph; return loop RTFs and CPU per sample per process."""
    os.environ['EHS_EXECUTOR'] = executor
    procs = GraphProcesses(namespace=f'/bench_{deployment}_{executor}', deployment=deployment)
    procs.start(spec)
    runner = EpisodeRunner(procs, procs.namespace)
    try:
        runner.wait_ready(120.0)
        runner.run_episode(spec, out / f'{deployment}-{executor}-warmup')
        before = {n: cpu_s(p.pid) for n, p in procs.procs.items()}
        rtfs, walls = [], []
        for i in range(episodes):
            res = runner.run_episode(spec, out / f'{deployment}-{executor}-{i}')
            rtfs.append(spec.duration_s / res.loop_wall_s)
            walls.append(res.wall_s)
        samples = episodes * spec.samples
        cpu = {n: (cpu_s(p.pid) - before[n]) / samples * 1e6 for n, p in procs.procs.items()}
        return {'rtf': statistics.median(rtfs), 'rtf_min': min(rtfs),
                'episode_wall_s': statistics.median(walls), 'cpu_us_per_sample': cpu}
    finally:
        runner.close()
        procs.stop()
        os.environ.pop('EHS_EXECUTOR', None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--episodes', type=int, default=3)
    ap.add_argument('--duration', type=float, default=2.0)
    ap.add_argument('--executors', default='events,single')
    a = ap.parse_args()
    init_ros()
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=a.duration)
    targets = {'separate': 1.2, 'composed': 5.0}
    with tempfile.TemporaryDirectory(prefix='ehs-bench-') as tmp:
        for deployment in ('separate', 'composed'):
            for executor in a.executors.split(','):
                r = bench(deployment, executor, spec, a.episodes, Path(tmp))
                cpu = ', '.join(f'{n} {us:.0f}' for n, us in r['cpu_us_per_sample'].items())
                print(f'{deployment:9s} {executor:6s} loop RTF {r["rtf"]:5.2f}x (min '
                      f'{r["rtf_min"]:.2f}x, target >= {targets[deployment]:g}x); whole '
                      f'episode {r["episode_wall_s"]:.2f} s wall for {a.duration:g} s; '
                      f'CPU per sample [us]: {cpu}', flush=True)
    print('Each sample crosses three DDS hops (measurement, state, valve command); every node '
          'callback and publish costs tens of microseconds in rclpy, and the recorder handles '
          'six messages per sample.')


if __name__ == '__main__':
    main()
