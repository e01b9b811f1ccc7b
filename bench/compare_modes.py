"""Measured against estimated states over the graph: same gains, noise and seed, step and square.

Runs every (reference, mode, gains) episode on one graph (one process per node), scores it from
its bag, and prints a Markdown table with the loop's real-time factor of each episode, so the
graph cost of the Kalman mode against the measured mode comes out of the same run.
Run: ./ehs bench compare_modes [--duration S] [--seed N] [--deployment separate|composed]
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import EpisodeRunner, init_ros
from ehs_episodes.processes import GraphProcesses

GAINS = {'2000, 500, 100': Gains(2000.0, 500.0, 100.0),
         'paper, measured (Table 3)': Gains(13550.7, 483.54, 32.03),
         'paper, estimated (Table 3)': Gains(14510.07, 401.77, 27.49)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=2.0)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--deployment', default='separate', choices=('separate', 'composed'))
    a = ap.parse_args()
    init_ros()
    first = EpisodeSpec(duration_s=a.duration, seed=a.seed)
    procs = GraphProcesses(namespace='/compare', deployment=a.deployment)
    procs.start(first)
    runner = EpisodeRunner(procs, '/compare')
    rows = []
    try:
        runner.wait_ready(120.0)
        with tempfile.TemporaryDirectory(prefix='ehs-compare-') as tmp:
            for ref in ('step:1000', 'square:200:1000:1'):
                for label, gains in GAINS.items():
                    for mode in ('measured', 'kalman'):
                        spec = EpisodeSpec(gains=gains, reference=ref, duration_s=a.duration,
                                           noise=True, seed=a.seed, mode=mode)
                        res = runner.run_episode(spec, Path(tmp) / f'{ref}-{label}-{mode}')
                        m = res.data.metrics()
                        rms2, rms3 = res.data.estimation_rms(after_s=0.5)
                        rows.append((ref, label, mode, m.itae_n_s2, m.rise_time_s,
                                     m.overshoot_pct, m.steady_state_error_n, rms2, rms3,
                                     a.duration / res.loop_wall_s))
                        print(f'  {ref:18s} {label:27s} {mode:8s} ITAE {m.itae_n_s2:9.2f}',
                              flush=True)
    finally:
        runner.close()
        procs.stop()
    print(f'\n{a.duration:g} s episodes, 1 ms period, noise on (10 N, 42.5 kPa), seed {a.seed}, '
          f'{a.deployment} graph\n')
    print('| reference | gains k1, k2, k3 | states | ITAE [N s^2] | rise 10-90 % [s] | '
          'overshoot [%] | steady-state error [N] | RMS x2 error [N/s] | RMS x3 error [N] | '
          'loop RTF |')
    print('| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |')
    for r in rows:
        print(f'| {r[0]} | {r[1]} | {r[2]} | {r[3]:.2f} | {r[4]:.3f} | {r[5]:.2f} | {r[6]:.2f} |'
              f' {r[7]:.1f} | {r[8]:.1f} | {r[9]:.2f}x |')
    print('\nRMS errors against the plant ground truth from t = 0.5 s on.')


if __name__ == '__main__':
    main()
