"""The reduced strict-feedback model of eq 11, as corrected in PAPER-NOTES (items 3-5).

States: x1 = F [N], x2 = dF/dt [N/s], x3 = P1*A1 - P2*A2 [N]; input u [V].

    x1' = x2
    x2' = -psi2*x1 - psi1*x2 + psi2*x3
    x3' = -phi1(x1)*x2 + phi2(x1)*u

The controller and the observer use these functions; the plant simulator integrates the
full four-state model of eqs 1-5 instead (:mod:`ehs_plant_sim.dynamics`).

The per-sample functions (phi1, phi2 and the voltage/u conversion) are compiled with numba
and take the model as one float vector (:meth:`ReducedModel.vector`): the law and the Kalman
update call them per sample in the nodes, the per-sample twin and the batched twin
(:mod:`ehs_episodes.twin_batch`) alike, so there is one implementation that all of them run.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numba import njit

from ehs_common.parameters import PlantParameters

# Indices into ReducedModel.vector().
(M_PSI1, M_PSI2, M_GAMMA, M_A1, M_A2, M_C1, M_C2, M_B1, M_B2, M_AREA1, M_AREA2) = range(11)
N_MODEL = 11


@njit(cache=True, inline='always')
def phi1_of(m: np.ndarray, x1: float) -> float:
    """phi1(x1) [1/s] of the model vector ``m``: how the force rate feeds back into x3'."""
    d1 = m[M_B1] + m[M_AREA1] * x1
    d2 = m[M_B2] - m[M_AREA2] * x1
    return float(m[M_A1] / d1 + m[M_A2] / d2)


@njit(cache=True, inline='always')
def phi2_of(m: np.ndarray, x1: float) -> float:
    """phi2(x1) [N/(s V)] of the model vector ``m`` (areas not squared: PAPER-NOTES 3)."""
    d1 = m[M_B1] + m[M_AREA1] * x1
    d2 = m[M_B2] - m[M_AREA2] * x1
    return float(m[M_C1] / d1 + m[M_C2] / d2)


@njit(cache=True, inline='always')
def voltage_from_u_of(m: np.ndarray, u: float, force_rate_n_per_s: float) -> float:
    """Valve voltage Vin [V] for the model input u (eqs 4-5): u = Vin extending, gamma*Vin back."""
    return u if force_rate_n_per_s >= 0.0 else u / m[M_GAMMA]


@njit(cache=True, inline='always')
def u_from_voltage_of(m: np.ndarray, voltage_v: float, force_rate_n_per_s: float) -> float:
    """Model input u for a valve voltage Vin; the inverse of :func:`voltage_from_u_of`."""
    return voltage_v if force_rate_n_per_s >= 0.0 else voltage_v * m[M_GAMMA]


@dataclass(frozen=True)
class ReducedModel:
    """Coefficients of eq 11 precomputed from Table 1 (all SI)."""

    psi1_per_s: float
    psi2_per_s2: float
    area_ratio: float
    # phi1(x1) = a1/(b1 + A1*x1) + a2/(b2 - A2*x1); phi2 likewise with c1, c2.
    a1: float
    a2: float
    c1: float
    c2: float
    b1: float
    b2: float
    area_head_m2: float
    area_rod_m2: float

    @classmethod
    def from_parameters(cls, p: PlantParameters) -> ReducedModel:
        """Build the model from the rig parameters."""
        beta, ks, kv = p.bulk_modulus_pa, p.spring_stiffness_n_per_m, p.valve_flow_gain_m3_per_s_v
        gamma = p.area_ratio
        return cls(
            psi1_per_s=p.psi1_per_s, psi2_per_s2=p.psi2_per_s2, area_ratio=gamma,
            a1=beta * p.area_head_m2 ** 2, a2=beta * p.area_rod_m2 ** 2,
            c1=beta * kv * ks * p.area_head_m2, c2=beta * kv * ks * p.area_rod_m2 / gamma,
            b1=ks * p.volume_head_m3, b2=ks * p.volume_rod_m3,
            area_head_m2=p.area_head_m2, area_rod_m2=p.area_rod_m2)

    @functools.cached_property
    def vector(self) -> np.ndarray:
        """The coefficients as the float vector the compiled functions take (M_* indices)."""
        return np.array([self.psi1_per_s, self.psi2_per_s2, self.area_ratio, self.a1, self.a2,
                         self.c1, self.c2, self.b1, self.b2, self.area_head_m2, self.area_rod_m2])

    def phi1(self, x1: float) -> float:
        """phi1(x1) [1/s]: how the force rate feeds back into x3' (eq 11)."""
        return float(phi1_of(self.vector, x1))

    def phi2(self, x1: float) -> float:
        """phi2(x1) [N/(s V)]: input gain of x3' (eq 11, areas not squared: PAPER-NOTES 3)."""
        return float(phi2_of(self.vector, x1))

    def derivatives(self, x1: float, x2: float, x3: float, u: float) -> tuple[float, float, float]:
        """(x1', x2', x3') of eq 11."""
        return (x2,
                -self.psi2_per_s2 * x1 - self.psi1_per_s * x2 + self.psi2_per_s2 * x3,
                -self.phi1(x1) * x2 + self.phi2(x1) * u)

    def voltage_from_u(self, u: float, force_rate_n_per_s: float) -> float:
        """Valve voltage Vin for the model input u (eqs 4-5): u = Vin extending, gamma*Vin back."""
        return float(voltage_from_u_of(self.vector, u, force_rate_n_per_s))

    def u_from_voltage(self, voltage_v: float, force_rate_n_per_s: float) -> float:
        """Model input u for a valve voltage Vin; the inverse of :meth:`voltage_from_u`."""
        return float(u_from_voltage_of(self.vector, voltage_v, force_rate_n_per_s))
