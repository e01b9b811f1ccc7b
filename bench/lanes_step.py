"""The plant integrator alone: rk4_lanes' cost per RK4 step and lane, paper and rig plant.

Each plant at rest holding 1000 N under a small constant command, 1, 8 and 64 lanes, the best
of 5 repeats (numba's call overhead is in the 1-lane figure); the rig's cost over the paper's
is printed as a ratio measured in this run.
Run: ./ehs bench lanes_step
"""
from __future__ import annotations

import time

import numpy as np

from ehs_common.parameters import PlantParameters
from ehs_plant_sim import dynamics as d
from ehs_plant_sim.rig_effects import profile_defaults

LANES = (1, 8, 64)


def ns_per_step(plant: str, lanes: int) -> float:
    """Best of 5: the wall time of one RK4 step of one lane [ns]."""
    p = PlantParameters()
    s, e = profile_defaults(plant)
    integ = d.integrator_of(p, s, e)
    rest = d.rest_state(p, s, 1000.0)
    x = np.tile(rest, (lanes, 1))
    c = np.tile(d.pack_coefficients(p, s, e), (lanes, 1))
    ints, floats = d.lane_settings(integ.lag, integ.orifice, integ.dt_s, integ.steps,
                                   integ.stroke_m, integ.effects, lanes)
    ok, v, scratch = np.ones(lanes, dtype=np.bool_), np.full(lanes, 0.05), d.lanes_scratch()
    d.rk4_lanes(x, v, c, ints, floats, ok, scratch)  # (compiled before timing)
    calls, best = max(20, 4000 // lanes), np.inf
    for _ in range(5):
        x[:] = rest
        t0 = time.perf_counter()
        for _ in range(calls):
            d.rk4_lanes(x, v, c, ints, floats, ok, scratch)
        best = min(best, (time.perf_counter() - t0) / (calls * lanes * integ.steps))
    return float(best * 1e9)


def main() -> None:
    cost = {(plant, n): ns_per_step(plant, n) for plant in ('paper', 'rig') for n in LANES}
    print('rk4_lanes, ns a step and lane (best of 5):')
    for n in LANES:
        print(f'  {n:3d} lanes: paper {cost["paper", n]:6.1f}, rig {cost["rig", n]:6.1f} '
              f'(rig / paper {cost["rig", n] / cost["paper", n]:.1f}x)')


if __name__ == '__main__':
    main()
