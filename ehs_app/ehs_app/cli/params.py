"""The shared parameter file and the observer's design: ``./ehs params``, ``./ehs design``."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ehs_common.parameters import PERIOD_S

if TYPE_CHECKING:  # (imported where used: the CLI starts without scipy)
    from ehs_common.parameters import PlantParameters
    from ehs_observer.eso import EsoSettings


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    d = sub.add_parser('design', help='print the observer design for a parameter file')
    d.add_argument('--params', help='a ros__parameters YAML (default: Table 1)')
    d.add_argument('--period', type=float, default=None,
                   help=f"sample period [s] (default: the file's period_s, else {PERIOD_S:g})")
    d.add_argument('--linearisation', choices=('exact', 'eq13'), default=None,
                   help="exact | eq13 (default: the file's, else exact)")
    d.add_argument('--operating-force', type=float, help='x1op [N] (default 1000)')
    d.set_defaults(func=cmd_design)
    pp = sub.add_parser('params', help='print the shared Table 1 parameter file')
    pp.set_defaults(func=cmd_params)


def cmd_params(_a: argparse.Namespace) -> int:
    """Print the shared Table 1 parameter file."""
    from ehs_common.parameters import parameter_file_text
    print(parameter_file_text(), end='')
    return 0


def cmd_design(a: argparse.Namespace) -> int:
    """Print the linearised model, the observer gains and the poles for the parameter file."""
    from ehs_common.parameters import replace_validated
    from ehs_episodes.node_parameters import GraphRecords
    from ehs_observer.kalman import design

    np.set_printoptions(precision=5, suppress=False, linewidth=100)
    path = Path(a.params) if a.params else None
    records = GraphRecords.from_file(path)
    params, kalman = records.observer_plant, records.kalman
    period = a.period if a.period is not None else records.observer.period_s
    if a.linearisation is not None:
        kalman = replace_validated(kalman, linearisation=a.linearisation)
    if a.operating_force is not None:
        kalman = replace_validated(kalman, operating_force_n=a.operating_force)
    d = design(params, kalman, period)
    x1op = 0.0 if kalman.linearisation == 'eq13' else kalman.operating_force_n
    print(f'parameters: {path or "Table 1 defaults"}; linearisation {kalman.linearisation} at '
          f'x1 = {x1op:g} N, x2 = {kalman.operating_force_rate_n_per_s:g} N/s; '
          f'q = {kalman.process_noise_v:g} V, r = {kalman.measurement_noise_n:g} N; '
          f'T = {period * 1e3:g} ms')
    print('A =\n', d.a)
    print('B =', d.b.ravel(), '  C =', d.c.ravel())
    print('plant poles [rad/s]:', np.round(d.plant_poles(), 3))
    print('continuous Kalman gain K (eqs 16-17):', d.k_continuous.ravel(),
          '  (the paper prints [0.0589 0.173 -0.395]: 0.0589 is a misprint of 0.589)')
    print('continuous observer poles [rad/s]:', np.round(d.observer_poles(), 3))
    print('discrete (ZOH) Ad =\n', d.ad)
    print('Bd =', d.bd.ravel())
    print('discrete Kalman gain L:', d.l_discrete.ravel())
    print('discrete error poles |z|:', np.round(np.abs(d.discrete_poles()), 6),
          ' -> equivalent [rad/s] (aliased at this rate):',
          np.round(np.log(d.discrete_poles().astype(complex)) / period, 3))
    print('steady-state posterior std [N, N/s, N]:', np.sqrt(np.diag(d.p_post)))
    _print_eso(records.eso, params, period)
    return 0


def _print_eso(settings: EsoSettings, params: PlantParameters, period_s: float) -> None:
    """The extended-state observer's design (mode eso) from the file's ``eso.*``."""
    from ehs_observer.eso import design
    e = design(params, settings, period_s)
    sensors = ('the load cell and the pressures (r3 = '
               f'{settings.pressure_noise_n:g} N)' if settings.uses_pressures
               else 'the load cell alone')
    print(f'\nextended-state observer (mode eso; eso.*): x = [x1, x2, x3, d], d the lumped '
          f"error of x3' [N/s]; q = {settings.process_noise_v:g} V, q_d = "
          f'{settings.disturbance_noise:g} N/s^1.5, r = {settings.measurement_noise_n:g} N; '
          f'{sensors}; at x1 = {settings.operating_force_n:g} N')
    print('discrete (ZOH) Ad =\n', e.ad)
    print('Bu =', e.bu)
    print('discrete gain L (a column per output):\n', e.gain)
    poles = e.poles()
    print('discrete error poles |z|:', np.round(np.abs(poles), 6),
          ' -> equivalent [rad/s]:', np.round(np.log(poles.astype(complex)) / period_s, 3))
    print('steady-state posterior std [N, N/s, N, N/s]:', np.sqrt(np.diag(e.p_post)))
