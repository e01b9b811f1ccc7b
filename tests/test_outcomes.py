"""Episode ends are codes, the same in the message and the core."""
from __future__ import annotations

from ehs_interfaces.msg import EpisodeStatus

from ehs_common.outcomes import EpisodeEnd, end_of_fault


def test_the_message_constants_are_the_enum() -> None:
    constants = {name[4:]: getattr(EpisodeStatus, name) for name in dir(EpisodeStatus)
                 if name.startswith('END_')}
    assert constants == {e.name: e.value for e in EpisodeEnd}


def test_only_what_the_gains_cause_is_a_result() -> None:
    assert {e for e in EpisodeEnd if e.candidate_caused} == {
        EpisodeEnd.STROKE, EpisodeEnd.SAFETY_LIMIT, EpisodeEnd.SAFE_HOLD}
    assert end_of_fault('command_watchdog') is EpisodeEnd.WATCHDOG
    assert end_of_fault('force_rate') is EpisodeEnd.SAFETY_LIMIT
