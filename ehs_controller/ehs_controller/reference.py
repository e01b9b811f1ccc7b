"""Force set-point signals with the derivatives eq 12 needs.

Spec strings (the ``--reference`` option and the ``reference`` parameter):

- ``step:F1`` or ``step:F0:F1[:T]``: F0 before t = T (default 0 s), F1 after [N].
- ``square:LOW:HIGH:HZ``: starts at LOW, HIGH during the first half period, LOW in the second...
  exactly: HIGH for t mod (1/HZ) < 1/(2 HZ), LOW otherwise, so it rises at t = 0.
- ``sine:MEAN:AMP:HZ``: MEAN + AMP*sin(2*pi*HZ*t).
- ``ramp:F0:F1:T``: from F0 to F1 linearly over T seconds, then held.

Excitation signals (``./ehs excite``; MEAN is the operating point, AMP the peak deviation):

- ``chirp:MEAN:AMP:F0:F1:T``: MEAN + AMP*sin(phi(t)), the frequency sweeping linearly from F0
  to F1 [Hz] over T [s] and staying at F1 after.
- ``multisine:MEAN:AMP:F0:F1:N``: N sines at distinct harmonics of F0 spread log-evenly up to
  F1 [Hz], Schroeder phases (a low crest factor), scaled so that the peak over the signal's
  period 1/F0 is AMP (within 0.2 %): periodic, so the bound holds for any length.
- ``prbs:MEAN:AMP:HOLD[:BITS]``: MEAN +/- AMP switched by a maximum-length binary sequence
  (scipy's ``max_len_seq``, BITS of register, default 10) clocked every HOLD [s].

Steps, square and PRBS edges are ideal: the derivatives are 0 everywhere (the impulse at the edge
cannot be represented, and feeding a large finite spike would only saturate the valve).
The sine, chirp and multisine have their analytic derivatives; the ramp its slope while it
moves.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ehs_common.parameters import ParameterError
from ehs_controller.backstepping import Reference

KINDS = ('step', 'square', 'sine', 'ramp', 'chirp', 'multisine', 'prbs')
EXCITATIONS = ('chirp', 'multisine', 'prbs')  # the kinds that excite a plant for identification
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
        need = {'step': (1, 2, 3), 'square': (3,), 'sine': (3,), 'ramp': (3,), 'chirp': (5,),
                'multisine': (5,), 'prbs': (3, 4)}[kind]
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
        if kind in EXCITATIONS:
            _check_excitation(kind, vals, spec)
            if kind == 'prbs' and len(vals) == 3:
                vals = (*vals, 10.0)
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
        if self.kind == 'chirp':
            return _chirp(v, t)
        if self.kind == 'multisine':
            return _multisine(v, t)
        if self.kind == 'prbs':
            mean, amp, hold, bits = v
            seq = _prbs_bits(int(bits))
            return Reference(mean + amp * seq[int(max(t, 0.0) / hold) % len(seq)])
        f0, f1, dur = v
        if t >= dur:
            return Reference(f1)
        return Reference(f0 + (f1 - f0) * max(t, 0.0) / dur, (f1 - f0) / dur if t >= 0 else 0.0)


def _check_excitation(kind: str, v: tuple[float, ...], spec: str) -> None:
    """Raise :class:`ParameterError` for an excitation spec that cannot be generated."""
    if v[1] < 0:
        raise ParameterError(f'{kind} amplitude must be >= 0 N, got {spec!r}')
    if kind in ('chirp', 'multisine') and not 0 < v[2] <= v[3]:
        raise ParameterError(f'{kind} needs 0 < F0 <= F1 [Hz], got {spec!r}')
    if kind == 'chirp' and v[4] <= 0:
        raise ParameterError(f'chirp sweep time must be > 0 s, got {spec!r}')
    if kind == 'multisine':
        n = v[4]
        if n != int(n) or not 1 <= n <= v[3] / v[2]:
            raise ParameterError(f'multisine needs a whole N from 1 to F1/F0 = {v[3] / v[2]:g} '
                                 f'(distinct harmonics of F0), got {spec!r}')
    if kind == 'prbs':
        if v[2] <= 0:
            raise ParameterError(f'prbs hold time must be > 0 s, got {spec!r}')
        if len(v) == 4 and (v[3] != int(v[3]) or not 2 <= v[3] <= 24):
            raise ParameterError(f'prbs register length must be a whole 2..24, got {spec!r}')


def _chirp(v: tuple[float, ...], t: float) -> Reference:
    """Linear chirp MEAN + AMP sin(phi): phi' = 2 pi f(t), f from F0 to F1 over T, then F1."""
    mean, amp, f0, f1, dur = v
    t = max(t, 0.0)
    slope = (f1 - f0) / dur  # [Hz/s]
    if t <= dur:
        phi = 2.0 * math.pi * (f0 * t + 0.5 * slope * t * t)
        w, dw = 2.0 * math.pi * (f0 + slope * t), 2.0 * math.pi * slope
    else:
        phi = 2.0 * math.pi * (f0 * dur + 0.5 * slope * dur * dur + f1 * (t - dur))
        w, dw = 2.0 * math.pi * f1, 0.0
    s, c = math.sin(phi), math.cos(phi)
    return Reference(mean + amp * s, amp * w * c, amp * (dw * c - w * w * s),
                     amp * (-w ** 3 * c - 3.0 * w * dw * s))


@functools.lru_cache(maxsize=32)
def _multisine_components(f0: float, f1: float, n: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(angular frequencies [rad/s], Schroeder phases [rad], 1 / peak of the unit-amplitude
    sum over its period 1/F0)."""
    top = int(f1 / f0 + 1e-9)
    picked: list[int] = []
    for g in np.geomspace(1.0, top, n):  # log-even, each at least one above the last
        picked.append(min(max(round(g), picked[-1] + 1 if picked else 1), top))
    w = 2.0 * math.pi * f0 * np.array(picked, dtype=float)
    k = np.arange(1, n + 1)
    phase = -math.pi * k * (k - 1) / n
    # The peak over one period, on a grid fine enough for the highest harmonic (64 points a
    # cycle: within 0.12 % of the true peak), then the scale makes the bound exact there.
    t = np.linspace(0.0, 1.0 / f0, 64 * int(top) + 1)
    peak = float(np.max(np.abs(np.sin(np.outer(t, w) + phase).sum(axis=1))))
    return w, phase, 1.0 / peak


def _multisine(v: tuple[float, ...], t: float) -> Reference:
    """Schroeder-phased multisine and its analytic derivatives."""
    mean, amp, f0, f1, n = v
    w, phase, scale = _multisine_components(f0, f1, int(n))
    a = amp * scale
    arg = w * max(t, 0.0) + phase
    s, c = np.sin(arg), np.cos(arg)
    return Reference(mean + a * float(s.sum()), a * float((w * c).sum()),
                     -a * float((w * w * s).sum()), -a * float((w ** 3 * c).sum()))


@functools.lru_cache(maxsize=8)
def _prbs_bits(bits: int) -> np.ndarray:
    """One period (2^bits - 1) of a maximum-length sequence as +/-1."""
    from scipy.signal import max_len_seq
    seq, _ = max_len_seq(bits)
    return np.asarray(2.0 * seq.astype(float) - 1.0)
