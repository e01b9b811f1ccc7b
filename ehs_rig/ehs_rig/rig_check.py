"""``rig check``: a look at a rig before any loop closes on it. No rclpy.

Three steps over a :class:`~ehs_rig.rig_driver.RigDriver` (the bridge's own driver, so the
link is the one the episodes will use), each sample answered with a command as the bridge does:

1. **Idle**: 0 V; each channel's offset and noise against the rig file's expectations
   (``force_noise_std_n``, ``pressure_noise_std_pa``) and its safety limits; the device's
   period against ``period_s`` (the lower envelope of arrival time against the device's sample
   counter, so the link's jitter does not count) and the round trip of a command.
2. **Polarity**: a short pulse of ``+pulse_v`` then one of ``-pulse_v`` (each held for a count
   of device samples at that voltage, so a stall of this process only lengthens the check),
   stopped early once the force moved ``max_force_step_n``; each pulse's move is the mean of
   its last 20 samples less that of the 20 before it. A positive command must raise the
   force and the head-end pressure P1 and lower the rod-end pressure P2 (the sign convention of
   eqs 1-5 and docs/protocol.md). Each channel's move is judged against its own noise.
3. 0 V again, whatever happened.

Every way it can fail is a :class:`Finding` kind; :class:`RigCheckError` carries the first.
"""
from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ehs_common.parameters import positive
from ehs_rig.rig_driver import RigDriver, RigSample
from ehs_rig.safety import SafetyLimits, within_limits

CHANNELS = ('force_n', 'p1_pa', 'p2_pa')
# The way each channel must move under a positive valve command (eqs 1-5: Q1 = Kv u fills
# the head end, Q2 = -Kv u drains the rod end, the force x1 = P1 A1 - P2 A2 rises).
EXPECTED_SIGN = {'force_n': 1, 'p1_pa': 1, 'p2_pa': -1}


class Finding(enum.Enum):
    """Why a rig check refused the rig."""

    NO_DEVICE = 'no_device'              # no authentic measurement arrived
    OUT_OF_LIMITS = 'out_of_limits'      # a reading outside the safety limits
    NOISY = 'noisy'                      # a channel's noise far above the file's expectation
    PERIOD_MISMATCH = 'period_mismatch'  # the device samples at another period than period_s
    NO_RESPONSE = 'no_response'          # the force did not move under the pulses
    VALVE_REVERSED = 'valve_reversed'    # force and both pressures moved the wrong way
    FORCE_REVERSED = 'force_reversed'    # the load cell's sign is the other way
    PRESSURES_SWAPPED = 'pressures_swapped'  # P1 and P2 moved each other's way


class RigCheckError(RuntimeError):
    """The rig failed a check; ``finding`` says which, the text says what to do."""

    def __init__(self, finding: Finding, message: str,
                 report: CheckReport | None = None) -> None:
        super().__init__(message)
        self.finding = finding
        self.report = report


@dataclass(frozen=True)
class CheckSettings:
    """How hard the check pushes the rig (tight by default: 20 % of a 10 V valve)."""

    idle_s: float = positive(0.5, 'idle look at 0 V [s]', 60.0)
    pulse_v: float = positive(2.0, 'polarity pulse, each sign [V] (keep it small)', 100.0)
    pulse_s: float = positive(0.2, 'each pulse held at pulse_v for this long of device '
                              'samples [s]', 10.0)
    rest_s: float = positive(0.1, '0 V between and after the pulses [s]', 10.0)
    max_force_step_n: float = positive(300.0, 'a pulse ends early once the force moved '
                                       'this far from where it began [N]', 1e6)
    noise_factor: float = positive(3.0, 'a channel whose noise is this many times the '
                                   "file's expectation is refused", 1e3)
    significance: float = positive(4.0, 'a move smaller than this many standard errors is '
                                   'no move', 100.0)
    period_tolerance: float = positive(0.01, "the device's period may differ from period_s "
                                       'by this fraction', 1.0)
    timeout_s: float = positive(1.0, 'no measurement for this long: the device is silent '
                                '[s]', 60.0)


@dataclass
class ChannelStats:
    """One channel at idle (SI units)."""

    mean: float
    std: float
    expected_std: float


@dataclass
class CheckReport:
    """What the check saw."""

    idle: dict[str, ChannelStats] = field(default_factory=dict)
    period_s: float = math.nan            # the device's, from its sample counter
    period_error_ppm: float = math.nan    # against the file's period_s
    round_trip_s: float = math.nan        # command sent -> a measurement reporting it
    moves: dict[str, tuple[float, float]] = field(default_factory=dict)  # (move, std error)
    verdicts: dict[str, str] = field(default_factory=dict)  # ok | reversed | still
    samples: int = 0
    device_watchdog_samples: int = 0

    def lines(self) -> list[str]:
        """The report as text (SI units)."""
        out = ['idle at 0 V:']
        for name, s in self.idle.items():
            out.append(f'  {name:8s} offset {s.mean:12.6g}   noise {s.std:10.4g} '
                       f'(file expects {s.expected_std:g})')
        if not math.isnan(self.period_s):
            out.append(f'device period {self.period_s * 1e3:.6f} ms '
                       f'({self.period_error_ppm:+.0f} ppm against period_s)')
        if not math.isnan(self.round_trip_s):
            out.append(f'command round trip {self.round_trip_s * 1e3:.2f} ms (sent, then '
                       'reported by the device)')
        if self.moves:
            out.append('polarity (the move under a positive command: the mean of the + '
                       "pulse's and the - pulse's negated):")
            for name, (move, se) in self.moves.items():
                out.append(f'  {name:8s} moved {move:+12.6g} (+/- {se:.3g}), expected '
                           f'{"up" if EXPECTED_SIGN[name] > 0 else "down"}: '
                           f'{self.verdicts[name]}')
        out.append(f'{self.samples} samples, {self.device_watchdog_samples} with the '
                   "device's watchdog holding 0 V")
        return out


class _Link:
    """Answers every measurement with the command of the moment, as the bridge does."""

    def __init__(self, driver: RigDriver, timeout_s: float, limits: SafetyLimits,
                 clock: Callable[[], float]) -> None:
        self.driver = driver
        self.timeout_s = timeout_s
        self.bounds = limits.bounds
        self.clock = clock
        self.voltage_v = 0.0
        self.report = CheckReport()
        self.arrivals: list[tuple[int, float]] = []  # (device sample, arrival [s])
        self.recent: list[RigSample] = []  # the last samples received (at most 20)

    def next(self) -> RigSample:
        """The next fresh measurement (answered); raises when the device falls silent or a
        reading leaves the safety limits (the valve then gets 0 V)."""
        deadline = self.clock() + self.timeout_s
        while True:
            s = self.driver.receive(min(0.1, self.timeout_s))
            now = self.clock()
            if s is not None and s.fresh:
                break
            if now > deadline:
                raise RigCheckError(Finding.NO_DEVICE, f'no measurement from the device for '
                                    f'{self.timeout_s:g} s: is it on, and are bind_host/'
                                    'device_host, the ports and the key those of the box?',
                                    self.report)
        self.arrivals.append((s.device_sample, now))
        self.report.samples += 1
        self.report.device_watchdog_samples += s.device_watchdog
        if not within_limits(self.bounds, s.force_n, s.p1_pa, s.p2_pa):
            self.driver.command(0.0, s.device_sample, safe_hold=True)
            raise RigCheckError(Finding.OUT_OF_LIMITS, f'a reading is outside the safety '
                                f'limits (force {s.force_n:g} N, P1 {s.p1_pa:g} Pa, P2 '
                                f'{s.p2_pa:g} Pa): check the sensors and the safety.* values '
                                'of the rig file', self.report)
        self.driver.command(self.voltage_v, s.device_sample)
        self.recent = [*self.recent[-19:], s]
        return s


def _values(samples: list[RigSample]) -> np.ndarray:
    return np.array([[s.force_n, s.p1_pa, s.p2_pa] for s in samples])


def device_period_s(arrivals: list[tuple[int, float]], nominal_s: float) -> float:
    """The device's sample period [s]: a line through the lower envelope of arrival time
    against the device's sample counter (the quickest arrival of each stretch of 50 samples),
    so that the link's and this process's delays do not count. Where the envelope jumps by
    more than two periods the device's clock and its counter parted (a simulated box that
    stalled and resynchronised drops the ticks it missed): the line gets a new intercept
    there and keeps its slope, so a stall is not read as a slow clock."""
    k = np.array([a[0] for a in arrivals], dtype=float)
    t = np.array([a[1] for a in arrivals])
    if len(k) < 100:
        return math.nan
    late = t - (k - k[0]) * nominal_s  # lateness against the nominal period
    edges = np.arange(k[0], k[-1] + 50, 50)
    ks, ls = [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        inside = (k >= lo) & (k < hi)
        if inside.any():
            i = np.flatnonzero(inside)[np.argmin(late[inside])]
            ks.append(k[i] - k[0])
            ls.append(late[i])
    kb, lb = np.array(ks), np.array(ls)
    segment = np.concatenate([[0], np.cumsum(np.abs(np.diff(lb)) > 2 * nominal_s)])
    num = den = 0.0
    for s in np.unique(segment):
        kk, ll = kb[segment == s], lb[segment == s]
        num += float(np.sum((kk - kk.mean()) * (ll - ll.mean())))
        den += float(np.sum((kk - kk.mean()) ** 2))
    if den == 0.0:
        return math.nan
    return nominal_s + num / den


def run_check(driver: RigDriver, limits: SafetyLimits, period_s: float,
              expected_std: dict[str, float], settings: CheckSettings = CheckSettings(),
              clock: Callable[[], float] = time.monotonic,
              progress: Callable[[str], None] = lambda _m: None) -> CheckReport:
    """Run the three steps; the report, or :class:`RigCheckError` naming the first finding.
    ``expected_std`` maps each of :data:`CHANNELS` to its 1-sigma noise [N, Pa]."""
    link = _Link(driver, settings.timeout_s, limits, clock)
    report = link.report
    try:
        progress(f'idle at 0 V for {settings.idle_s:g} s')
        idle = [link.next() for _ in range(max(100, round(settings.idle_s / period_s)))]
        values = _values(idle)
        for j, name in enumerate(CHANNELS):
            report.idle[name] = ChannelStats(float(values[:, j].mean()),
                                             float(values[:, j].std(ddof=1)),
                                             expected_std[name])
        report.period_s = device_period_s(link.arrivals, period_s)
        report.period_error_ppm = (report.period_s / period_s - 1.0) * 1e6
        for name, s in report.idle.items():
            if s.std > settings.noise_factor * max(s.expected_std, 1e-12):
                raise RigCheckError(Finding.NOISY, f'{name} noise {s.std:.4g} is more than '
                                    f'{settings.noise_factor:g}x the rig file\'s '
                                    f'{s.expected_std:g}: check the sensor and its wiring, '
                                    'or set the file\'s noise to what the sensor gives',
                                    report)
        if abs(report.period_error_ppm) > settings.period_tolerance * 1e6:
            raise RigCheckError(Finding.PERIOD_MISMATCH, f"the device samples every "
                                f"{report.period_s * 1e3:.4g} ms, the rig file's period_s is "
                                f'{period_s * 1e3:g} ms: make them equal', report)
        progress(f'polarity: +/-{settings.pulse_v:g} V pulses of {settings.pulse_s:g} s, '
                 f'stopped at {settings.max_force_step_n:g} N')
        moves, errors = [], []
        for sign in (1.0, -1.0):
            before = _values(link.recent)
            after = _values(_pulse(link, sign * settings.pulse_v, settings, period_s,
                                   link.recent)[-20:])
            moves.append(sign * (after.mean(axis=0) - before.mean(axis=0)))
            errors.append(np.hypot(before.std(axis=0, ddof=1) / math.sqrt(len(before)),
                                   after.std(axis=0, ddof=1) / math.sqrt(len(after))))
        # The mean of what each pulse did, signed as for a positive one: a drift of the rig
        # at rest cancels.
        move = (moves[0] + moves[1]) / 2.0
        se = np.hypot(errors[0], errors[1]) / 2.0
        for j, name in enumerate(CHANNELS):
            seen = abs(move[j]) > settings.significance * max(se[j], 1e-12)
            report.moves[name] = (float(move[j]), float(se[j]))
            report.verdicts[name] = ('still' if not seen else
                                     'ok' if np.sign(move[j]) == EXPECTED_SIGN[name]
                                     else 'reversed')
    finally:
        link.voltage_v = 0.0
        for _ in range(max(1, round(settings.rest_s / period_s))):
            try:
                link.next()
            except RigCheckError:
                break
    _judge(report)
    return report


def _pulse(link: _Link, voltage_v: float, settings: CheckSettings, period_s: float,
           before: list[RigSample]) -> list[RigSample]:
    """Hold ``voltage_v`` for ``pulse_s`` of samples the device reports at it (then 0 V for
    ``rest_s``); the samples at it (``before``'s, when the device never held it: no move).
    Ends early when the force moved ``max_force_step_n`` from ``before``."""
    f0 = float(np.mean([s.force_n for s in before]))
    link.voltage_v = voltage_v
    start = link.report.samples
    held: list[RigSample] = []
    t_sent = link.clock()
    want = max(20, round(settings.pulse_s / period_s))
    while len(held) < want:
        s = link.next()
        if s.valve_v == voltage_v and not s.device_watchdog:
            if not held and math.isnan(link.report.round_trip_s):
                link.report.round_trip_s = link.clock() - t_sent
            held.append(s)
            if abs(s.force_n - f0) > settings.max_force_step_n and len(held) >= 20:
                break
        if link.report.samples - start > 50 * want:
            break  # the device never holds it (its watchdog, a clamp): judged as no move
    link.voltage_v = 0.0
    for _ in range(max(1, round(settings.rest_s / period_s))):
        link.next()
    return held if len(held) >= 20 else before


def _judge(report: CheckReport) -> None:
    v = report.verdicts
    if not v:
        return
    if v['force_n'] == 'still':
        raise RigCheckError(Finding.NO_RESPONSE, 'the force did not move under the valve '
                            'pulses: is the supply pressure on, the valve powered and '
                            'enabled, the command reaching it (raise --pulse-v)?', report)
    if v['force_n'] == 'reversed' and 'ok' not in (v['p1_pa'], v['p2_pa']):
        raise RigCheckError(Finding.VALVE_REVERSED, 'a positive command lowered the force '
                            'and moved the pressures the wrong way: the valve (or its '
                            "command's sign) is reversed; swap it at the amplifier or in "
                            'the I/O box, not in the gains', report)
    if v['force_n'] == 'reversed':
        raise RigCheckError(Finding.FORCE_REVERSED, 'a positive command moved the pressures '
                            'the right way but lowered the force: the load cell reads with '
                            'the other sign; fix its sign in the I/O box', report)
    if v['p1_pa'] == 'reversed' and v['p2_pa'] == 'reversed':
        raise RigCheckError(Finding.PRESSURES_SWAPPED, 'the force rose but P1 fell and P2 '
                            'rose: the two pressure channels are swapped', report)
