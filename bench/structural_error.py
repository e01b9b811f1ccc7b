"""Identification's intervals under structural error, in one run (docs/identification.md).

A stand-in rig (ehs_identification.stand_in) whose entrained air is at ``--air`` where the
fit's structure holds the rig profile's 0.5 %: a value the fit does not free. Each row fits
the same excitation twice, with the default doubts and with none, and prints per freed value
the error against the stand-in, the noise's interval, the widened one, whether each holds the
truth, and the fits' simulations and wall times (their ratio is the doubts' cost).
Run: ./ehs bench structural_error [--air 0.007] [--rows short,long]
"""
from __future__ import annotations

import argparse
import dataclasses
import time

from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_identification import recordings, stand_in
from ehs_identification.excitation import excitation_spec
from ehs_identification.fit import FitSettings, identify
from ehs_identification.free_parameters import DEFAULT_FREE, with_values
from ehs_plant_sim.plant_file import PlantRecords

RIG = GraphRecords.from_file(None, plant_profile='rig')
NOMINAL = PlantRecords(RIG.plant, RIG.simulation, RIG.effects)
THREE = ('bulk_modulus_pa', 'valve_flow_gain_m3_per_s_v', 'spool_natural_frequency_hz')
# name -> (stand-in seed, freed values, excitation [s], sensor noise, fit settings)
ROWS = {
    'short': (7, THREE, 4.0, False, FitSettings(delay_samples=0, scout_starts=0, blocks=3)),
    'long': (0, DEFAULT_FREE, 10.0, True, FitSettings()),
}


def _pct(x: float, truth: float) -> str:
    return f'{100 * (x / truth - 1):+.2f}'


def run_row(name: str, air: float) -> None:
    """One row: the stand-in, its excitation, the two fits, the table."""
    seed, free, duration_s, noise, settings = ROWS[name]
    hidden = {k: v for k, v in stand_in.draw(seed, NOMINAL).items() if k in free}
    moved = with_values(NOMINAL, hidden)
    truth = dataclasses.replace(RIG, plant=moved.plant, simulation=moved.simulation,
                                effects=dataclasses.replace(moved.effects, air_fraction=air))
    spec = dataclasses.replace(excitation_spec(duration_s=duration_s, seed=3), noise=noise)
    rec = recordings.from_episode(run_twin(spec, truth), spec.period_s, name)
    fits = {}
    for label, s in (('doubts', settings), ('none', dataclasses.replace(settings, doubts=()))):
        t0 = time.perf_counter()
        fits[label] = (identify([rec], NOMINAL, list(free), s), time.perf_counter() - t0)
    res, wall = fits['doubts']
    plain, plain_wall = fits['none']
    print(f'\n{name}: stand-in {seed}, air {100 * air:g} % (structure '
          f'{100 * NOMINAL.effects.air_fraction:g} %), {duration_s:g} s, noise {noise}')
    print(f'  {"value":30s} {"error %":>8s}  {"noise interval %":>20s}  '
          f'{"widened %":>20s}  absorbed')
    for e in res.estimates:
        t = hidden[e.name]
        noise_ok = 'holds' if e.noise_low <= t <= e.noise_high else 'MISSES'
        print(f'  {e.name:30s} {_pct(e.value, t):>8s}  '
              f'[{_pct(e.noise_low, t)}, {_pct(e.noise_high, t)}] {noise_ok:6s}  '
              f'[{_pct(e.low, t)}, {_pct(e.high, t)}] '
              f'{"holds" if e.contains(t) else "MISSES":6s}  {",".join(e.absorbed) or "-"}')
    print(f'  with doubts: {res.evaluations} simulations, {wall:.1f} s; without: '
          f'{plain.evaluations}, {plain_wall:.1f} s (x{wall / plain_wall:.2f} wall)')


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--air', type=float, default=0.007,
                    help="the stand-in's entrained air [-] (default %(default)s)")
    ap.add_argument('--rows', default='short,long', help='which rows (default %(default)s)')
    a = ap.parse_args()
    for name in a.rows.split(','):
        run_row(name, a.air)


if __name__ == '__main__':
    main()
