"""How an episode ended, as a code: the rig sends it in ``EpisodeStatus.end``, the twin sets it,
the runner, the tuner and the CLI decide on it (never on the words of a message). No rclpy.

The values are those of the ``END_*`` constants of ``ehs_interfaces/msg/EpisodeStatus``
(a test keeps them equal).
"""
from __future__ import annotations

from enum import IntEnum


class EpisodeEnd(IntEnum):
    """Why an episode ended."""

    COMPLETED = 0     # ran its whole duration (or is still running)
    STROKE = 1        # the piston left its stroke (the plant's own fault)
    SAFETY_LIMIT = 2  # force, a pressure, the force rate or the command beyond its limit
    SAFE_HOLD = 3     # the controller held 0 V: the state it got was invalid (a diverged
    #                   observer, a rejected reading)
    WATCHDOG = 4      # a silence: no measurement or no valve command in time
    CONFLICT = 5      # valve commands from a publisher the loop does not know
    ABORTED = 6       # ended by a service call (the tuner saw a node die)
    RESET = 7         # reset while it ran

    @property
    def candidate_caused(self) -> bool:
        """The gains under test caused it: a result to score (once), not a graph to retry."""
        return self in (EpisodeEnd.STROKE, EpisodeEnd.SAFETY_LIMIT, EpisodeEnd.SAFE_HOLD)

    @property
    def ok(self) -> bool:
        """The episode ran to its end."""
        return self is EpisodeEnd.COMPLETED


# The supervisor's fault kinds (safety.Fault.kind) by the end they cause.
FAULT_ENDS = {'measurement_watchdog': EpisodeEnd.WATCHDOG,
              'command_watchdog': EpisodeEnd.WATCHDOG}


def end_of_fault(kind: str) -> EpisodeEnd:
    """The end a latched supervisor fault of ``kind`` gives an episode."""
    return FAULT_ENDS.get(kind, EpisodeEnd.SAFETY_LIMIT)
