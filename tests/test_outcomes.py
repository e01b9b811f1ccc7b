"""Episode ends are codes, the same in the message and the core."""
from __future__ import annotations

from ehs_interfaces.msg import EpisodeStatus

from ehs_common.outcomes import EpisodeEnd, FaultKind


def test_the_message_constants_are_the_enum() -> None:
    constants = {name[4:]: getattr(EpisodeStatus, name) for name in dir(EpisodeStatus)
                 if name.startswith('END_')}
    assert constants == {e.name: e.value for e in EpisodeEnd}


def test_only_what_the_gains_cause_is_a_result() -> None:
    assert {e for e in EpisodeEnd if e.candidate_caused} == {
        EpisodeEnd.STROKE, EpisodeEnd.SAFETY_LIMIT, EpisodeEnd.SAFE_HOLD}
    assert {k for k in FaultKind if k.end is EpisodeEnd.WATCHDOG} == {
        FaultKind.MEASUREMENT_WATCHDOG, FaultKind.COMMAND_WATCHDOG}
    assert {k.end for k in FaultKind if not k.watchdog} == {EpisodeEnd.SAFETY_LIMIT}
