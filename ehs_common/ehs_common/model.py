"""The reduced strict-feedback model of eq 11, as corrected in PAPER-NOTES (items 3-5).

States: x1 = F [N], x2 = dF/dt [N/s], x3 = P1*A1 - P2*A2 [N]; input u [V].

    x1' = x2
    x2' = -psi2*x1 - psi1*x2 + psi2*x3
    x3' = -phi1(x1)*x2 + phi2(x1)*u

The controller and the observer use these functions; the plant simulator integrates the
full four-state model of eqs 1-5 instead (:mod:`ehs_plant_sim.dynamics`).
"""
from __future__ import annotations

from dataclasses import dataclass

from ehs_common.parameters import PlantParameters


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

    def phi1(self, x1: float) -> float:
        """phi1(x1) [1/s]: how the force rate feeds back into x3' (eq 11)."""
        d1 = self.b1 + self.area_head_m2 * x1
        d2 = self.b2 - self.area_rod_m2 * x1
        return self.a1 / d1 + self.a2 / d2

    def phi2(self, x1: float) -> float:
        """phi2(x1) [N/(s V)]: input gain of x3' (eq 11, areas not squared: PAPER-NOTES 3)."""
        d1 = self.b1 + self.area_head_m2 * x1
        d2 = self.b2 - self.area_rod_m2 * x1
        return self.c1 / d1 + self.c2 / d2

    def derivatives(self, x1: float, x2: float, x3: float, u: float) -> tuple[float, float, float]:
        """(x1', x2', x3') of eq 11."""
        return (x2,
                -self.psi2_per_s2 * x1 - self.psi1_per_s * x2 + self.psi2_per_s2 * x3,
                -self.phi1(x1) * x2 + self.phi2(x1) * u)

    def voltage_from_u(self, u: float, force_rate_n_per_s: float) -> float:
        """Valve voltage Vin for the model input u (eqs 4-5): u = Vin extending, gamma*Vin back."""
        return u if force_rate_n_per_s >= 0.0 else u / self.area_ratio

    def u_from_voltage(self, voltage_v: float, force_rate_n_per_s: float) -> float:
        """Model input u for a valve voltage Vin; the inverse of :meth:`voltage_from_u`."""
        return voltage_v if force_rate_n_per_s >= 0.0 else voltage_v * self.area_ratio
