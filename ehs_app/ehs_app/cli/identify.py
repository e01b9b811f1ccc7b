"""Fit the plant model to recorded episodes: ``./ehs identify``."""
from __future__ import annotations

import argparse
import sys

from ehs_plant_sim.rig_effects import PROFILES


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    i = sub.add_parser(
        'identify', help='fit plant parameters to recorded episodes; writes a --params file',
        description='Fits the chosen parameters of the plant model to the recorded force and '
        'both pressures, with the recorded valve command as the input (simulation error over '
        'segments, scipy least_squares), prints each with its 95 %% interval and the fit per '
        'channel, draws measured against simulated, and writes a ros__parameters file that '
        'every command takes with --params.')
    i.add_argument('bags', nargs='+', help='episode bags (./ehs excite makes good ones)')
    i.add_argument('--out', required=True, help='the ros__parameters YAML to write')
    i.add_argument('--free', default='',
                   help='comma-separated parameters to fit (default: bulk modulus, flow gain, '
                   'valve leakage, Coulomb and breakaway friction, spool frequency for --plant '
                   'rig; bulk modulus, flow gain, damping for --plant paper)')
    i.add_argument('--plant', choices=PROFILES, default='rig',
                   help='the model structure to fit (default %(default)s)')
    i.add_argument('--params', dest='params_file', default='',
                   help="start values: a ros__parameters YAML (the plant_sim node's values)")
    i.add_argument('--segment', type=float, default=None,
                   help='length of each simulated segment [s] (default 1)')
    i.add_argument('--delay', type=int, default=-1,
                   help='loop delay in samples between command and readings (default: the '
                   'best of 0..2)')
    i.add_argument('--max-std', type=float, default=None,
                   help='refuse a parameter known worse than this, relative 1 sigma (0.25)')
    i.add_argument('--doubt', action='append', default=None, metavar='NAME:RANGE',
                   help='a fixed value the intervals must hold under, and its relative range '
                   'each way: the fit is repeated at both ends and the freed values\' shifts '
                   'widen their intervals (repeatable; default air_fraction:0.5; '
                   '"none": the noise\'s intervals only)')
    i.add_argument('--predict', nargs='*', default=[], metavar='BAG',
                   help='episodes not used in the fit: simulate each whole from rest, print '
                   'its NRMSE')
    i.add_argument('--figure', default='',
                   help='PNG of measured against simulated (default: next to --out)')
    i.set_defaults(func=cmd_identify)


def parse_doubts(items: list[str]) -> tuple[tuple[str, float], ...]:
    """``NAME:RANGE`` items as FitSettings.doubts; ``none`` alone: no doubts (raises
    ParameterError naming the item that is neither)."""
    from ehs_common.parameters import ParameterError
    if items == ['none']:
        return ()
    out = []
    for item in items:
        name, _, rel = item.partition(':')
        try:
            out.append((name.strip(), float(rel)))
        except ValueError:
            raise ParameterError(f'--doubt {item!r}: give NAME:RANGE, e.g. air_fraction:0.5, '
                                 'or none') from None
    return tuple(out)


def cmd_identify(a: argparse.Namespace) -> int:
    """Load, fit, print, draw, write."""
    import dataclasses

    from ehs_identification import recordings as rec
    from ehs_identification.fit import FitSettings, predict
    from ehs_identification.run import identify_bags

    settings = FitSettings(delay_samples=a.delay)
    if a.segment is not None:
        settings = dataclasses.replace(settings, segment_s=a.segment)
    if a.max_std is not None:
        settings = dataclasses.replace(settings, max_relative_std=a.max_std)
    if a.doubt is not None:
        settings = dataclasses.replace(settings, doubts=parse_doubts(a.doubt))
    free = [n.strip() for n in a.free.split(',') if n.strip()]
    run = identify_bags(a.bags, a.out, a.plant, a.params_file, free, settings, a.figure,
                        progress=lambda m: print(m, file=sys.stderr, flush=True))
    result = run.result
    print(f'identified {len(result.estimates)} parameters of the {a.plant} model from '
          f'{len(run.recordings)} recording(s) in {result.wall_s:.1f} s '
          f'({result.evaluations} simulations); loop delay {result.delay_samples} samples')
    print(f'  {"parameter":32s} {"start":>12s} {"identified":>12s}   95 % interval')
    for e in result.estimates:
        widened = (f'; noise alone [{e.noise_low:.5g}, {e.noise_high:.5g}], widened for '
                   f'{", ".join(e.absorbed)}' if e.absorbed else '')
        print(f'  {e.name:32s} {e.start:12.5g} {e.value:12.5g}   [{e.low:.5g}, {e.high:.5g}] '
              f'({100 * (e.low / e.value - 1):+.1f} .. {100 * (e.high / e.value - 1):+.1f} %'
              f'{widened})')
    print('  fit NRMSE: ' + ', '.join(f'{k} {100 * v:.2f} %' for k, v in result.nrmse.items())
          + f' over {result.samples} samples')
    for note in result.notes:
        print(f'  note: {note}')
    print(f'parameters: {run.params}  (use: --params {run.params})')
    print(f'figure: {run.figure}')
    for b in a.predict:
        r = rec.load(b)
        p = predict(r, result.records)
        print(f'  predicted {r.name}: NRMSE ' + ', '.join(f'{k} {100 * v:.2f} %'
                                                          for k, v in p.nrmse.items())
              + ('' if p.completed else ' (the model left the stroke before the end)'))
    return 0
