"""The controller node's options as a record (ROS parameters in the node, plain values in the
twin and in the parameter-file checks). No rclpy."""
from __future__ import annotations

from dataclasses import dataclass

from ehs_common.parameters import ParameterError, positive, setting
from ehs_controller.reference import DEFAULT_REFERENCE, ReferenceSignal


@dataclass(frozen=True)
class ControllerOptions:
    """Reference, valve limit, and whether the law cancels an estimated lumped error."""

    reference: str = setting(DEFAULT_REFERENCE, 'step:F | square:LOW:HIGH:HZ | sine:MEAN:AMP:HZ | '
                             'ramp:F0:F1:T (forces in N)', read_only=False)
    voltage_limit_v: float = positive(10.0, 'valve command limit +/- [V]', 1e3)
    compensate_disturbance: bool = setting(
        True, "cancel the observer's lumped-error estimate in eq 12 (State.disturbance_n_per_s:"
        ' mode eso; 0 in the other modes, so eq 12 as printed)', read_only=False)

    def cross_checks(self) -> list[str]:
        """The reference spec must parse."""
        try:
            ReferenceSignal.parse(self.reference)
        except ParameterError as exc:
            return [str(exc)]
        return []
