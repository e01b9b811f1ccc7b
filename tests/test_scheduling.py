"""Scheduling asked for through the environment (ehs_common.scheduling), each in a process of
its own: what the OS was asked is read back from /proc, not from the code's own records."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.pure

AUTOGROUP = Path('/proc/self/autogroup')
PROBE = ('import os; from ehs_common.scheduling import apply_process_priority; '
         'print(apply_process_priority()); print(os.nice(0)); '
         'print(open("/proc/self/autogroup").read().strip())')


def _probe(nice: int, own_session: bool) -> tuple[str, int, str]:
    """A process started with ``EHS_NICE=nice``: (its refusal or 'None', its nice, its
    autogroup's line)."""
    out = subprocess.run([sys.executable, '-c', PROBE], env={**os.environ, 'EHS_NICE': str(nice)},
                         start_new_session=own_session, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    refusal, got, group = out.stdout.strip().splitlines()[-3:]
    return refusal, int(got), group


@pytest.mark.skipif(not AUTOGROUP.exists(), reason='no autogroups in this kernel')
def test_a_nice_process_leading_its_own_session_makes_its_session_group_nice() -> None:
    """The recorder's EHS_NICE=10 counts against the loop's process, in another session's
    group, only if its own session's group is nice too."""
    refusal, nice, group = _probe(10, own_session=True)
    assert (refusal, nice) == ('None', 10)
    assert group.endswith(' nice 10'), group


@pytest.mark.skipif(not AUTOGROUP.exists(), reason='no autogroups in this kernel')
def test_a_nice_process_in_a_shared_session_leaves_the_sessions_group_alone() -> None:
    """A process in its caller's session (a terminal's, here pytest's) is nice by itself: the
    group it shares with every other process of that session keeps its nice."""
    shared = AUTOGROUP.read_text().strip()
    refusal, nice, group = _probe(10, own_session=False)
    assert (refusal, nice) == ('None', 10)
    assert group == shared == AUTOGROUP.read_text().strip()
