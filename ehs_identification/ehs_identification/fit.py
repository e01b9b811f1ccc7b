"""Fit plant parameters to recordings: simulation error over segments, by least squares.

The model is the simulator's own (:func:`ehs_plant_sim.dynamics.simulate_lanes`, the
kernel the plant node and the twin integrate with), driven by the recorded valve command.
An electro-hydraulic actuator integrates its command, so one simulation of a whole record
drifts with any error in the leakage; the record is cut into segments (1 s by default), each
started from the state the readings give at its first sample (Savitzky-Golay smoothed, the
velocity from the force's derivative) and pulled toward the readings during a warm-up (0.1 s)
that is not scored: the position and the chamber pressures' common level are integrators,
and an error in their start would otherwise last the whole segment. This is multiple
shooting with the shooting states taken from the data, not fitted.

Residuals are weighted per channel, first by the noise level read off the data (the readings
less their smoothing), then by each channel's residual RMS (the maximum-likelihood weights
for Gaussian errors of unknown level), and scipy's ``least_squares`` (trust-region
reflective) fits theta = ln(value / start). The 95 % intervals come from batch means: the fit
repeated (one pass, the same weights) on disjoint blocks of segments, the spread of the block
estimates over sqrt(blocks) with Student's t. The Jacobian's curvature (s^2 (J^T J)^-1) is
not used for them: the cost of a chattering, frictional plant is rugged at small scales, and
its curvature promised intervals 10-50 times narrower than the spread over noise seeds
measured on the same rig.

Batch means count the noise, not the model's structure: a value the fit holds fixed but the
rig does not share (its entrained air) is absorbed by the freed values, in every block alike.
So each doubted value (``FitSettings.doubts``: the structure's values a catalogue cannot give,
with a relative range) is moved to each end of its range and the fit repeated from the result
(a few coarse steps, the same weights); how far each freed value moves is added to that side
of its interval, and the values that moved beyond their noise interval are named in a note.
No rclpy.
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import get_num_threads, njit, prange
from scipy.optimize import least_squares
from scipy.signal import savgol_filter
from scipy.stats import qmc
from scipy.stats import t as student_t
from threadpoolctl import threadpool_limits

from ehs_common.parameters import ParameterError
from ehs_identification.errors import IdentificationError, MissingData, NotIdentifiable
from ehs_identification.free_parameters import (
    apply_theta,
    check_doubts,
    check_free,
    current_value,
    relative_factor,
    start_values,
    with_values,
)
from ehs_identification.recordings import Recording
from ehs_plant_sim.dynamics import (
    N_STATES,
    Integrator,
    integrator_of,
    pack_coefficients,
    simulate_lanes,
)
from ehs_plant_sim.plant_file import PlantRecords

CHANNELS = ('force', 'p1', 'p2')
# The rig structure's values that a catalogue cannot give and the fit does not free, with how
# far (relative, each way) a rig may be from them: the entrained air (0.5 % by default; the
# issue's stand-in moved it to 0.7 % and the bulk modulus came out 6-10 % low, outside its
# noise interval). A doubt on a value that changes nothing (the effect off) costs one
# simulation and widens nothing.
DEFAULT_DOUBTS: tuple[tuple[str, float], ...] = (('air_fraction', 0.5),)
MAX_DELAY_SAMPLES = 2
_FAILED_RESIDUAL = 1e3  # per sample of a segment whose simulation left the stroke


@dataclass(frozen=True)
class FitSettings:
    """How the fit cuts and scores the recordings."""

    segment_s: float = 1.0       # length of each simulated segment [s]
    warmup_s: float = 0.1        # unscored start of each segment, the readings pulling it [s]
    nudge_gain: float = 0.05     # how hard, per sample, during the warm-up [-]
    smoothing_s: float = 0.021   # Savitzky-Golay window for the segments' start states [s]
    max_relative_std: float = 0.25  # a parameter known worse than this (1 sigma) is refused
    blocks: int = 4              # disjoint blocks of segments the intervals come from
    scout_starts: int = 3        # spread starts tried before the fit (0: from the start only)
    scout_factor: float = 1.5    # ... within this factor of the start values
    # Segments (spread evenly over the recordings) the loop-delay search and the scouting
    # fit on; 0: all. They only choose a delay and a start, which 4 of 10 segments choose as
    # well as all of them (bench/identification.py), at 40 % of the simulations' cost.
    scout_segments: int = 4
    max_evaluations: int = 200   # simulations in a fit's first pass, half in its second
    ftol: float = 1e-5           # stop when a step lowers the cost by less than this share
    # The fit's RK4 step [s]; 0: the structure's own (the simulator's: the model the twin
    # runs). Twice the default (0.1 ms) halves the time but biases the fit: the friction's
    # tanh has lambda h = 1.6 there, and on the hidden rig of the tests the bulk modulus came
    # out 0.46 % low against 0.08 % at the simulator's 0.05 ms.
    max_substep_s: float = 0.0
    bound_factor: float = 5.0    # theta is kept within a factor of this of its start
    # Whole samples of delay in the loop between a recorded command and the readings it
    # moves: the sensors' delay plus the link's (0 in lockstep, ~1 over a realtime link, whose
    # device applies a command from its next period). -1: pick the best of
    # 0..MAX_DELAY_SAMPLES by the start model's cost.
    delay_samples: int = -1
    # Readings a realtime link dropped are bridged with the valve holding the drive the next
    # reading reports: right while the device holds on and no late command lands in the gap,
    # wrong once its watchdog (20 ms by default) put 0 V on the valve. A longer gap than this
    # ends a segment; the next starts at the reading after it, with its own warm-up [s].
    # Measured on two 1 kHz bridge excitations of a hidden rig with a core busy (12-15 % of
    # the readings dropped; docs/identification.md): 3 ms put every value but friction within
    # 1.4 % of the truth, 10 ms the flow gain 3.6 % and the spool 4.5 % off, 20 ms the static
    # friction 16 %; 0-2 ms did as well as 3.
    max_bridged_gap_s: float = 0.003
    # (name, relative range) of fixed values the intervals must hold under (module docstring)
    doubts: tuple[tuple[str, float], ...] = DEFAULT_DOUBTS

    def __post_init__(self) -> None:
        bad = [f'{n}:{r:g}' for n, r in self.doubts if not 0.0 < r < 1.0]
        if bad:
            raise ParameterError(f'a doubt is a relative range in (0, 1), got {", ".join(bad)}')
        if not (0 < self.warmup_s < self.segment_s):
            raise ParameterError(f'need 0 < warmup_s < segment_s, got {self.warmup_s:g}, '
                                 f'{self.segment_s:g} s')
        if not self.max_bridged_gap_s >= 0:
            raise ParameterError(f'max_bridged_gap_s must be >= 0 s, got '
                                 f'{self.max_bridged_gap_s:g}')
        if not self.max_relative_std > 0 or not self.bound_factor > 1:
            raise ParameterError('max_relative_std must be > 0 and bound_factor > 1')


@dataclass(frozen=True)
class Estimate:
    """One fitted parameter: its value and 95 % interval (in its unit, the noise's widened by
    the doubted values' shifts), the noise's relative 1 sigma, the noise's 95 % interval
    alone, and the doubted values that moved it beyond that."""

    name: str
    start: float
    value: float
    low: float
    high: float
    relative_std: float
    noise_low: float = math.nan
    noise_high: float = math.nan
    absorbed: tuple[str, ...] = ()

    def contains(self, value: float) -> bool:
        """Whether ``value`` lies in the 95 % interval."""
        return self.low <= value <= self.high


@dataclass(frozen=True)
class Identification:
    """The result of :func:`identify`."""

    estimates: tuple[Estimate, ...]
    records: PlantRecords           # the structure with the fitted values and the loop delay
    nrmse: dict[str, float]         # per channel, over the scored samples [-]
    blocks: int                     # disjoint blocks the intervals' spread was taken over
    delay_samples: int              # between a recorded command and the readings it moves
    evaluations: int
    wall_s: float
    samples: int                    # scored samples per channel
    notes: tuple[str, ...] = field(default=())


@njit(cache=True, parallel=True)
def _simulate_runs(x0s: np.ndarray, c: np.ndarray, starts: np.ndarray, lengths: np.ndarray,
                   volts: np.ndarray, readings: np.ndarray, integ: Integrator, nudge: int,
                   gain: float, out: np.ndarray, out_of: np.ndarray,
                   threads: int) -> np.ndarray:
    """:func:`~ehs_plant_sim.dynamics.simulate_lanes` of every run (a segment under one
    parameter set), the runs shared out over ``threads`` threads, each thread's advanced
    together in lanes; returns the samples each simulated. (The thread count comes from the
    caller: numba's get_num_threads in here would keep the function out of the cache.)"""
    runs = len(starts)
    chunks = max(1, min(threads, runs))
    done = np.zeros(runs, dtype=np.int64)
    for t in prange(chunks):
        a, b = t * runs // chunks, (t + 1) * runs // chunks
        done[a:b] = simulate_lanes(x0s[a:b].copy(), c[a:b].copy(), starts[a:b].copy(),
                                   lengths[a:b].copy(), volts, readings, integ, nudge, gain,
                                   out, out_of[a:b].copy())
    return done


@dataclass
class _Problem:
    """The recordings cut into segments, with everything the residual function needs."""

    outputs: np.ndarray      # (N, 3) measured readings, recordings end to end
    volts: np.ndarray        # (N,)
    starts: np.ndarray       # first sample of each segment
    lengths: np.ndarray      # samples of each segment
    smooth: np.ndarray       # (N, 3) smoothed readings (the segments' start states)
    rate: np.ndarray         # (N,) smoothed force rate [N/s]
    scored: np.ndarray       # (N,) bool: the samples that count
    period_s: float
    warmup: int              # samples of each segment's warm-up (the readings pull the state)
    nudge_gain: float
    segment_of: np.ndarray   # (N,) the segment each sample belongs to
    max_substep_s: float
    measured: np.ndarray     # (N,) bool: a reading came (else bridged over a dropped one)

    def simulate(self, records: PlantRecords) -> tuple[np.ndarray, np.ndarray]:
        """The readings the model gives for every segment, and the samples each completed."""
        outs, dones = self.simulate_many([records])
        return outs[0], dones[0]

    def simulate_many(self, sets: Sequence[PlantRecords]) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`simulate` of each parameter set (all of one structure: the same effects and
        integrator), every segment of every set advanced together in lanes: (R, N, 3)
        readings and (R, segments) samples completed."""
        segments = len(self.starts)
        x0s, coeffs, integ = [], [], None
        for p, s, e in sets:
            s = dataclasses.replace(s, period_s=self.period_s,
                                    max_substep_s=self.max_substep_s or s.max_substep_s)
            c = pack_coefficients(p, s, e)
            this = integrator_of(p, s, e)
            if integ is not None and this != integ:
                raise ValueError('simulate_many: every set needs the same integrator')
            integ = this
            x0s.append(self.start_states(p.spring_stiffness_n_per_m))
            coeffs.append(np.repeat(c[None, :], segments, axis=0))
        out = np.zeros((len(sets), *self.outputs.shape))
        if not sets:
            return out, np.zeros((0, segments), dtype=np.int64)
        assert integ is not None
        done = _simulate_runs(np.concatenate(x0s), np.concatenate(coeffs),
                              np.tile(self.starts, len(sets)), np.tile(self.lengths, len(sets)),
                              self.volts, self.outputs, integ, self.warmup, self.nudge_gain,
                              out, np.repeat(np.arange(len(sets)), segments),
                              get_num_threads())
        return out, done.reshape((len(sets), segments))

    def start_states(self, ks: float) -> np.ndarray:
        """Each segment's start: xp = F/ks, vp = F'/ks, pressures, the spool at the command
        held before it (at rest with it), sensors reading the smoothed values."""
        x0 = np.zeros((len(self.starts), N_STATES))
        for i, a in enumerate(self.starts):
            f, p1, p2 = self.smooth[a]
            v = self.volts[a - 1] if a > 0 else 0.0
            x0[i] = (f / ks, self.rate[a] / ks, p1, p2, v if math.isfinite(v) else 0.0, 0.0,
                     f, p1, p2)
        return x0

    def noise_level(self) -> np.ndarray:
        """Each channel's noise level over the scored samples, read off the data: what the
        smoothing of the start states removes [N, Pa, Pa]."""
        keep = self.scored
        return np.asarray(np.std(self.outputs[keep] - self.smooth[keep], axis=0))

    def subset(self, segments: np.ndarray) -> _Problem:
        """The same problem on some of its segments only (the others are not simulated)."""
        return dataclasses.replace(self, starts=self.starts[segments],
                                   lengths=self.lengths[segments],
                                   scored=self.scored & np.isin(self.segment_of, segments))

    def errors(self, records: PlantRecords) -> np.ndarray:
        """(N, 3) simulated minus measured readings, NaN where not scored or where a
        segment's simulation failed."""
        return self.errors_of(*self.simulate(records))

    def errors_of(self, sim: np.ndarray, done: np.ndarray) -> np.ndarray:
        """:meth:`errors` of a simulation already run (:meth:`simulate`'s two results)."""
        err = sim - self.outputs
        for a, n, d in zip(self.starts, self.lengths, done, strict=True):
            if d < n:
                err[a + d:a + n] = np.nan
        err[~self.scored] = np.nan
        return np.asarray(err)


def _delayed(volts: np.ndarray, delay: int) -> np.ndarray:
    """The command as the valve got it ``delay`` samples late (0 V before the first)."""
    if delay <= 0:
        return volts
    return np.concatenate([np.zeros(delay), volts[:-delay]])


def _bridged_runs(present: np.ndarray, max_gap: int) -> list[tuple[int, int]]:
    """The [begin, end) runs of samples with no gap of more than ``max_gap`` missing
    readings inside, each beginning and ending with a reading."""
    k = np.flatnonzero(present)
    if len(k) == 0:
        return []
    cut = np.flatnonzero(np.diff(k) > max_gap + 1)
    return [(int(k[i]), int(k[j]) + 1) for i, j in zip(np.r_[0, cut + 1], np.r_[cut, len(k) - 1],
                                                       strict=True)]


def _problem(recordings: Sequence[Recording], settings: FitSettings,
             delay: int = 0, split_at_gaps: bool = True) -> _Problem:
    """The fit's segments of ``recordings``; ``split_at_gaps``: a gap longer than
    ``settings.max_bridged_gap_s`` ends a segment (False: one run through everything)."""
    periods = {r.period_s for r in recordings}
    if len(periods) != 1:
        raise MissingData(f'the recordings have different sample periods {sorted(periods)} s: '
                          'fit them separately')
    period = periods.pop()
    seg = max(2, round(settings.segment_s / period))
    warm = max(1, round(settings.warmup_s / period))
    win = max(5, round(settings.smoothing_s / period) | 1)  # odd
    max_gap = round(settings.max_bridged_gap_s / period)
    outs, volts, smooth, rate, starts, lengths, scored, measured = ([] for _ in range(8))
    offset = 0
    for r in recordings:
        n = len(r)
        y = r.outputs()
        present = np.isfinite(y).all(axis=1)
        if not present.all():  # readings the link dropped: bridged for the start states and
            k = np.arange(n)   # the warm-up's pull, never scored
            y = np.column_stack([np.interp(k, k[present], y[present, j]) for j in range(3)])
        outs.append(y)
        volts.append(_delayed(r.voltage_v, delay))
        smooth.append(savgol_filter(y, win, 2, axis=0, mode='interp'))
        rate.append(savgol_filter(y[:, 0], win, 2, deriv=1, delta=period, mode='interp'))
        mask = np.zeros(n, dtype=bool)
        for b, e in _bridged_runs(present, max_gap if split_at_gaps else n):
            for a in range(b, e - warm - 1, seg):
                length = min(seg, e - a)
                starts.append(offset + a)
                lengths.append(length)
                mask[a + warm:a + length] = True
        scored.append(mask & present)
        measured.append(present)
        offset += n
    segment_of = np.zeros(offset, dtype=int)
    for i, (a, length) in enumerate(zip(starts, lengths, strict=True)):
        segment_of[a:a + length] = i
    return _Problem(outputs=np.vstack(outs), volts=np.concatenate(volts),
                    starts=np.array(starts), lengths=np.array(lengths),
                    smooth=np.vstack(smooth), rate=np.concatenate(rate),
                    scored=np.concatenate(scored), period_s=period, warmup=warm,
                    nudge_gain=settings.nudge_gain, segment_of=segment_of,
                    max_substep_s=settings.max_substep_s, measured=np.concatenate(measured))


def _nrmse(err: np.ndarray, outputs: np.ndarray, keep: np.ndarray) -> dict[str, float]:
    """||sim - meas|| / ||meas - mean(meas)|| per channel over the kept samples."""
    out = {}
    for j, name in enumerate(CHANNELS):
        e = err[keep, j]
        y = outputs[keep, j]
        out[name] = float(np.sqrt(np.sum(e * e) / np.sum((y - y.mean()) ** 2)))
    return out


def _weighted(err: np.ndarray, mask: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The scored errors times their channel's weight, a failed simulation's samples at a
    large constant, as one vector."""
    e = err[mask] * weights
    return np.where(np.isnan(e), _FAILED_RESIDUAL, e).ravel()


def identify(recordings: Sequence[Recording], records: PlantRecords, free: Sequence[str],
             settings: FitSettings = FitSettings(),
             progress: Callable[[str], None] | None = None) -> Identification:
    """Fit ``free`` parameters of the plant ``records`` to ``recordings``.

    Raises :class:`NotIdentifiable` naming the parameters the data cannot determine (no
    sensitivity, or a relative 1-sigma beyond ``settings.max_relative_std``), MissingData for
    unusable recordings, UnknownParameter for a name that cannot be fitted.
    """
    # BLAS on one thread: OpenBLAS's idle threads busy-wait after each call (its
    # blas_thread_server, OpenMathLib/OpenBLAS#5171), here after every least_squares step's
    # SVD of the Jacobian, on the cores the simulations' numba threads need next. A 10 s rig
    # fit took 16.9 s so and 8.2 s with one BLAS thread (docs/identification.md); the
    # Jacobian is a few columns wide, where a second thread gains nothing.
    with threadpool_limits(limits=1, user_api='blas'):
        return _identify(recordings, records, free, settings, progress)


def _identify(recordings: Sequence[Recording], records: PlantRecords, free: Sequence[str],
              settings: FitSettings, progress: Callable[[str], None] | None) -> Identification:
    """:func:`identify`'s stages."""
    t0 = time.perf_counter()
    names = check_free(free, records)
    check_doubts([n for n, _r in settings.doubts], names, records)
    if not recordings:
        raise MissingData('no recordings to fit')
    f = _Fit(records, names, settings, progress or (lambda _m: None))
    delay = settings.delay_samples if settings.delay_samples >= 0 else f.best_delay(recordings)
    prob = _problem(recordings, settings, delay)
    f.say(f'fitting {len(names)} parameters to {int(prob.scored.sum())} samples x 3 channels '
          f'({len(prob.starts)} segments of {settings.segment_s:g} s), loop delay {delay} '
          'samples')
    first = f.scout(f.scouting_part(prob)) if settings.scout_starts else np.zeros(len(names))
    theta, jac, weights = f.fit(prob, first, 'fit:')
    final = apply_theta(records, names, f.start, theta)
    err_all = prob.errors(final)
    _refuse_the_insensitive(names, jac)
    noise, quantile, blocks = f.intervals(prob, first, weights)
    shifts = f.doubt_shifts(prob, theta, weights, err_all)
    estimates = f.estimates(theta, noise, shifts, quantile)
    _refuse_the_vague(estimates, settings)
    nrmse = _nrmse(err_all, prob.outputs, prob.scored)
    notes = (*(n for r in recordings for n in r.notes), *f.bound_notes(theta),
             *_misfit_notes(prob, nrmse), *_absorbed_notes(estimates, settings))
    # The identified model carries the loop delay as the simulator's sensor delay (a delay
    # of whole samples acts the same anywhere in the loop): predict() and the twin use it.
    final = final._replace(effects=dataclasses.replace(final.effects,
                                                       sensor_delay_samples=delay))
    return Identification(tuple(estimates), final, nrmse, blocks, delay, f.evaluations,
                          time.perf_counter() - t0, int(prob.scored.sum()), notes)


def _noise_weights(part: _Problem) -> np.ndarray:
    """1 / each channel's noise level, so that force [N] and pressures [Pa] count alike."""
    spread = np.std(part.outputs[part.scored], axis=0)
    return np.asarray(1.0 / np.maximum(part.noise_level(), 1e-9 * spread + 1e-300))


class _Fit:
    """One identification's stages over the free parameters theta = ln(value / start), and
    the count of the simulations they ran."""

    def __init__(self, records: PlantRecords, names: Sequence[str], settings: FitSettings,
                 say: Callable[[str], None]) -> None:
        self.records, self.names, self.settings, self.say = records, names, settings, say
        self.start = start_values(names, records)
        self.bound = math.log(settings.bound_factor)
        self.evaluations = 0

    def errors_at(self, part: _Problem, th: np.ndarray) -> np.ndarray:
        """The simulation errors with the parameters at ``th`` (one simulation counted)."""
        return self.errors_many(part, [th])[0]

    def errors_many(self, part: _Problem, thetas: Sequence[np.ndarray]) -> list[np.ndarray]:
        """:meth:`errors_at` of each theta, all simulated together (one simulation each)."""
        self.evaluations += len(thetas)
        sets: list[PlantRecords] = []
        which: list[int] = []
        for i, th in enumerate(thetas):
            try:
                sets.append(apply_theta(self.records, self.names, self.start, th))
                which.append(i)
            except ParameterError:  # outside a record's own bounds: as a failed simulation
                pass
        out = [np.full_like(part.outputs, np.nan) for _ in thetas]
        sims, dones = part.simulate_many(sets)
        for i, sim, done in zip(which, sims, dones, strict=True):
            out[i] = part.errors_of(sim, done)
        return out

    def lanes(self, part: _Problem, keep: np.ndarray,
              w: np.ndarray) -> Callable[[Callable[..., object], Iterable[np.ndarray]],
                                         list[np.ndarray]]:
        """least_squares' ``workers``: the finite-difference Jacobian's thetas (scipy's own
        steps) simulated together in lanes, each the vector its ``fun`` would return."""
        def run(_fun: Callable[..., object], thetas: Iterable[np.ndarray]) -> list[np.ndarray]:
            return [_weighted(e, keep, w) for e in self.errors_many(part, list(thetas))]
        return run

    def fit(self, part: _Problem, theta: np.ndarray, label: str,
            weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Least squares on ``part``: (theta, the last Jacobian, the last weights). Without
        ``weights``, two passes: the noise weights, then 1 / each channel's residual RMS (the
        maximum-likelihood weights for Gaussian errors of unknown level); with, one pass."""
        keep = part.scored
        passes = (1, 2) if weights is None else (2,)
        w = _noise_weights(part) if weights is None else weights
        jac = np.zeros((0, len(self.names)))
        for npass in passes:
            result = least_squares(
                lambda th, ww=w: _weighted(self.errors_at(part, th), keep, ww), theta,
                bounds=(-self.bound, self.bound), method='trf', x_scale='jac',
                diff_step=1e-4, ftol=self.settings.ftol,
                max_nfev=self.settings.max_evaluations // npass,
                workers=self.lanes(part, keep, w))
            theta, jac = result.x, result.jac
            rms = np.sqrt(np.nanmean(self.errors_at(part, theta)[keep] ** 2, axis=0))
            w = 1.0 / np.maximum(rms, 1e-300)
            self.say(f'{label} {self.evaluations} simulations, residual RMS force '
                     f'{rms[0]:.3g} N, P1 {rms[1]:.4g} Pa, P2 {rms[2]:.4g} Pa')
        return theta, jac, w

    def short_fit(self, part: _Problem, th0: np.ndarray,
                  w: np.ndarray) -> tuple[np.ndarray, float]:
        """A few coarse steps from ``th0``: (theta, cost)."""
        r = least_squares(lambda th: _weighted(self.errors_at(part, th), part.scored, w),
                          th0, bounds=(-self.bound, self.bound), method='trf',
                          x_scale='jac', diff_step=1e-4, ftol=1e-3,
                          max_nfev=4 * (len(self.names) + 1),
                          workers=self.lanes(part, part.scored, w))
        return r.x, float(r.cost)

    def scout(self, part: _Problem) -> np.ndarray:
        """The best of short fits from the start and from spread starts (a Latin hypercube
        within a factor ``scout_factor`` of it): the cost has local minima where two
        high-frequency parameters trade off (spool frequency and bulk modulus)."""
        s, d = self.settings, len(self.names)
        w = _noise_weights(part)
        spread = math.log(s.scout_factor)
        cube = qmc.LatinHypercube(d=d, seed=0).random(s.scout_starts)
        best, best_cost = np.zeros(d), math.inf
        for i, th0 in enumerate([np.zeros(d), *(spread * (2.0 * cube - 1.0))]):
            th, cost = self.short_fit(part, th0, w)
            if cost < best_cost:
                best, best_cost = th, cost
            self.say(f'scouting start {i + 1} of {s.scout_starts + 1}: cost {2 * cost:.4g} '
                     f'({self.evaluations} simulations)')
        return best

    def scouting_part(self, part: _Problem) -> _Problem:
        """The segments the choices are made on (:attr:`FitSettings.scout_segments`)."""
        n, k = len(part.starts), self.settings.scout_segments
        if not 0 < k < n:
            return part
        return part.subset(np.unique(np.linspace(0, n - 1, k).round().astype(int)))

    def best_delay(self, recordings: Sequence[Recording]) -> int:
        """The loop delay whose short fit from the start ends lowest [samples]."""
        costs = []
        for d in range(MAX_DELAY_SAMPLES + 1):
            part = self.scouting_part(_problem(recordings, self.settings, d))
            costs.append(self.short_fit(part, np.zeros(len(self.names)),
                                        _noise_weights(part))[1])
            self.say(f'loop delay {d} samples: cost {2 * costs[-1]:.4g} '
                     f'({self.evaluations} simulations)')
        return int(np.argmin(costs))

    def intervals(self, prob: _Problem, first: np.ndarray,
                  weights: np.ndarray) -> tuple[np.ndarray, float, int]:
        """The 95 % half-widths in theta from batch means, their Student's t quantile and
        the block count.

        The same fit, from the same start, on disjoint blocks of segments, each block
        simulating only its own. The cost of a chattering, frictional plant is rugged at
        small scales, and its curvature (J^T J) promises far more than the data hold;
        independent fits on parts of the data show what they do hold."""
        groups = np.array_split(np.arange(len(prob.starts)),
                                min(self.settings.blocks, len(prob.starts)))
        if len(groups) < 2:
            raise MissingData('the recordings make one segment: record longer than '
                              f'{2 * self.settings.segment_s:g} s (or shorten segment_s) for '
                              'intervals')
        blocks = [self.fit(prob.subset(g), first, f'interval block {i + 1} of {len(groups)}:',
                           weights)[0] for i, g in enumerate(groups)]
        spread = np.std(np.array(blocks), axis=0, ddof=1) / math.sqrt(len(groups))
        quantile = float(student_t.ppf(0.975, len(groups) - 1))
        return quantile * spread, quantile, len(groups)

    def doubt_shifts(self, prob: _Problem, theta: np.ndarray, weights: np.ndarray,
                     err: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """For each doubted value: theta's shift when the fit is repeated with it at the low
        and at the high end of its range (a few coarse steps from ``theta``, the same weights:
        a shift of a few per cent needs no finer fit). A freed value, and a doubt whose move
        changes no simulated reading (``err``: the fit's own errors), are left out."""
        out = {}
        for name, rel in self.settings.doubts:
            if name in self.names:
                continue  # fitted: the fit moves it
            v0 = current_value(name, self.records)
            ends: list[np.ndarray] = []
            for sign in (-1.0, 1.0):
                moved = _Fit(with_values(self.records, {name: v0 * (1.0 + sign * rel)}),
                             self.names, self.settings, self.say)
                if not ends and np.array_equal(moved.errors_at(prob, theta), err,
                                               equal_nan=True):
                    self.evaluations += moved.evaluations
                    break  # the structure does not use it
                th = moved.short_fit(prob, theta, weights)[0]
                self.evaluations += moved.evaluations
                self.say(f'{name} at {1.0 + sign * rel:g} x its value: theta moved by up to '
                         f'{np.max(np.abs(th - theta)):.3g} ({self.evaluations} simulations)')
                ends.append(th - theta)
            if ends:
                out[name] = (ends[0], ends[1])
        return out

    def estimates(self, theta: np.ndarray, noise: np.ndarray,
                  shifts: dict[str, tuple[np.ndarray, np.ndarray]],
                  quantile: float) -> list[Estimate]:
        """The estimates: the noise's half-widths ``noise`` (theta; ``quantile`` times the
        batch means' sigma) with each side widened by the largest shift to that side. A range
        is not a sigma: its end's shift is added to the noise's half-width, not in
        quadrature, so that the interval holds the rig wherever in its range the doubted
        value lies."""
        d = len(self.names)
        down, up = np.zeros(d), np.zeros(d)
        for lo_shift, hi_shift in shifts.values():
            down = np.maximum(down, -np.minimum(lo_shift, hi_shift))
            up = np.maximum(up, np.maximum(lo_shift, hi_shift))
        out = []
        for i, (n, s0) in enumerate(zip(self.names, self.start, strict=True)):
            _, noise_low, noise_high = relative_factor(n, self.names, self.start, theta,
                                                       noise[i], self.records)
            value, low, high = relative_factor(n, self.names, self.start, theta, noise[i],
                                               self.records, below=noise[i] + down[i],
                                               above=noise[i] + up[i])
            absorbed = tuple(k for k, (a, b) in shifts.items()
                             if max(abs(a[i]), abs(b[i])) > noise[i])
            out.append(Estimate(n, float(s0), value, low, high,
                                (noise_high - noise_low) / (2.0 * quantile * value)
                                if value > 0 else math.inf, noise_low, noise_high, absorbed))
        return out

    def bound_notes(self, theta: np.ndarray) -> tuple[str, ...]:
        """A note naming the parameters that ended at the fit's bound (if any)."""
        hit = [n for n, t in zip(self.names, theta, strict=True)
               if abs(abs(t) - self.bound) < 1e-3]
        if not hit:
            return ()
        return (f'at the fit bound (x{self.settings.bound_factor:g} of the start; its interval '
                f'means nothing): {", ".join(hit)}',)


def _refuse_the_insensitive(names: Sequence[str], jac: np.ndarray) -> None:
    """NotIdentifiable for the parameters the readings do not depend on."""
    col = np.linalg.norm(jac, axis=0)
    dead = [n for n, c in zip(names, col, strict=True) if not c > 1e-9 * max(col.max(), 1e-300)]
    if dead:
        raise NotIdentifiable(f'the data cannot determine {", ".join(dead)}: the recordings '
                              'do not depend on it (not excited; free fewer parameters or '
                              'record an excitation that reaches it)', dead)


def _refuse_the_vague(estimates: list[Estimate], settings: FitSettings) -> None:
    """NotIdentifiable for the estimates known worse than ``max_relative_std``."""
    vague = [e for e in estimates if not e.relative_std <= settings.max_relative_std]
    if vague:
        raise NotIdentifiable(
            'the data cannot determine ' + ', '.join(
                f'{e.name} (+/-{100 * e.relative_std:.0f} % at 1 sigma)' for e in vague)
            + f': limit {100 * settings.max_relative_std:.0f} %; free fewer or excite longer '
            'or wider', [e.name for e in vague])


def _absorbed_notes(estimates: Sequence[Estimate], settings: FitSettings) -> tuple[str, ...]:
    """A note naming the values that absorbed a doubted one, with their widened range."""
    hit = [e for e in estimates if e.absorbed]
    if not hit:
        return ()
    ranges = dict(settings.doubts)

    def one(e: Estimate) -> str:
        by = ', '.join(f'{k} +/-{100 * ranges[k]:g} %' for k in e.absorbed)
        return (f'{e.name} {100 * (e.low / e.value - 1):+.1f} .. '
                f'{100 * (e.high / e.value - 1):+.1f} % (by {by})')
    return ('moved beyond their noise intervals by a doubted fixed value, so their intervals '
            'hold it: ' + '; '.join(one(e) for e in hit)
            + ' (measure that value, or free it, to narrow them)',)


def _misfit_notes(prob: _Problem, nrmse: dict[str, float]) -> tuple[str, ...]:
    """A note when the force residual is far above the data's noise floor."""
    floor = float(prob.noise_level()[0] / np.std(prob.outputs[prob.scored, 0]))
    if nrmse['force'] <= 3.0 * floor:
        return ()
    return (f'the model does not explain the readings: force NRMSE '
            f'{100 * nrmse["force"]:.0f} % against a noise floor of {100 * floor:.0f} % '
            '(a structure that lacks an effect, or a recorded command that is not what '
            'the valve got, as over a realtime link that misses deadlines)',)


@dataclass(frozen=True)
class Prediction:
    """A model's simulation of a whole recording from its first sample, with the fit."""

    simulated: np.ndarray   # (N, 3) force [N], P1 [Pa], P2 [Pa]
    measured: np.ndarray
    nrmse: dict[str, float]
    completed: bool         # the simulation ran to the end (else it left the stroke)


def predict(recording: Recording, records: PlantRecords,
            settings: FitSettings = FitSettings()) -> Prediction:
    """Simulate a whole recording that starts at rest, in one piece under its command and
    with no pull from the readings (what an unseen episode tests), against the readings; the
    loop delay is the records' ``sensor_delay_samples`` (where an identified file puts it)."""
    one = dataclasses.replace(settings, segment_s=recording.duration_s + recording.period_s,
                              nudge_gain=0.0)
    prob = _problem([recording], one, records.effects.sensor_delay_samples,
                    split_at_gaps=False)
    prob.rate[0] = 0.0  # at rest: the velocity is 0, not the smoothed derivative
    prob.scored[:] = prob.measured
    prob.scored[0] = False
    sim, done = prob.simulate(records)
    err = prob.errors_of(sim, done)
    keep = prob.scored & ~np.isnan(err).any(axis=1)
    if not keep.any():
        raise IdentificationError(f'{recording.name}: the model cannot simulate it (it leaves '
                                  'the stroke at once)')
    return Prediction(sim, prob.outputs, _nrmse(err, prob.outputs, keep),
                      bool(done[0] == len(recording)))


def fit_traces(recordings: Sequence[Recording], result: Identification,
               settings: FitSettings = FitSettings()) -> Prediction:
    """What the fit compared, with the identified model: every recording end to end, its
    segments simulated as in the fit (NaN where not scored)."""
    prob = _problem(recordings, settings, result.delay_samples)
    sim, done = prob.simulate(result.records)
    err = prob.errors_of(sim, done)
    sim[np.isnan(err)] = np.nan
    return Prediction(sim, prob.outputs, _nrmse(err, prob.outputs, prob.scored), True)
