"""Process scheduling asked for through the environment (pure: no rclpy)."""
from __future__ import annotations

import os
import threading
import time
from pathlib import Path

AUTOGROUP = Path('/proc/self/autogroup')  # this process's session group: 'nice N'
AUTOGROUP_TRIES, AUTOGROUP_WINDOW_S = 5, 0.1  # the kernel's one change per 0.1 s, unprivileged


def apply_process_priority() -> str | None:
    """Scheduling asked for through the environment, before any thread starts; or why not.

    ``EHS_RT_PRIORITY=N`` (1..99): SCHED_FIFO at priority N for this process's threads (the
    realtime loop's processes; needs CAP_SYS_NICE or an rtprio limit). ``EHS_NICE=N``: a
    lower priority (the recorder, which is not on the loop's critical path), for the process
    and for its session's scheduling group (:func:`nice_own_autogroup`).
    """
    try:
        if (prio := int(os.environ.get('EHS_RT_PRIORITY', '0'))) > 0:
            fifo_this_thread(prio)
        if (nice := int(os.environ.get('EHS_NICE', '0'))) != 0:
            os.nice(nice)
            nice_own_autogroup(nice)
    except (OSError, ValueError) as exc:
        return f'scheduling from EHS_RT_PRIORITY/EHS_NICE refused: {exc}'
    return None


def nice_own_autogroup(nice: int) -> bool:
    """Give this process's session group ``nice`` when the process leads a session of its
    own (as the graph's processes do); whether it did. With autogroups (Linux's
    ``kernel.sched_autogroup_enabled``, on by default) the fair scheduler weighs each session
    as one group against the others, and a thread's nice counts only inside its group: the
    process's ``os.nice`` alone would leave it the loop's equal. Raising it needs no
    privilege, but the kernel takes one such change per 0.1 s from an unprivileged user
    (EAGAIN: several graphs starting at once), so a refusal is tried again a few times. The
    group of a session other processes share is left alone."""
    if os.getsid(0) != os.getpid() or not AUTOGROUP.exists():
        return False
    for attempt in range(AUTOGROUP_TRIES):
        try:
            AUTOGROUP.write_text(f'{nice}\n')
            return True
        except BlockingIOError:  # (EAGAIN)
            if attempt == AUTOGROUP_TRIES - 1:
                raise
            time.sleep(AUTOGROUP_WINDOW_S)
    return False


def fifo_this_thread(priority: int) -> None:
    """SCHED_FIFO at ``priority`` (1..99) for the calling thread (Linux: pid 0 is the calling
    thread; threads it starts later inherit it). Raises OSError when refused (no CAP_SYS_NICE,
    no rtprio limit)."""
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


def fifo_refusal(priority: int) -> str | None:
    """Why this process may not run a thread at SCHED_FIFO ``priority``, or None: asked of the
    OS by a thread of its own that ends at once (the caller's scheduling stays as it is)."""
    refused: list[str] = []

    def probe() -> None:
        try:
            fifo_this_thread(priority)
        except OSError as exc:
            refused.append(exc.strerror or str(exc))

    thread = threading.Thread(target=probe, name='fifo-probe')
    thread.start()
    thread.join()
    return refused[0] if refused else None
