"""Force set-point signals with the derivatives eq 12 needs.

Spec strings (the ``--reference`` option and the ``reference`` parameter):

- ``step:F1`` or ``step:F0:F1[:T]``: F0 before t = T (default 0 s), F1 after [N].
- ``square:LOW:HIGH:HZ``: starts at LOW, HIGH during the first half period, LOW in the second...
  exactly: HIGH for t mod (1/HZ) < 1/(2 HZ), LOW otherwise, so it rises at t = 0.
- ``sine:MEAN:AMP:HZ``: MEAN + AMP*sin(2*pi*HZ*t).
- ``ramp:F0:F1:T``: from F0 to F1 linearly over T seconds, then held.

Steps and square edges are ideal: the derivatives are 0 everywhere (the impulse at the edge
cannot be represented, and feeding a large finite spike would only saturate the valve).
The sine has its analytic derivatives; the ramp its slope while it moves.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ehs_common.parameters import ParameterError
from ehs_controller.backstepping import Reference

KINDS = ('step', 'square', 'sine', 'ramp')
DEFAULT_REFERENCE = 'step:1000'  # the paper's step experiment (Table 3) [N]


@dataclass(frozen=True)
class ReferenceSignal:
    """A parsed reference spec; call :meth:`at` for the set-point at time t [s]."""

    kind: str
    values: tuple[float, ...]

    @classmethod
    def parse(cls, spec: str) -> ReferenceSignal:
        """Parse a spec string; raises :class:`ParameterError` saying what is wrong."""
        kind, _, rest = spec.strip().partition(':')
        if kind not in KINDS:
            raise ParameterError(f'reference kind must be one of {", ".join(KINDS)}, got {spec!r}')
        try:
            vals = tuple(float(v) for v in rest.split(':')) if rest else ()
        except ValueError:
            raise ParameterError(f'reference values must be numbers, got {spec!r}') from None
        if not all(math.isfinite(v) for v in vals):
            raise ParameterError(f'reference values must be finite, got {spec!r}')
        need = {'step': (1, 2, 3), 'square': (3,), 'sine': (3,), 'ramp': (3,)}[kind]
        if len(vals) not in need:
            raise ParameterError(f'{kind} takes {" or ".join(map(str, need))} values, got {spec!r}')
        if kind == 'step' and len(vals) == 1:
            vals = (0.0, vals[0], 0.0)
        elif kind == 'step' and len(vals) == 2:
            vals = (vals[0], vals[1], 0.0)
        if kind in ('square', 'sine') and vals[2] <= 0:
            raise ParameterError(f'{kind} frequency must be > 0 Hz, got {spec!r}')
        if kind == 'ramp' and vals[2] <= 0:
            raise ParameterError(f'ramp duration must be > 0 s, got {spec!r}')
        return cls(kind, vals)

    @property
    def initial_force_n(self) -> float:
        """Force the rig should rest at before the episode starts [N]."""
        return 0.0

    @property
    def spec(self) -> str:
        """The canonical spec string."""
        return ':'.join([self.kind, *(f'{v:g}' for v in self.values)])

    def at(self, t: float) -> Reference:
        """Set-point and derivatives at time ``t`` [s] since the episode start."""
        v = self.values
        if self.kind == 'step':
            return Reference(v[1] if t >= v[2] else v[0])
        if self.kind == 'square':
            low, high, hz = v
            return Reference(high if (t * hz) % 1.0 < 0.5 else low)
        if self.kind == 'sine':
            mean, amp, hz = v
            w = 2.0 * math.pi * hz
            s, c = math.sin(w * t), math.cos(w * t)
            return Reference(mean + amp * s, amp * w * c, -amp * w * w * s, -amp * w ** 3 * c)
        f0, f1, dur = v
        if t >= dur:
            return Reference(f1)
        return Reference(f0 + (f1 - f0) * max(t, 0.0) / dur, (f1 - f0) / dur if t >= 0 else 0.0)
