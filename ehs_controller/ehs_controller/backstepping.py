"""Backstepping force control law (eq 12) with its whole derivative chain.

No rclpy: the controller node and the per-sample twin call
:meth:`BacksteppingController.compute` once per sample, which runs :func:`control_output`, the
compiled law that the batched twin (:mod:`ehs_episodes.twin_batch`) runs too.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from ehs_common.model import (
    M_PSI1,
    M_PSI2,
    ReducedModel,
    phi1_of,
    phi2_of,
    voltage_from_u_of,
)
from ehs_common.parameters import ParameterError, positive, validated


@njit(cache=True, inline='always')
def law_u(m: np.ndarray, k1: float, k2: float, k3: float, x1: float, x2: float, x3: float,
          r: float, rd: float, rdd: float, rddd: float, d: float) -> float:
    """Model input u [V] of eq 12 for the model vector ``m``, the gains [1/s], the states
    (x1 [N], x2 [N/s], x3 [N]), the reference with its first three derivatives and the
    estimated lumped error of x3' ``d`` [N/s] (an extended-state observer's; 0: eq 12 as
    printed), cancelled where it enters."""
    psi1, psi2 = m[M_PSI1], m[M_PSI2]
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
    # (x - 0.0 is x to the last bit: eq 12 unchanged for the modes without d)
    return float((phi1_of(m, x1) * x2 + x3d_dot - k3 * e3 - d) / phi2_of(m, x1))


@njit(cache=True, inline='always')
def control_output(m: np.ndarray, k1: float, k2: float, k3: float, limit_v: float, x1: float,
                   x2: float, x3: float, ref: Any, d: float) -> tuple[float, float, bool]:
    """(valve voltage after limiting [V], u [V], saturated) of eq 12 for the reference
    ``ref`` (force, rate, acceleration, jerk: a :class:`Reference` or a row of four) with the
    lumped error ``d`` [N/s] cancelled (0: none); 0 V if u is not finite."""
    u = law_u(m, k1, k2, k3, x1, x2, x3, ref[0], ref[1], ref[2], ref[3], d)
    if not math.isfinite(u):
        return 0.0, 0.0, True
    v = voltage_from_u_of(m, u, x2)
    if v > limit_v:
        return limit_v, u, True
    if v < -limit_v:
        return -limit_v, u, True
    return v, u, False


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

    def law(self, x1: float, x2: float, x3: float, ref: Reference,
            disturbance_n_per_s: float = 0.0) -> float:
        """Model input u [V] of eq 12 for the states, the reference and the lumped error
        estimate to cancel [N/s]."""
        g = self.gains
        return float(law_u(self.model.vector, g.k1, g.k2, g.k3, x1, x2, x3, *ref,
                           disturbance_n_per_s))

    def compute(self, x1: float, x2: float, x3: float, ref: Reference,
                disturbance_n_per_s: float = 0.0) -> ControlOutput:
        """Valve voltage for one sample, the lumped error estimate [N/s] cancelled; 0 V if
        anything is not finite."""
        g = self.gains
        v, u, saturated = control_output(self.model.vector, g.k1, g.k2, g.k3,
                                         self.voltage_limit_v, x1, x2, x3, tuple(ref),
                                         disturbance_n_per_s)
        return ControlOutput(v, u, saturated)
