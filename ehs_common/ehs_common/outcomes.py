"""How an episode ended, as a code: the rig sends it in ``EpisodeStatus.end``, the twin sets it,
the runner, the tuner and the CLI decide on it (never on the words of a message). No rclpy.

The values are those of the ``END_*`` constants of ``ehs_interfaces/msg/EpisodeStatus``
(a test keeps them equal).
"""
from __future__ import annotations

from enum import IntEnum, StrEnum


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


class FaultKind(StrEnum):
    """What a latched supervisor fault crossed (``safety.Fault.kind``; the value is the
    ``fault`` key on diagnostics; docs/rig.md says what to inspect for each)."""

    FORCE = 'force'
    P1 = 'p1'
    P2 = 'p2'
    FORCE_RATE = 'force_rate'
    MEASUREMENT = 'measurement'            # a non-finite reading
    COMMAND = 'command'                    # a command beyond the limit, NaN or inf
    MEASUREMENT_WATCHDOG = 'measurement_watchdog'
    COMMAND_WATCHDOG = 'command_watchdog'

    @property
    def watchdog(self) -> bool:
        """A silence, not a value: the link or a node, not the gains."""
        return self in (FaultKind.MEASUREMENT_WATCHDOG, FaultKind.COMMAND_WATCHDOG)

    @property
    def end(self) -> EpisodeEnd:
        """The end this fault gives an episode."""
        return EpisodeEnd.WATCHDOG if self.watchdog else EpisodeEnd.SAFETY_LIMIT
