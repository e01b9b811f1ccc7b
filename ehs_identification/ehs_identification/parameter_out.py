"""The identified model as a ``ros__parameters`` file that every command takes with --params.

Table 1's values (bulk modulus, flow gain, damping...) go to every node (``/**``): the
simulator, and the observer's and the controller's model, so that ``./ehs design --params``
and the Kalman observer use the identified plant. The rig effects and the simulation settings
go to the simulator only (``/**/plant_sim``), with the identified structure's profile. The
user's own file, if the fit started from one, comes first, so every value it set is kept
unless identified. No rclpy.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path

from ehs_common import topics
from ehs_common.parameter_files import Sections, dump_sections, values_for
from ehs_common.parameters import ParameterError, PlantParameters
from ehs_identification.fit import Identification
from ehs_identification.free_parameters import record_kind
from ehs_plant_sim.plant_file import PlantRecords

ALL_NODES, SIMULATOR = '/**', '/**/plant_sim'


def identified_sections(result: Identification, structure: str, base: Sections,
                        records: PlantRecords) -> Sections:
    """``base`` followed by the profile and the identified values.

    The loop delay found (a realtime link applies a command a period late) is written as the
    simulator's ``sensor_delay_samples``: in a loop a delay of whole samples acts the same
    wherever it sits, so the twin's loop then has the rig's.
    """
    everyone: dict[str, object] = {}
    simulator: dict[str, object] = {'plant_profile': structure}
    for e in result.estimates:
        target = everyone if record_kind(e.name, records) == 'plant' else simulator
        target[e.name] = float(e.value)
    if result.delay_samples != records.effects.sensor_delay_samples:
        simulator['sensor_delay_samples'] = int(result.delay_samples)
    return [*base, (SIMULATOR, simulator), (ALL_NODES, everyone)]


def intervals_path(parameter_file: str | Path) -> Path:
    """Where the intervals of an identified parameter file are kept, machine-readable: beside
    it, ``NAME.intervals.json``."""
    p = Path(parameter_file)
    return p.with_name(p.stem + '.intervals.json')


def read_intervals(path: str | Path) -> tuple[tuple[str, float, float], ...]:
    """(name, low, high) of each identified value, from an identified parameter file (or its
    intervals file); :class:`ParameterError` says what is missing or wrong."""
    p = Path(path)
    if p.suffix != '.json':
        p = intervals_path(p)
    try:
        data = json.loads(p.read_text())
        out = tuple((str(name), float(v['low']), float(v['high']))
                    for name, v in data['intervals'].items())
    except FileNotFoundError:
        raise ParameterError(f'no intervals at {p}: it is written by ./ehs identify --out '
                             'beside the parameter file') from None
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ParameterError(f'{p} is not an intervals file of ./ehs identify: {exc!r}') from None
    if not out or not all(math.isfinite(lo) and math.isfinite(hi) for _, lo, hi in out):
        raise ParameterError(f'{p} holds no finite intervals')
    return out


def write_parameter_file(path: str | Path, sections: Sections, result: Identification,
                         bags: Sequence[str]) -> Path:
    """Write the file with a header: where it came from, each value's 95 % interval (also
    beside it, machine-readable, for robust tuning: :func:`intervals_path`)."""
    lines = [f'# Identified by ./ehs identify on {time.strftime("%Y-%m-%d %H:%M")} from '
             f'{", ".join(bags)}',
             '# fit NRMSE: ' + ', '.join(f'{k} {100 * v:.1f} %'
                                         for k, v in result.nrmse.items()),
             '# 95 % intervals (batch means over '
             f'{result.blocks} blocks, widened by the doubted fixed values):']
    lines += [f'#   {e.name}: {e.value:.6g} [{e.low:.6g}, {e.high:.6g}] (start {e.start:.6g}'
              + (f'; noise alone [{e.noise_low:.6g}, {e.noise_high:.6g}], widened for '
                 f'{", ".join(e.absorbed)}' if e.absorbed else '') + ')'
              for e in result.estimates]
    lines += [f'# note: {n}' for n in result.notes]
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text('\n'.join(lines) + '\n' + dump_sections(sections))
    intervals_path(out).write_text(json.dumps({
        'parameter_file': out.name, 'bags': list(bags), 'level': 0.95,
        'intervals': {e.name: {'value': e.value, 'low': e.low, 'high': e.high}
                      for e in result.estimates}}, indent=1) + '\n')
    return out


def model_sections(sections: Sections) -> Sections:
    """The identified model for the observer and the controller only: what a rig's own graph
    takes (its plant is the rig, real or a stand-in, and keeps its own values)."""
    fields = {f.name for f in dataclasses.fields(PlantParameters)}
    out: Sections = []
    for node in (topics.OBSERVER_NODE, topics.CONTROLLER_NODE):
        values = {k: v for k, v in values_for(sections, node).items() if k in fields}
        out.append((f'/**/{node}', values))
    return out
