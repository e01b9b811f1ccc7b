"""cyclictest (Debian's rt-tests) beside a benchmark's loop, and issue 25's verdict on the loop.

cyclictest is the machine's own wake-up latency at a priority and load: a C thread that
sleeps to absolute 1 ms deadlines and notes how late it woke. A benchmark starts it with
:func:`start` before its loop's run and reads it with :func:`result` after, so both are
measured under the same load at the same time. A helper of realtime_core and
realtime_latency, not a benchmark of its own.
"""
from __future__ import annotations

import re
import shutil
import subprocess
from typing import NamedTuple

import numpy as np

MISSING = 'cyclictest not found: apt-get install rt-tests (its columns are left out)'
HISTOGRAM_US = 20_000  # cyclictest's histogram [us]; later wake-ups count as overflows


class WakeUps(NamedTuple):
    """cyclictest's wake-up latency over its run."""

    p99_us: float
    max_us: float
    over_1ms: int  # wake-ups later than 1 ms


def start(periods: int, priority: int) -> subprocess.Popen[str] | None:
    """cyclictest for ``periods`` wake-ups 1 ms apart at SCHED_FIFO ``priority`` (0: normal
    scheduling), locked in memory, running; None when rt-tests is not installed."""
    exe = shutil.which('cyclictest')
    if exe is None:
        return None
    return subprocess.Popen([exe, '-m', '-q', '-p', str(priority), '-i', '1000', '-l',
                             str(periods), '-h', str(HISTOGRAM_US)], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)


def result(proc: subprocess.Popen[str] | None) -> WakeUps | None:
    """The run's wake-ups once it ends, from its histogram (None: no cyclictest)."""
    if proc is None:
        return None
    out, _ = proc.communicate()
    counts = np.zeros(HISTOGRAM_US)
    for line in out.splitlines():
        if m := re.match(r'^(\d+)\s+(\d+)\s*$', line):
            counts[int(m.group(1))] = int(m.group(2))
    over = int(m.group(1)) if (m := re.search(r'Histogram Overflows: (\d+)', out)) else 0
    cum = np.cumsum(counts)
    p99 = float(np.searchsorted(cum, 0.99 * (cum[-1] + over)))
    mx = re.search(r'Max Latencies: (\d+)', out)
    return WakeUps(p99, float(mx.group(1)) if mx else float('nan'),
                   int(counts[1000:].sum() + over))


def stop(proc: subprocess.Popen[str] | None) -> None:
    """End a run that is no longer wanted (its result is not read)."""
    if proc is not None:
        proc.kill()
        proc.wait()


def run(periods: int, priority: int) -> WakeUps | None:
    """cyclictest alone, to its end (see :func:`start`)."""
    return result(start(periods, priority))


def verdict(priority: int, wake_ups: WakeUps | None, p99_us: float,
            misses_per_10k: float) -> str:
    """Issue 25's target for a loop's run with a core busy, and whether it was met:
    SCHED_FIFO p99 <= 2 x cyclictest's p99 + 50 us and <= 5 misses per 10 000; normal
    scheduling p99 <= 1 ms. Empty when a FIFO run has no cyclictest to hold it against."""
    if not priority:
        return f'p99 <= 1000 us: {"met" if p99_us <= 1000 else "MISSED"}'
    if wake_ups is None:
        return ''
    bound = 2 * wake_ups.p99_us + 50
    ok = p99_us <= bound and misses_per_10k <= 5
    return f'p99 <= {bound:.0f} us, <= 5 misses: {"met" if ok else "MISSED"}'
