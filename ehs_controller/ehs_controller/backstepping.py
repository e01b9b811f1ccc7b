"""Backstepping force control law (eq 12) with its whole derivative chain.

Plain Python, no rclpy: the controller node and the in-process twin both call
:meth:`BacksteppingController.compute` once per sample.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from ehs_common.model import ReducedModel
from ehs_common.parameters import ParameterError, positive, validated


@dataclass(frozen=True)
class Gains:
    """Backstepping gains; the Lyapunov argument needs all three > 0 (PAPER-NOTES 9)."""

    k1: float = positive(2000.0, 'gain on e1 = x1 - r [1/s]', 1e9, read_only=False)
    k2: float = positive(500.0, 'gain on e2 = x2 - x2d [1/s]', 1e9, read_only=False)
    k3: float = positive(100.0, 'gain on e3 = x3 - x3d [1/s]', 1e9, read_only=False)

    @classmethod
    def parse(cls, text: str) -> Gains:
        """Gains from ``"K1,K2,K3"``; raises :class:`ParameterError` with the reason."""
        parts = text.split(',')
        if len(parts) != 3:
            raise ParameterError(f'gains must be K1,K2,K3, got {text!r}')
        try:
            k1, k2, k3 = (float(v) for v in parts)
        except ValueError:
            raise ParameterError(f'gains must be numbers, got {text!r}') from None
        return validated(cls(k1, k2, k3))


class Reference(NamedTuple):
    """Set-point and its first three time derivatives."""

    force_n: float
    force_rate_n_per_s: float = 0.0
    force_accel_n_per_s2: float = 0.0
    force_jerk_n_per_s3: float = 0.0


class ControlOutput(NamedTuple):
    """One sample of the law's output."""

    voltage_v: float     # valve voltage after limiting [V]
    u_v: float           # model input u the law asked for [V]
    saturated: bool      # the asked-for voltage exceeded the limit


class BacksteppingController:
    """Eq 12: u = (phi1*x2 + x3d' - k3*e3) / phi2, converted to valve voltage (eqs 4-5)."""

    def __init__(self, model: ReducedModel, gains: Gains, voltage_limit_v: float = 10.0) -> None:
        self.model = model
        self.gains = validated(gains)
        if not (math.isfinite(voltage_limit_v) and voltage_limit_v > 0):
            raise ParameterError(f'voltage_limit_v must be > 0, got {voltage_limit_v}')
        self.voltage_limit_v = voltage_limit_v

    def set_gains(self, gains: Gains) -> None:
        """Swap all three gains at once (refused as a whole if any is invalid)."""
        self.gains = validated(gains)

    def law(self, x1: float, x2: float, x3: float, ref: Reference) -> float:
        """Model input u [V] of eq 12 for the states and the reference."""
        m = self.model
        k1, k2, k3 = self.gains.k1, self.gains.k2, self.gains.k3
        psi1, psi2 = m.psi1_per_s, m.psi2_per_s2
        r, rd, rdd, rddd = ref
        # Step 1: e1 and the virtual control x2d = r' - k1*e1.
        e1 = x1 - r
        e1d = x2 - rd
        x2d = rd - k1 * e1
        # Model derivatives of x1 and x2 (eq 11).
        x2dot = -psi2 * x1 - psi1 * x2 + psi2 * x3
        x2d_dot = rdd - k1 * e1d
        x2d_ddot = rddd - k1 * (x2dot - rdd)
        # Step 2: e2 and x3d = (psi2*x1 + psi1*x2 + x2d' - k2*e2)/psi2.
        e2 = x2 - x2d
        e2d = x2dot - x2d_dot
        x3d = (psi2 * x1 + psi1 * x2 + x2d_dot - k2 * e2) / psi2
        x3d_dot = (psi2 * x2 + psi1 * x2dot + x2d_ddot - k2 * e2d) / psi2
        # Step 3: e3 and the real control (eq 12).
        e3 = x3 - x3d
        return (m.phi1(x1) * x2 + x3d_dot - k3 * e3) / m.phi2(x1)

    def compute(self, x1: float, x2: float, x3: float, ref: Reference) -> ControlOutput:
        """Valve voltage for one sample; 0 V if anything is not finite."""
        u = self.law(x1, x2, x3, ref)
        if not math.isfinite(u):
            return ControlOutput(0.0, 0.0, True)
        v = self.model.voltage_from_u(u, x2)
        lim = self.voltage_limit_v
        if v > lim:
            return ControlOutput(lim, u, True)
        if v < -lim:
            return ControlOutput(-lim, u, True)
        return ControlOutput(v, u, False)
