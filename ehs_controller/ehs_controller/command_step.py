"""The controller's per-sample step: a sample's state and stamp in, the valve command out.

One implementation for the controller node and the twin: the reference runs from the stamp of
the episode's sample 0, a state the observer marks invalid (or that is not finite, or absurd)
gives the safe hold (0 V, flagged), any other goes through the law. No rclpy.
"""
from __future__ import annotations

from typing import NamedTuple

from numba import njit

from ehs_controller.backstepping import BacksteppingController, ControlOutput, Reference
from ehs_controller.reference import ReferenceSignal

# A state component beyond this is no state (a diverged or corrupted estimate) [N, N/s].
ABSURD_STATE = 1.0e9
SAFE_HOLD = ControlOutput(0.0, 0.0, False)


@njit(cache=True, inline='always')
def state_usable(valid: bool, x1: float, x2: float, x3: float) -> bool:
    """The law may act on this state: the observer's word, and every component finite and not
    absurd (abs(NaN) < limit is False: non-finite states fail the same test)."""
    return (valid and abs(x1) < ABSURD_STATE and abs(x2) < ABSURD_STATE
            and abs(x3) < ABSURD_STATE)


class ControlStep(NamedTuple):
    """What the controller answers for one sample."""

    sample: int
    reference: Reference
    output: ControlOutput
    safe_hold: bool  # 0 V because the state could not be used


class ControllerStep:
    """The law and the reference, applied sample by sample."""

    def __init__(self, law: BacksteppingController, reference: ReferenceSignal,
                 compensate: bool = True) -> None:
        self.law = law
        self.reference = reference
        self.compensate = compensate  # cancel the lumped-error estimate given with a state
        self._origin_ns: int | None = None
        self.counts = {'samples': 0, 'safe_holds': 0, 'saturated': 0}

    def reset(self) -> None:
        """A new episode: the reference restarts at the next sample 0."""
        self._origin_ns = None

    def step(self, sample: int, stamp_ns: int, x1: float, x2: float, x3: float,
             valid: bool, disturbance_n_per_s: float = 0.0) -> ControlStep:
        """The command for the state (x1 [N], x2 [N/s], x3 [N]) of ``sample`` stamped
        ``stamp_ns`` [ns], the lumped error estimate [N/s] (cancelled if ``compensate``;
        0: eq 12 as printed); ``valid`` is the observer's word on it."""
        if sample == 0 or self._origin_ns is None:
            self._origin_ns = stamp_ns  # the reference starts with the episode's sample 0
        ref = self.reference.at((stamp_ns - self._origin_ns) * 1e-9)
        self.counts['samples'] += 1
        if not state_usable(valid, x1, x2, x3):
            self.counts['safe_holds'] += 1
            return ControlStep(sample, ref, SAFE_HOLD, True)
        out = self.law.compute(x1, x2, x3, ref,
                               disturbance_n_per_s if self.compensate else 0.0)
        self.counts['saturated'] += out.saturated
        return ControlStep(sample, ref, out, False)
