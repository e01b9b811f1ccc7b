"""Scheduling asked for through the environment (ehs_common.scheduling), each in a process of
its own: what the OS was asked is read back from /proc, not from the code's own records."""
from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ehs_common import scheduling

pytestmark = pytest.mark.pure

AUTOGROUP = Path('/proc/self/autogroup')
PROBE = ('import os; from ehs_common.scheduling import apply_process_priority; '
         'print(apply_process_priority()); print(os.nice(0)); '
         'print(open("/proc/self/autogroup").read().strip())')


# A session leader that starts the probe in its own session and reads its session's group
# before and after: the shared session is a fresh one of the test's making, whatever session
# pytest runs in (under CI's init, no group of its own: /proc/self/autogroup reads empty).
SHARED = ('import subprocess, sys; group = lambda: open("/proc/self/autogroup").read().strip(); '
          'before = group(); out = subprocess.run([sys.executable, "-c", sys.argv[1]], '
          'capture_output=True, text=True, check=True).stdout; '
          'print(before); print(out, end=""); print(group())')


def _run(code: list[str], nice: int, own_session: bool) -> list[str]:
    """The lines a process started with ``EHS_NICE=nice`` printed."""
    out = subprocess.run([sys.executable, '-c', *code], env={**os.environ, 'EHS_NICE': str(nice)},
                         start_new_session=own_session, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.splitlines()


def _probe(nice: int, own_session: bool) -> tuple[str, int, str]:
    """A process started with ``EHS_NICE=nice``: (its refusal or 'None', its nice, its
    autogroup's line)."""
    refusal, got, group = _run([PROBE], nice, own_session)[-3:]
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
    """A process in its caller's session (a terminal's) is nice by itself: the group it
    shares with every other process of that session keeps its nice."""
    before, refusal, nice, group, after = _run([SHARED, PROBE], 10, own_session=True)[-5:]
    assert (refusal, nice) == ('None', '10')
    assert before.endswith(' nice 0'), before  # (a new session's group starts at nice 0)
    assert group == before == after


class _RateLimited:
    """An autogroup file that refuses its first ``refusals`` writes, as the kernel's one change
    per 0.1 s for an unprivileged user does (EAGAIN)."""

    def __init__(self, refusals: int) -> None:
        self.refusals = refusals
        self.written: list[str] = []

    def exists(self) -> bool:
        return True

    def write_text(self, text: str) -> None:
        if self.refusals:
            self.refusals -= 1
            raise BlockingIOError(errno.EAGAIN, os.strerror(errno.EAGAIN))
        self.written.append(text)


def test_a_group_nice_the_kernels_rate_limit_refuses_is_tried_again(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Graphs started together (a tuner's workers) each get their recorder's group nice, though
    the kernel refuses an unprivileged user's changes within 0.1 s of another."""
    group = _RateLimited(refusals=2)
    monkeypatch.setattr(scheduling, 'AUTOGROUP', group)
    monkeypatch.setattr(scheduling, 'AUTOGROUP_WINDOW_S', 0.0)
    monkeypatch.setattr(scheduling.os, 'getsid', lambda pid: os.getpid())  # a session leader
    assert scheduling.nice_own_autogroup(10)
    assert group.written == ['10\n']
