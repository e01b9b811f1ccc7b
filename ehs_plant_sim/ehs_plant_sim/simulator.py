"""The simulated rig as a plain object: reset, measure, advance one control period.

The plant node and the in-process twin both drive this class, sample by sample, so a seed
gives the same trajectory in either.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ehs_common.parameters import PlantParameters, SimulationSettings, validated
from ehs_plant_sim.dynamics import pack_coefficients, rest_state, rk4_advance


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
    the node and the twin use this class, so the sequence depends on the seed alone.
    """

    BLOCK = 1024

    def __init__(self, seed: int, force_std_n: float, pressure_std_pa: float,
                 enabled: bool) -> None:
        self._rng = np.random.Generator(np.random.PCG64(seed))
        self._scale = np.array([force_std_n, pressure_std_pa, pressure_std_pa])
        self._enabled = enabled
        self._block = np.zeros((0, 3))
        self._next = 0

    def draw(self) -> tuple[float, float, float]:
        """Noise to add to (force [N], p1 [Pa], p2 [Pa])."""
        if not self._enabled:
            return (0.0, 0.0, 0.0)
        if self._next >= len(self._block):
            self._block = self._rng.standard_normal((self.BLOCK, 3)) * self._scale
            self._next = 0
        row = self._block[self._next]
        self._next += 1
        return (float(row[0]), float(row[1]), float(row[2]))


class PlantSimulator:
    """Fixed-step simulation of the four-state plant at the control period."""

    def __init__(self, params: PlantParameters, settings: SimulationSettings) -> None:
        self.params = validated(params)
        self.settings = validated(settings)
        self._coeffs = pack_coefficients(params, settings)
        self._steps = settings.substeps()
        self._dt = settings.period_s / self._steps
        self._limit = settings.voltage_limit_v
        self._lag, self._orifice = settings.valve_lag, settings.orifice_valve
        self._stroke = params.stroke_m
        self.x = rest_state(params, settings, 0.0)
        self.sample = 0
        self._noise = SensorNoise(settings.seed, 0.0, 0.0, False)
        self.reset(0.0)
        # Load the compiled integrator now, not at the first sample: a realtime loop would
        # stall for its first period by the ~0.3 s this takes.
        rk4_advance(self.x.copy(), 0.0, self._coeffs, self._lag, self._orifice, self._dt, 1,
                    self._stroke)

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
        self._noise = SensorNoise(s.seed if seed is None else seed, s.force_noise_std_n,
                                  s.pressure_noise_std_pa, s.noise)

    def measure(self) -> Sample:
        """Sensor readings at the current sample (noise drawn once per call)."""
        nf, n1, n2 = self._noise.draw()
        x = self.x
        return Sample(self.params.spring_stiffness_n_per_m * x[0] + nf, x[2] + n1, x[3] + n2)

    def truth(self) -> Truth:
        """Noise-free states at the current sample."""
        xp, vp, p1, p2, veff = (float(v) for v in self.x)
        return Truth(xp, vp, p1, p2, *self.true_states(), veff)

    def true_states(self) -> tuple[float, float, float]:
        """Noise-free (x1 [N], x2 [N/s], x3 [N]) at the current sample (cheaper than truth())."""
        x, p = self.x, self.params
        ks = p.spring_stiffness_n_per_m
        return (ks * float(x[0]), ks * float(x[1]),
                float(x[2]) * p.area_head_m2 - float(x[3]) * p.area_rod_m2)

    def saturate(self, voltage_v: float) -> float:
        """The command the valve can follow: limited to +/- voltage_limit_v, 0 V if not finite."""
        if not math.isfinite(voltage_v):
            return 0.0
        return min(max(voltage_v, -self._limit), self._limit)

    def advance(self, voltage_v: float) -> None:
        """Hold ``voltage_v`` (zero-order hold) for one period and move to the next sample.

        Raises :class:`PlantFault` if the piston leaves its stroke or a state stops being finite.
        """
        ok = rk4_advance(self.x, self.saturate(voltage_v), self._coeffs, self._lag,
                         self._orifice, self._dt, self._steps, self._stroke)
        self.sample += 1
        if not ok:
            raise PlantFault(f'piston left its stroke or state diverged at t = {self.time_s:.4f} s '
                             f'(xp = {self.x[0]:.4g} m, stroke +/-{self.params.stroke_m:g} m)')
