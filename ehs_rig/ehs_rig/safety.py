"""The valve-side safety supervisor: limits, a latched fault, watchdogs, loop latency.

It runs in the process that owns the valve (the simulator or the hardware bridge), so it keeps
holding when any other node dies. Every measurement and every valve command passes through it:
a value outside its limit, or a silence longer than a watchdog allows, latches a fault; from
then on the valve gets 0 V until :meth:`Supervisor.clear` (a service call, never automatic).
No rclpy; times are seconds on one monotonic clock chosen by the caller (wall time in a node,
simulated time in the twin). The per-sample checks are compiled functions
(:func:`within_limits`, :func:`force_rate_push`, :func:`command_ok`) that the batched twin runs
too; the fault's record and reason stay here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from ehs_common.outcomes import FaultKind
from ehs_common.parameters import positive, setting


@njit(cache=True, inline='always')
def within_limits(bounds: np.ndarray, force_n: float, p1_pa: float, p2_pa: float) -> bool:
    """The readings are inside ``bounds`` = (|F| limit, P1 min, P1 max, P2 min, P2 max) [N,
    Pa]; one chained comparison, and NaN fails it."""
    return bool(-bounds[0] <= force_n <= bounds[0] and bounds[1] <= p1_pa <= bounds[2]
                and bounds[3] <= p2_pa <= bounds[4])


@njit(cache=True, inline='always')
def force_rate_push(ring_k: np.ndarray, ring_f: np.ndarray, n: int, sample: int,
                    force_n: float, limit_n_per_sample: float) -> tuple[int, int]:
    """Push (sample, force [N]) on the ring of the last window + 1 readings (``n`` pushed so
    far; a sample not after the last one starts it over). Returns (n after the push, the ring
    index of the oldest entry when the force moved more than ``limit_n_per_sample`` per sample
    since it, else -1)."""
    size = len(ring_k)
    if n > 0 and sample <= ring_k[(n - 1) % size]:
        n = 0  # a new episode or a reset: the rate starts over
    i = n % size
    ring_k[i] = sample
    ring_f[i] = force_n
    n += 1
    if n >= size:
        j = n % size  # the oldest entry
        if abs(force_n - ring_f[j]) > limit_n_per_sample * (sample - ring_k[j]):
            return n, j
    return n, -1


@njit(cache=True, inline='always')
def command_ok(voltage_v: float, limit_v: float) -> bool:
    """The valve command is within +/- ``limit_v`` [V] (NaN is not)."""
    return -limit_v <= voltage_v <= limit_v


@dataclass(frozen=True)
class SafetyLimits:
    """Limits and watchdogs of the supervisor (ROS parameters ``safety.*``, read-only)."""

    force_limit_n: float = positive(
        3800.0, '|measured force| above which the valve is closed [N] (95 % of the stroke force)',
        1e9)
    # The paper's linear valve model has no cavitation: a chattering command swings the
    # simulated pressures to about -12..+25 MPa (measured over PSO-range gains, both modes), so
    # the lower limits default to -20 MPa. On a real rig set them near 0 (a sensor fault).
    p1_min_pa: float = setting(-2e7, 'head-end pressure P1 lower limit [Pa] (real rig: ~0)',
                               -1e9, 1e10)
    p1_max_pa: float = setting(3.5e7, 'head-end pressure P1 upper limit [Pa] (350 bar)',
                               -1e9, 1e10)
    p2_min_pa: float = setting(-2e7, 'rod-end pressure P2 lower limit [Pa] (real rig: ~0)',
                               -1e9, 1e10)
    p2_max_pa: float = setting(3.5e7, 'rod-end pressure P2 upper limit [Pa] (350 bar)',
                               -1e9, 1e10)
    command_limit_v: float = positive(
        10.0, '|valve command| above which the command is a fault [V] (the valve rating)', 1e3)
    force_rate_limit_n_per_s: float = positive(
        5e4, '|force rate| limit, taken over force_rate_window_s [N/s] (the valve can '
        'drive ~6 kN/s on Table 1)', 1e12)
    # A time, not a sample count: the rate of a noisy reading over a window of n samples has
    # a spread of ~sqrt(2) sigma / (n T), so a fixed count would trip on noise alone at a
    # shorter period (10 samples of 0.1 ms: ~14 kN/s 1 sigma).
    force_rate_window_s: float = positive(
        0.01, 'time the force rate is taken over [s], rounded to whole samples (at least one; '
        '10 N sensor noise gives ~1.4 kN/s 1 sigma over 10 ms)', 10.0)
    measurement_timeout_periods: int = setting(
        20, 'realtime: periods without a measurement before the valve is closed', 1, 1_000_000)
    command_timeout_periods: int = setting(
        20, 'realtime: periods without a valve command before the valve is closed', 1, 1_000_000)

    @property
    def bounds(self) -> np.ndarray:
        """(|F| limit, P1 min, P1 max, P2 min, P2 max) [N, Pa]: what :func:`within_limits`
        takes."""
        return np.array([self.force_limit_n, self.p1_min_pa, self.p1_max_pa, self.p2_min_pa,
                         self.p2_max_pa])

    def cross_checks(self) -> list[str]:
        """Each pressure's lower limit must be below its upper one."""
        return [f'{n}_min_pa must be < {n}_max_pa ({lo:g} >= {hi:g} Pa)'
                for n, lo, hi in (('p1', self.p1_min_pa, self.p1_max_pa),
                                  ('p2', self.p2_min_pa, self.p2_max_pa)) if lo >= hi]


class Fault(NamedTuple):
    """A latched fault: what crossed which limit, when [s] and at which sample."""

    kind: FaultKind
    reason: str
    time_s: float
    sample: int


class Supervisor:
    """Checks measurements and commands against :class:`SafetyLimits`; latches the first fault.

    Watchdogs are armed by :meth:`arm` (an episode in real time) and disarmed by
    :meth:`disarm`; limits are checked whenever values pass through.
    """

    def __init__(self, limits: SafetyLimits, period_s: float) -> None:
        self.limits = limits
        self.period_s = period_s
        self.fault: Fault | None = None
        self.counts = {'faults': 0, 'commands_zeroed': 0, 'watchdog_trips': 0}
        self.window_samples = max(1, round(limits.force_rate_window_s / period_s))
        self._ring_k = np.zeros(self.window_samples + 1, dtype=np.int64)
        self._ring_f = np.zeros(self.window_samples + 1)
        self._n = 0
        self.rate_per_sample_n = limits.force_rate_limit_n_per_s * period_s  # [N per sample]
        self._armed = False
        self._last_measurement_s = 0.0
        self._last_command_s = 0.0
        self._sample = -1
        self.bounds = limits.bounds

    @property
    def ok(self) -> bool:
        """No fault latched: commands pass."""
        return self.fault is None

    def trip(self, kind: FaultKind, reason: str, now_s: float) -> Fault:
        """Latch a fault (the first one stays until cleared) and return the latched one."""
        if self.fault is None:
            self.fault = Fault(kind, reason, now_s, self._sample)
            self.counts['faults'] += 1
        return self.fault

    def clear(self) -> Fault | None:
        """Unlatch the fault (an operator's decision); return the one that was latched."""
        fault, self.fault = self.fault, None
        self._n = 0
        return fault

    def arm(self, now_s: float) -> None:
        """Start the watchdogs (both silences count from now)."""
        self._armed = True
        self._last_measurement_s = self._last_command_s = now_s
        self._n = 0

    def disarm(self) -> None:
        """Stop the watchdogs (between episodes the valve is held at 0 V anyway)."""
        self._armed = False

    def measurement(self, sample: int, force_n: float, p1_pa: float, p2_pa: float,
                    now_s: float) -> bool:
        """Check one measurement; False when a fault is (or already was) latched."""
        self._sample = sample
        self._last_measurement_s = now_s
        if not within_limits(self.bounds, force_n, p1_pa, p2_pa):
            self._limit_fault(sample, force_n, p1_pa, p2_pa, now_s)
            return False
        # Force rate over the last `force_rate_window_s`, from a ring of (sample, force).
        self._n, j = force_rate_push(self._ring_k, self._ring_f, self._n, sample, force_n,
                                     self.rate_per_sample_n)
        if j >= 0:
            k0 = int(self._ring_k[j])
            rate = (force_n - float(self._ring_f[j])) / ((sample - k0) * self.period_s)
            self.trip(FaultKind.FORCE_RATE, f'force rate {rate:.4g} N/s beyond '
                      f'+/-{self.limits.force_rate_limit_n_per_s:g} N/s over samples '
                      f'{k0}..{sample}', now_s)
        return self.fault is None

    def _limit_fault(self, sample: int, force_n: float, p1_pa: float, p2_pa: float,
                     now_s: float) -> None:
        lim = self.limits
        if not (math.isfinite(force_n) and math.isfinite(p1_pa) and math.isfinite(p2_pa)):
            self.trip(FaultKind.MEASUREMENT, f'non-finite measurement at sample {sample}: F = '
                      f'{force_n} N, P1 = {p1_pa} Pa, P2 = {p2_pa} Pa', now_s)
        elif abs(force_n) > lim.force_limit_n:
            self.trip(FaultKind.FORCE,
                      f'force {force_n:.1f} N beyond +/-{lim.force_limit_n:g} N at '
                      f'sample {sample}', now_s)
        elif not lim.p1_min_pa <= p1_pa <= lim.p1_max_pa:
            self.trip(FaultKind.P1,
                      f'P1 {p1_pa:.4g} Pa outside [{lim.p1_min_pa:g}, {lim.p1_max_pa:g}] '
                      f'Pa at sample {sample}', now_s)
        else:
            self.trip(FaultKind.P2,
                      f'P2 {p2_pa:.4g} Pa outside [{lim.p2_min_pa:g}, {lim.p2_max_pa:g}] '
                      f'Pa at sample {sample}', now_s)

    def command(self, voltage_v: float, now_s: float) -> float:
        """The voltage the valve may get for this command: the command, or 0 V after a fault."""
        self._last_command_s = now_s
        limit = self.limits.command_limit_v
        if not command_ok(voltage_v, limit):
            self.trip(FaultKind.COMMAND, f'valve command {voltage_v!r} V beyond +/-{limit:g} V at '
                      f'sample {self._sample}', now_s)
        if self.fault is not None:
            self.counts['commands_zeroed'] += 1
            return 0.0
        return voltage_v

    def watchdog(self, now_s: float) -> Fault | None:
        """Check both silences (when armed); return the latched fault, if any."""
        if self._armed and self.fault is None:
            lim, period = self.limits, self.period_s
            quiet_m = now_s - self._last_measurement_s
            quiet_c = now_s - self._last_command_s
            if quiet_m > lim.measurement_timeout_periods * period:
                self.counts['watchdog_trips'] += 1
                self.trip(FaultKind.MEASUREMENT_WATCHDOG,
                          f'no measurement for {quiet_m * 1e3:.1f} ms '
                          f'(limit {lim.measurement_timeout_periods} periods)', now_s)
            elif quiet_c > lim.command_timeout_periods * period:
                self.counts['watchdog_trips'] += 1
                self.trip(FaultKind.COMMAND_WATCHDOG,
                          f'no valve command for {quiet_c * 1e3:.1f} ms '
                          f'(limit {lim.command_timeout_periods} periods)', now_s)
        return self.fault

    def report(self) -> dict[str, object]:
        """Key/values for diagnostics."""
        f = self.fault
        return {**self.counts, 'fault': f.kind if f else '', 'fault_reason': f.reason if f else '',
                'fault_time_s': f'{f.time_s:.6f}' if f else ''}


class LoopLatency:
    """Measurement-to-command latency of a real-time loop, and its missed deadlines.

    :meth:`sent` when sample k goes out, :meth:`answered` when its command arrives. A sample
    whose command comes more than one period after it (or never) misses its deadline: the
    valve holds the previous command for a whole extra period. Latencies are kept over the
    last ``window`` answered samples; the miss count over every sample since :meth:`reset`.
    """

    RING = 1024  # samples remembered for matching late commands

    def __init__(self, period_s: float, window: int = 10_000, stall_periods: int = 20) -> None:
        self.period_s = period_s
        self.stall_s = stall_periods * period_s  # a latency the default watchdog would trip on
        self._values = np.zeros(window)
        self._sent_t = [0.0] * self.RING
        self.reset()  # sets the sent-sample ring and the counts

    def reset(self) -> None:
        """Forget every value (a new episode)."""
        self._n = self.total = self.on_time = self.stalls = 0
        self._sent_k = [-1] * self.RING

    def sent(self, sample: int, now_s: float) -> None:
        """Sample ``sample`` went out at ``now_s`` [s]."""
        i = sample % self.RING
        self._sent_k[i], self._sent_t[i] = sample, now_s
        self.total += 1

    def answered(self, sample: int, now_s: float) -> float | None:
        """The command for ``sample`` arrived; its latency [s], or None if unknown or repeated."""
        i = sample % self.RING
        if self._sent_k[i] != sample:
            return None
        self._sent_k[i] = -1
        latency = now_s - self._sent_t[i]
        self._values[self._n % len(self._values)] = latency
        self._n += 1
        self.on_time += latency <= self.period_s
        self.stalls += latency > self.stall_s
        return latency

    @property
    def misses(self) -> int:
        """Samples without a command within one period (the newest one not counted yet)."""
        return max(0, self.total - 1 - self.on_time)

    def summary(self) -> dict[str, float]:
        """p50/p99/max latency [ms] over the window, misses per 10 000 periods, and how many
        latencies passed 20 periods (where the default watchdog trips)."""
        v = self._values[:min(self._n, len(self._values))]
        if len(v) == 0:
            return {'latency_p50_ms': math.nan, 'latency_p99_ms': math.nan,
                    'latency_max_ms': math.nan, 'misses_per_10k': math.nan,
                    'periods': self.total, 'latency_over_20_periods': 0}
        p50, p99 = np.percentile(v, [50, 99]) * 1e3
        return {'latency_p50_ms': float(p50), 'latency_p99_ms': float(p99),
                'latency_max_ms': float(v.max() * 1e3),
                'misses_per_10k': 1e4 * self.misses / max(self.total - 1, 1),
                'periods': self.total, 'latency_over_20_periods': self.stalls}


# The stages of one period of a fused loop, in order (see :class:`StageTimes`).
SIM_STAGES = ('wake-up', 'plant', 'observer', 'controller', 'valve', 'publish')
BRIDGE_STAGES = ('link', 'bridge', 'observer', 'controller', 'valve', 'publish')


class StageTimes:
    """How long each stage of a fused loop's periods took, and which made a late one late.

    :meth:`period` takes the times [s] at which the period started (its deadline, or the
    device's reading arriving) and each stage ended; a period whose command reached the valve
    more than one period after its start is late, and the stage that took longest in it is
    named for it. Pure Python, no rclpy.
    """

    def __init__(self, stages: tuple[str, ...], period_s: float) -> None:
        self.stages = stages
        self.period_s = period_s
        self.reset()

    def reset(self) -> None:
        """Forget every period (a new episode)."""
        self.max_s = dict.fromkeys(self.stages, 0.0)
        self.late_by_stage = dict.fromkeys(self.stages, 0)
        self.last_late: tuple[str, float] | None = None  # (stage, its duration [s])

    def period(self, marks: list[float], valve_stage: int) -> None:
        """One period: ``marks`` = [start, end of each stage...]; ``valve_stage`` is the index
        of the stage after which the valve has the command."""
        spans = [b - a for a, b in zip(marks, marks[1:], strict=False)]
        for name, d in zip(self.stages, spans, strict=False):
            if d > self.max_s[name]:
                self.max_s[name] = d
        if marks[valve_stage + 1] - marks[0] > self.period_s:
            i = max(range(valve_stage + 1), key=spans.__getitem__)
            self.late_by_stage[self.stages[i]] += 1
            self.last_late = (self.stages[i], spans[i])

    def late_note(self) -> str:
        """The last late period's stage, in words ('' if none was late)."""
        if self.last_late is None:
            return ''
        stage, d = self.last_late
        return f'the late stage: {stage} ({d * 1e3:.1f} ms in one period of ' \
            f'{self.period_s * 1e3:g} ms)'

    def summary(self) -> dict[str, str]:
        """Key/values for diagnostics: each stage's longest [ms] and late periods it caused."""
        out = {f'stage_{n}_max_ms': f'{v * 1e3:.3f}' for n, v in self.max_s.items()}
        out.update({f'late_by_{n}': str(v) for n, v in self.late_by_stage.items()})
        out['late_periods'] = str(sum(self.late_by_stage.values()))
        return out
