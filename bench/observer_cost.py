"""Observer update cost per sample in the twin (target <= 20 us for the Kalman mode).

Run: ./ehs bench observer_cost [--samples N]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from ehs_common.parameters import PlantParameters
from ehs_observer.kalman import KalmanSettings, KalmanStates
from ehs_observer.measured import MeasuredStates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--samples', type=int, default=200_000)
    a = ap.parse_args()
    p = PlantParameters()
    rng = np.random.default_rng(0)
    force = (1000.0 + 10.0 * rng.standard_normal(a.samples)).tolist()
    volts = (0.1 * rng.standard_normal(a.samples)).tolist()
    results = {}
    for name, source in (('kalman', KalmanStates(p, 1e-3, KalmanSettings())),
                         ('measured', MeasuredStates(p, 1e-3))):
        source.reset(1000.0)
        update = source.update
        t0 = time.perf_counter()
        for f, v in zip(force, volts, strict=True):
            update(f, 1e6, 1e6, v)
        results[name] = (time.perf_counter() - t0) / a.samples * 1e6
    print(f'observer update, mean of {a.samples} samples: kalman {results["kalman"]:.2f} us '
          f'(target <= 20 us), measured {results["measured"]:.2f} us; ratio '
          f'{results["kalman"] / results["measured"]:.2f}')


if __name__ == '__main__':
    main()
