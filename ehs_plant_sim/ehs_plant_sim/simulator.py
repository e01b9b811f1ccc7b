"""The simulated rig as a plain object: reset, measure, advance one control period.

The plant node and the in-process twin both drive this class, sample by sample, so a seed
gives the same trajectory in either.
"""
from __future__ import annotations

import collections
import math
from typing import NamedTuple

import numpy as np
from numba import njit

from ehs_common.parameters import PlantParameters, SimulationSettings, validated
from ehs_plant_sim.dynamics import (
    effect_flags,
    pack_coefficients,
    rest_state,
    rk4_advance,
    sensor_outputs,
    true_forces,
)
from ehs_plant_sim.rig_effects import PAPER, RigEffects


@njit(cache=True, inline='always')
def saturate_command(voltage_v: float, limit_v: float) -> float:
    """The command the valve can follow: limited to +/- ``limit_v`` [V], 0 V if not finite."""
    if not math.isfinite(voltage_v):
        return 0.0
    return min(max(voltage_v, -limit_v), limit_v)


@njit(cache=True, inline='always')
def adc_reading(value: float, lsb: float, low: float, high: float) -> float:
    """A converter's reading of ``value``: whole steps of ``lsb`` (half to even), held in
    [``low``, ``high``] (its range)."""
    return float(min(max(np.rint(value / lsb) * lsb, low), high))


def stroke_fault(time_s: float, xp_m: float, stroke_m: float) -> PlantFault:
    """The fault of a piston that left its stroke (or a state that diverged) at ``time_s``."""
    return PlantFault(f'piston left its stroke or state diverged at t = {time_s:.4f} s '
                      f'(xp = {xp_m:.4g} m, stroke +/-{stroke_m:g} m)')


class Sample(NamedTuple):
    """What the rig's sensors report at one sample."""

    force_n: float
    p1_pa: float
    p2_pa: float


class Truth(NamedTuple):
    """Noise-free plant states at one sample."""

    xp_m: float
    vp_m_per_s: float
    p1_pa: float
    p2_pa: float
    x1_force_n: float
    x2_force_rate_n_per_s: float
    x3_net_force_n: float
    valve_voltage_v: float


class PlantFault(RuntimeError):
    """The simulated rig left its valid envelope (stroke, finite pressures)."""


class SensorNoise:
    """Seeded Gaussian noise on force and both pressures, drawn in blocks for speed.

    Drawing a block of rows gives the same numbers as drawing them one row at a time, and both
    the node and the twin use this class, so the sequence depends on the seed alone. White per
    sample by default; with ``pole`` = exp(-2 pi f_n T) > 0 it is band-limited, a first-order
    (AR(1)) process n_k = pole n_{k-1} + sqrt(1 - pole^2) w_k of the same RMS, started in its
    stationary distribution.
    """

    BLOCK = 1024

    def __init__(self, seed: int, force_std_n: float, pressure_std_pa: float,
                 enabled: bool, pole: float = 0.0) -> None:
        self._rng = np.random.Generator(np.random.PCG64(seed))
        self._scale = np.array([force_std_n, pressure_std_pa, pressure_std_pa])
        self._enabled = enabled
        self._block = np.zeros((0, 3))
        self._next = 0
        self._pole = pole
        self._gain = math.sqrt(1.0 - pole * pole)
        self._state: list[float] | None = None

    def rows(self, n: int) -> np.ndarray:
        """The next ``n`` draws as an (n, 3) array (what ``n`` calls of :meth:`draw` give)."""
        if not self._enabled:
            return np.zeros((n, 3))
        if self._pole != 0.0:
            return np.array([self.draw() for _ in range(n)]).reshape(n, 3)
        out = np.empty((n, 3))
        done = 0
        while done < n:  # white noise: whole runs of the blocks, as draw() takes them
            if self._next >= len(self._block):
                self._block = self._rng.standard_normal((self.BLOCK, 3)) * self._scale
                self._next = 0
            take = min(n - done, len(self._block) - self._next)
            out[done:done + take] = self._block[self._next:self._next + take]
            self._next += take
            done += take
        return out

    def _white(self) -> tuple[float, float, float]:
        if self._next >= len(self._block):
            self._block = self._rng.standard_normal((self.BLOCK, 3)) * self._scale
            self._next = 0
        row = self._block[self._next]
        self._next += 1
        return (float(row[0]), float(row[1]), float(row[2]))

    def draw(self) -> tuple[float, float, float]:
        """Noise to add to (force [N], p1 [Pa], p2 [Pa])."""
        if not self._enabled:
            return (0.0, 0.0, 0.0)
        w = self._white()
        if self._pole == 0.0:
            return w
        if self._state is None:
            self._state = list(w)
        else:
            a, g, s = self._pole, self._gain, self._state
            self._state = [a * s[0] + g * w[0], a * s[1] + g * w[1], a * s[2] + g * w[2]]
        return (self._state[0], self._state[1], self._state[2])


class SensorChain:
    """What the rig's electronics do to a reading after the noise: ADC steps and range, and a
    delay of whole samples (:class:`~.rig_effects.RigEffects`)."""

    def __init__(self, e: RigEffects) -> None:
        self._adc = e.adc
        self._lsb = (e.adc_force_lsb_n, e.adc_pressure_lsb_pa)
        self._range_n = e.force_range_n
        self._range_pa = e.pressure_range_pa
        self._delay = e.sensor_delay_samples  # (a queue: the batched twin keeps its readings)
        self._queue: collections.deque[Sample] = collections.deque()

    def reset(self) -> None:
        """Forget the delayed samples."""
        self._queue.clear()

    def __call__(self, s: Sample) -> Sample:
        if self._adc:
            f_lsb, p_lsb = self._lsb
            s = Sample(float(adc_reading(s.force_n, f_lsb, -self._range_n, self._range_n)),
                       float(adc_reading(s.p1_pa, p_lsb, 0.0, self._range_pa)),
                       float(adc_reading(s.p2_pa, p_lsb, 0.0, self._range_pa)))
        if not self._delay:
            return s
        self._queue.append(s)
        while len(self._queue) > self._delay + 1:
            self._queue.popleft()
        return self._queue[0]  # the oldest: the first samples repeat the first reading


class PlantSimulator:
    """Fixed-step simulation of the four-state plant at the control period."""

    def __init__(self, params: PlantParameters, settings: SimulationSettings,
                 effects: RigEffects = PAPER) -> None:
        self.params = validated(params)
        self.settings = validated(settings)
        self.effects = validated(effects)
        self._coeffs = pack_coefficients(params, settings, effects)
        self._fx = effect_flags(effects)
        self._noise_pole = (math.exp(-2.0 * math.pi * effects.noise_bandwidth_hz
                                     * settings.period_s) if effects.band_limited_noise else 0.0)
        self._chain = SensorChain(effects)
        self._plain_sensors = not (effects.adc or effects.sensor_delay_samples)
        self._steps = settings.substeps()
        self._dt = settings.period_s / self._steps
        self._limit = settings.voltage_limit_v
        self._lag, self._orifice = settings.valve_lag, settings.orifice_valve
        self._stroke = params.stroke_m
        self.x = rest_state(params, settings, 0.0)
        self._reading = np.zeros(3)
        self.sample = 0
        self._noise = SensorNoise(settings.seed, 0.0, 0.0, False)
        self.reset(0.0)
        # Load the compiled integrator now, not at the first sample: a realtime loop would
        # stall for its first period by the ~0.3 s this takes.
        rk4_advance(self.x.copy(), 0.0, self._coeffs, self._lag, self._orifice, self._dt, 1,
                    self._stroke, self._fx)
        sensor_outputs(self.x, self._coeffs, self._fx, self._reading)
        true_forces(self.x, self._coeffs)
        saturate_command(0.0, self._limit)
        adc_reading(0.0, 1.0, -1.0, 1.0)

    @property
    def coefficients(self) -> np.ndarray:
        """The packed coefficient vector the compiled integrator takes."""
        return self._coeffs

    @property
    def effect_flags(self) -> int:
        """The integrator's bit mask of the rig effects switched on."""
        return self._fx

    @property
    def noise_pole(self) -> float:
        """The AR(1) pole of band-limited noise (0: white)."""
        return self._noise_pole

    @property
    def plain_sensors(self) -> bool:
        """Whether a reading is the noise-free output plus noise alone (no ADC, no delay)."""
        return self._plain_sensors

    def noise_rows(self, n: int) -> np.ndarray:
        """The noise the next ``n`` readings add, as an (n, 3) array, taken from the sequence
        (a device whose readings are made in compiled code draws them in blocks)."""
        return self._noise.rows(n)

    @property
    def time_s(self) -> float:
        """Simulated time of the current sample since the last reset [s]."""
        return self.sample * self.settings.period_s

    def reset(self, initial_force_n: float = 0.0, seed: int | None = None) -> None:
        """Put the rig at rest holding ``initial_force_n`` and restart sample count and noise."""
        if not math.isfinite(initial_force_n) or abs(initial_force_n) >= self.params.max_force_n:
            raise PlantFault(f'initial force {initial_force_n} N is outside the stroke '
                             f'(|F| < {self.params.max_force_n:g} N)')
        s = self.settings
        self.x = rest_state(self.params, s, initial_force_n)
        self.sample = 0
        self.applied_v = 0.0  # the valve's drive over the period that ended now [V]
        self._noise = SensorNoise(s.seed if seed is None else seed, s.force_noise_std_n,
                                  s.pressure_noise_std_pa, s.noise, self._noise_pole)
        self._chain.reset()

    def measure(self) -> Sample:
        """Sensor readings at the current sample (noise drawn once per call)."""
        nf, n1, n2 = self._noise.draw()
        r = self._reading
        sensor_outputs(self.x, self._coeffs, self._fx, r)
        raw = Sample(float(r[0]) + nf, float(r[1]) + n1, float(r[2]) + n2)
        return raw if self._plain_sensors else self._chain(raw)

    def truth(self) -> Truth:
        """Noise-free states at the current sample."""
        xp, vp, p1, p2, veff = (float(v) for v in self.x[:5])
        return Truth(xp, vp, p1, p2, *self.true_states(), veff)

    def true_states(self) -> tuple[float, float, float]:
        """Noise-free (x1 [N], x2 [N/s], x3 [N]) at the current sample (cheaper than truth())."""
        x1, x2, x3 = true_forces(self.x, self._coeffs)
        return float(x1), float(x2), float(x3)

    def saturate(self, voltage_v: float) -> float:
        """The command the valve can follow: limited to +/- voltage_limit_v, 0 V if not finite."""
        return float(saturate_command(voltage_v, self._limit))

    def advance(self, voltage_v: float) -> None:
        """Hold ``voltage_v`` (zero-order hold) for one period and move to the next sample.

        Raises :class:`PlantFault` if the piston leaves its stroke or a state stops being finite.
        """
        self.applied_v = v = self.saturate(voltage_v)
        ok = rk4_advance(self.x, v, self._coeffs, self._lag, self._orifice, self._dt,
                         self._steps, self._stroke, self._fx)
        self.sample += 1
        if not ok:
            raise stroke_fault(self.time_s, float(self.x[0]), self.params.stroke_m)
