"""Episode performance figures from sampled force and reference (pure numpy).

All integrals use the trapezoidal rule over the recorded samples, with t measured from the
episode start (the first sample), so they depend on the sample period only through the
quadrature. ITAE is eq 21: integral of t*|e(t)| dt [N s^2].
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

FITNESS_KINDS = ('itae', 'iae', 'ise', 'itse')


@dataclass(frozen=True)
class EpisodeMetrics:
    """Figures of one episode; NaN where a figure does not apply (no step, never reached)."""

    itae_n_s2: float           # integral t*|e| dt [N s^2]
    iae_n_s: float             # integral |e| dt [N s]
    ise_n2_s: float            # integral e^2 dt [N^2 s]
    itse_n2_s2: float          # integral t*e^2 dt [N^2 s^2]
    rise_time_s: float         # 10 % -> 90 % of the first step [s]
    overshoot_pct: float       # peak beyond the first step's target, % of the step
    steady_state_error_n: float  # mean of r - y over the last 10 % of the first level [N]
    samples: int
    duration_s: float

    def as_dict(self) -> dict[str, float]:
        """Plain dict, for printing and JSON."""
        return asdict(self)

    def fitness(self, kind: str = 'itae') -> float:
        """One of ITAE, IAE, ISE, ITSE by name."""
        return {'itae': self.itae_n_s2, 'iae': self.iae_n_s, 'ise': self.ise_n2_s,
                'itse': self.itse_n2_s2}[kind]


def _first_step(r: np.ndarray, initial_force_n: float) -> tuple[int, int]:
    """(first index of the first step's target level, index where the level changes next).

    The episode starts with the rig at rest at ``initial_force_n``: a reference that differs
    from it at t = 0 (a step at t = 0, a square wave starting high) steps at t = 0.
    """
    change = np.flatnonzero(np.abs(np.diff(r)) > 0) + 1   # indices where a new level starts
    if r[0] != initial_force_n or len(change) == 0:
        return (0, int(change[0]) if len(change) else len(r))
    start = int(change[0])
    return (start, int(change[1]) if len(change) > 1 else len(r))


def episode_metrics(t_s: np.ndarray, force_n: np.ndarray, reference_n: np.ndarray,
                    initial_force_n: float = 0.0) -> EpisodeMetrics:
    """Figures of one episode from aligned samples (times [s], force [N], reference [N])."""
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(force_n, dtype=float)
    r = np.asarray(reference_n, dtype=float)
    if not (t.shape == y.shape == r.shape) or t.ndim != 1:
        raise ValueError(f'need equal 1-D arrays, got {t.shape}, {y.shape}, {r.shape}')
    if len(t) < 2:
        raise ValueError(f'need at least 2 samples, got {len(t)}')
    t = t - t[0]
    e = r - y
    ae = np.abs(e)
    itae = float(np.trapezoid(t * ae, t))
    iae = float(np.trapezoid(ae, t))
    ise = float(np.trapezoid(e * e, t))
    itse = float(np.trapezoid(t * e * e, t))
    rise = over = sse = float('nan')
    i0, i1 = _first_step(r, initial_force_n)
    before = r[i0 - 1] if i0 > 0 else initial_force_n
    step = r[i0] - before
    if step != 0.0:
        ys = (y[i0:i1] - before) / step     # normalised: 0 before, 1 at the target
        ts = t[i0:i1]
        hit10 = np.flatnonzero(ys >= 0.1)
        hit90 = np.flatnonzero(ys >= 0.9)
        if len(hit10) and len(hit90):
            rise = float(ts[hit90[0]] - ts[hit10[0]])
        over = float(max(0.0, (ys.max() - 1.0) * 100.0))
        tail = max(1, (i1 - i0) // 10)
        sse = float(np.mean(e[i1 - tail:i1]))
    return EpisodeMetrics(itae, iae, ise, itse, rise, over, sse, len(t), float(t[-1]))
