"""Which plant values identification may fit, and how a fitted vector maps onto the records.

A free parameter is any real-valued, strictly positive setting of the plant's three records
(:class:`~ehs_plant_sim.plant_file.PlantRecords`) that changes the model's response to a
command: Table 1's physics, the valve and supply, the rig effects. It is fitted as
theta = ln(value / start), so that one step is a relative change whatever the unit and the
value stays positive. No rclpy.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ehs_common.parameters import (
    ParameterError,
    PlantParameters,
    SimulationSettings,
    replace_validated,
)
from ehs_plant_sim.plant_file import PlantRecords
from ehs_plant_sim.rig_effects import RigEffects

# The records' fields that set the sampling, the integrator or the noise, and the geometry
# a rig's drawings give (areas, volumes, stroke): fixed, never fitted.
_FIXED = frozenset({
    'period_s', 'max_substep_s', 'voltage_limit_v', 'force_noise_std_n', 'pressure_noise_std_pa',
    'seed', 'noise_bandwidth_hz', 'force_range_n', 'pressure_range_pa', 'stroke_m',
    'area_head_m2', 'area_rod_m2', 'operating_force_n', 'adc_bits', 'sensor_delay_samples',
    'friction_smoothing_m_per_s', 'polytropic_index', 'initial_rod_pressure_pa'})
# What `./ehs identify` frees unless told: the values a rig's catalogue gives least well and
# the stand-in rigs perturb (bulk modulus, flow gain, valve leakage, friction, spool). Both
# friction levels: with the breakaway level fixed, a stand-in whose friction is 30 % off came
# out with its Coulomb level 31 % off (the fit put the breakaway's error there).
DEFAULT_FREE = ('bulk_modulus_pa', 'valve_flow_gain_m3_per_s_v', 'valve_leakage_m3_per_s_pa',
                'coulomb_friction_n', 'static_friction_n', 'spool_natural_frequency_hz')
PAPER_FREE = ('bulk_modulus_pa', 'valve_flow_gain_m3_per_s_v', 'viscous_damping_n_s_per_m')


def default_free(structure: str) -> tuple[str, ...]:
    """What is fitted unless told, for the ``rig`` or the ``paper`` model structure."""
    return DEFAULT_FREE if structure == 'rig' else PAPER_FREE


class UnknownParameter(ParameterError):
    """A name that is not a free-able plant value; the message lists what is."""


def _record_of(name: str, records: PlantRecords) -> int:
    for i, kind in enumerate((PlantParameters, SimulationSettings, RigEffects)):
        if name in {f.name for f in dataclasses.fields(kind)}:
            return i
    return -1


def freeable(records: PlantRecords) -> list[str]:
    """Every name :func:`check_free` accepts for these records, in record order."""
    out = []
    for rec in records:
        for f in dataclasses.fields(rec):
            value = getattr(rec, f.name)
            if f.name in _FIXED or isinstance(value, bool) or not isinstance(value, float):
                continue
            out.append(f.name)
    return out


def check_free(names: Sequence[str], records: PlantRecords) -> tuple[str, ...]:
    """``names`` if each can be fitted in this structure; raises :class:`UnknownParameter`."""
    ok = set(freeable(records))
    problems = []
    for n in names:
        if n not in ok:
            problems.append(f'{n!r} is not a plant value that can be fitted')
        elif getattr(records[_record_of(n, records)], n) <= 0.0:
            problems.append(f'{n!r} starts at 0: give it a positive start value with --params')
    if len(set(names)) != len(names):
        problems.append('a parameter is named twice')
    if problems:
        raise UnknownParameter('; '.join(problems) + f' (free-able: {", ".join(sorted(ok))})')
    return tuple(names)


def check_doubts(doubts: Sequence[str], free: Sequence[str], records: PlantRecords) -> None:
    """Raises :class:`UnknownParameter` unless each doubted value is a fit-able value of these
    records (one also freed is fitted, and its doubt moot)."""
    ok = set(freeable(records))
    problems = [f'{n!r} is not a plant value' for n in doubts if n not in ok]
    if problems:
        raise UnknownParameter('doubts: ' + '; '.join(problems)
                               + f' (doubt-able: {", ".join(sorted(ok - set(free)))})')


def start_values(names: Sequence[str], records: PlantRecords) -> np.ndarray:
    """The records' values of ``names`` (the fit's start and its theta = 0)."""
    return np.array([float(getattr(records[_record_of(n, records)], n)) for n in names])


def with_values(records: PlantRecords, values: dict[str, float]) -> PlantRecords:
    """The records with ``values`` set, each record validated (raises ParameterError)."""
    changes: list[dict[str, Any]] = [{}, {}, {}]
    for name, v in values.items():
        changes[_record_of(name, records)][name] = float(v)
    p, s, e = changes
    return PlantRecords(replace_validated(records.plant, **p) if p else records.plant,
                        replace_validated(records.simulation, **s) if s else records.simulation,
                        replace_validated(records.effects, **e) if e else records.effects)


# (a, b): a must not fall below b (a record's cross-check: the breakaway friction is at least
# the Coulomb level). When a is free it is fitted as its excess over b, a = b + (a0 - b0) e^theta,
# so that no value of theta crosses the constraint and the cost has no cliff or flat there.
_AT_LEAST = (('static_friction_n', 'coulomb_friction_n'),)


def current_value(name: str, records: PlantRecords) -> float:
    """The records' value of ``name``."""
    return float(getattr(records[_record_of(name, records)], name))


def apply_theta(records: PlantRecords, names: Sequence[str], start: np.ndarray,
                theta: np.ndarray) -> PlantRecords:
    """The records at theta: value = start * exp(theta), except a constrained value (see
    ``_AT_LEAST``), whose excess over its floor scales by exp(theta)."""
    factor = {n: math.exp(t) for n, t in zip(names, theta, strict=True)}
    values = {n: float(s * factor[n]) for n, s in zip(names, start, strict=True)}
    for a, b in _AT_LEAST:
        if a in values:
            a0 = float(start[list(names).index(a)])
            b0 = current_value(b, records)
            floor = values.get(b, b0)
            values[a] = floor + (a0 - b0) * factor[a]
        elif b in values and values[b] > current_value(a, records):
            values[b] = current_value(a, records)  # held on the fixed breakaway level
    return with_values(records, values)


def relative_factor(name: str, names: Sequence[str], start: np.ndarray, theta: np.ndarray,
                    sigma: float, records: PlantRecords, below: float | None = None,
                    above: float | None = None) -> tuple[float, float, float]:
    """(value, low, high) of ``name`` at theta and at theta - ``below`` and + ``above`` on its
    own axis (each ``sigma`` unless given)."""
    out = []
    for shift in (0.0, -(sigma if below is None else below), sigma if above is None else above):
        t = np.array(theta, dtype=float)
        t[list(names).index(name)] += shift
        out.append(current_value(name, apply_theta(records, names, start, t)))
    return out[0], min(out[1:]), max(out[1:])


def record_kind(name: str, records: PlantRecords) -> str:
    """'plant' (Table 1: every node's model), 'simulation' or 'effects' (the simulator's)."""
    return PlantRecords._fields[_record_of(name, records)]
