"""Physical and numerical settings of the rig: the one source of truth (Table 1 of the paper).

Every record is a frozen dataclass whose fields carry their unit in the name and a
:class:`Bound` in their metadata. The same bounds validate values in the pure core and
become ROS parameter descriptors in the nodes (see :mod:`ehs_common.ros_shell`).
No rclpy import here.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, TypeVar

PERIOD_S = 1e-3  # the paper's control period (1 kHz) [s]: every record's default


class ParameterError(ValueError):
    """A setting was refused; the message says which one and why."""


@dataclass(frozen=True)
class Bound:
    """Allowed range of a numeric setting; ``lo_open`` makes the lower bound exclusive."""

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    doc: str = ''

    def check(self, name: str, value: Any) -> str | None:
        """Return why ``value`` is refused for ``name``, or None when it is acceptable."""
        if isinstance(value, (bool, str)):
            return None  # flags and names are checked by the record's cross_checks
        if not isinstance(value, (int, float)):
            return f'{name} must be a number, got {type(value).__name__}'
        if not math.isfinite(value):
            return f'{name} must be finite, got {value}'
        if self.lo_open and value <= self.lo:
            return f'{name} must be > {self.lo:g}, got {value:g}'
        if not self.lo_open and value < self.lo:
            return f'{name} must be >= {self.lo:g}, got {value:g}'
        if value > self.hi:
            return f'{name} must be <= {self.hi:g}, got {value:g}'
        return None


def setting(default: Any, doc: str, lo: float = -math.inf, hi: float = math.inf,
            *, lo_open: bool = False, read_only: bool = True) -> Any:
    """A dataclass field with a bound, a docstring and whether it may change at runtime."""
    return field(default=default, metadata={
        'bound': Bound(lo, hi, lo_open, doc), 'read_only': read_only})


def positive(default: float, doc: str, hi: float = math.inf, *, read_only: bool = True) -> Any:
    """A strictly positive, finite setting."""
    return setting(default, doc, 0.0, hi, lo_open=True, read_only=read_only)


T = TypeVar('T')


def _kind(value: Any) -> str:
    """The parameter kind of a value: flag, number or text."""
    if isinstance(value, bool):
        return 'flag'
    return 'number' if isinstance(value, (int, float)) else 'text'


def problems(record: Any) -> list[str]:
    """Every reason a record is invalid (empty when it is valid)."""
    out: list[str] = []
    for f in dataclasses.fields(record):
        bound = f.metadata.get('bound')
        value = getattr(record, f.name)
        if f.default is not dataclasses.MISSING and _kind(value) != _kind(f.default):
            out.append(f'{f.name} must be a {_kind(f.default)}, got {value!r}')
        elif bound is not None and (reason := bound.check(f.name, value)):
            out.append(reason)
    check = getattr(record, 'cross_checks', None)
    if check is not None and not out:
        out.extend(check())
    return out


def validated(record: T) -> T:
    """Return ``record`` unchanged, or raise :class:`ParameterError` with every reason."""
    reasons = problems(record)
    if reasons:
        raise ParameterError('; '.join(reasons))
    return record


def replace_validated(record: T, **changes: Any) -> T:
    """A copy of ``record`` with ``changes`` applied, refused as a whole if any is invalid."""
    names = {f.name for f in dataclasses.fields(record)}  # type: ignore[arg-type]
    unknown = sorted(set(changes) - names)
    if unknown:
        raise ParameterError(f'unknown setting(s): {", ".join(unknown)}')
    return validated(dataclasses.replace(record, **changes))  # type: ignore[type-var]


@dataclass(frozen=True)
class PlantParameters:
    """Table 1 of the paper (SI units), plus the stroke, which the paper does not give."""

    bulk_modulus_pa: float = positive(1.5e9, 'effective bulk modulus beta [Pa]', 1e11)
    viscous_damping_n_s_per_m: float = setting(500.0, 'viscous damping c [N/(m/s)]', 0.0, 1e9)
    area_head_m2: float = positive(1.256e-3, 'piston area, head end A1 [m^2]', 1.0)
    area_rod_m2: float = positive(6.408e-4, 'piston area, rod end A2 [m^2]', 1.0)
    volume_head_m3: float = positive(3.141e-5, 'head-end volume at xp = 0, V01 [m^3]', 1.0)
    volume_rod_m3: float = positive(1.602e-5, 'rod-end volume at xp = 0, V02 [m^3]', 1.0)
    piston_mass_kg: float = positive(5.0, 'moving mass m [kg]', 1e6)
    valve_flow_gain_m3_per_s_v: float = positive(3.7e-6, 'valve flow gain Kv [m^3/(s V)]', 1.0)
    spring_stiffness_n_per_m: float = positive(2.0e5, 'load spring stiffness ks [N/m]', 1e12)
    stroke_m: float = positive(
        0.02, 'allowed piston travel either side of xp = 0 [m] (not in Table 1)', 10.0)

    @property
    def area_ratio(self) -> float:
        """gamma = A1/A2 [-]."""
        return self.area_head_m2 / self.area_rod_m2

    @property
    def psi1_per_s(self) -> float:
        """psi1 = c/m [1/s]."""
        return self.viscous_damping_n_s_per_m / self.piston_mass_kg

    @property
    def psi2_per_s2(self) -> float:
        """psi2 = ks/m [1/s^2]."""
        return self.spring_stiffness_n_per_m / self.piston_mass_kg

    @property
    def max_force_n(self) -> float:
        """Spring force at the end of the stroke [N]."""
        return self.spring_stiffness_n_per_m * self.stroke_m

    def cross_checks(self) -> list[str]:
        """Checks that involve more than one field."""
        out = []
        for chamber, area, volume in (('head', self.area_head_m2, self.volume_head_m3),
                                      ('rod', self.area_rod_m2, self.volume_rod_m3)):
            if area * self.stroke_m >= volume:
                out.append(f'the {chamber}-end chamber would vanish within the stroke: need '
                           f'area_{chamber}_m2*stroke_m < volume_{chamber}_m3 '
                           f'({area * self.stroke_m:g} >= {volume:g} m^3)')
        return out


@dataclass(frozen=True)
class SimulationSettings:
    """How the simulated rig runs: clock, integration, valve options and sensor noise."""

    period_s: float = positive(PERIOD_S, 'control (sample) period [s]', 1.0)
    max_substep_s: float = positive(5e-5, 'largest RK4 step inside one period [s]', 1e-3)
    voltage_limit_v: float = positive(10.0, 'valve command saturation +/- [V]', 1e3)
    valve_lag: bool = setting(False, 'first-order valve lag on (the paper neglects it)')
    valve_bandwidth_hz: float = positive(100.0, 'valve lag corner frequency [Hz]', 1e5)
    orifice_valve: bool = setting(False, 'sqrt(dp) orifice flow instead of the linear valve')
    supply_pressure_pa: float = positive(7e6, 'supply pressure Ps (orifice valve) [Pa]', 1e9)
    tank_pressure_pa: float = setting(0.0, 'tank pressure Pt (orifice valve) [Pa]', 0.0, 1e9)
    rated_pressure_drop_pa: float = positive(
        3.5e6, 'port pressure drop at which the orifice valve passes Kv*V [Pa]', 1e9)
    initial_rod_pressure_pa: float = setting(
        1e6, 'rod-end pressure P2 at rest after a reset [Pa]', 0.0, 1e9)
    noise: bool = setting(True, 'add Gaussian sensor noise', read_only=False)
    force_noise_std_n: float = setting(10.0, 'load-cell noise, 1 sigma [N]', 0.0, 1e6,
                                       read_only=False)
    pressure_noise_std_pa: float = setting(
        4.25e4, 'pressure-transducer noise, 1 sigma [Pa] (gives ~360 N p-p on x3, Fig 8)',
        0.0, 1e9, read_only=False)
    seed: int = setting(0, 'noise seed, applied at the next reset', 0, 2**63 - 1,
                        read_only=False)

    def cross_checks(self) -> list[str]:
        """Checks that involve more than one field."""
        out = []
        if self.orifice_valve and self.supply_pressure_pa <= self.tank_pressure_pa:
            out.append('supply_pressure_pa must exceed tank_pressure_pa')
        return out

    def substeps(self) -> int:
        """RK4 steps per period: the fewest that keep each step <= max_substep_s."""
        return max(1, math.ceil(self.period_s / self.max_substep_s - 1e-9))


TABLE_1 = PlantParameters()
DEFAULT_SIMULATION = SimulationSettings()


def parameter_file_text() -> str:
    """The shared ``ros__parameters`` YAML with the Table 1 defaults (config/ehs_params.yaml).

    Generated from the records above, so the dataclasses stay the one source of truth; a test
    checks that the committed file matches.
    """
    lines = ['# Table 1 of the paper and the rig defaults, for every node (generated by',
             '# `./ehs params`; edit ehs_common/parameters.py, not this file).',
             '/**:', '  ros__parameters:']
    for record in (TABLE_1, DEFAULT_SIMULATION):
        for f in dataclasses.fields(record):
            if f.metadata.get('read_only', True):
                doc = f.metadata['bound'].doc
                lines.append(f'    {f.name}: {yaml_scalar(getattr(record, f.name))}  # {doc}')
    return '\n'.join(lines) + '\n'


def yaml_scalar(value: Any) -> str:
    """A YAML scalar that keeps floats floats (ROS refuses an int for a double parameter)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        mantissa, e, exponent = repr(value).partition('e')
        # YAML 1.1 reads 2e-05 as a string: always give the mantissa a point.
        return (mantissa if '.' in mantissa else mantissa + '.0') + e + exponent
    return repr(value)
