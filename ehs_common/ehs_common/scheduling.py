"""Process scheduling asked for through the environment (pure: no rclpy)."""
from __future__ import annotations

import os


def apply_process_priority() -> str | None:
    """Scheduling asked for through the environment, before any thread starts; or why not.

    ``EHS_RT_PRIORITY=N`` (1..99): SCHED_FIFO at priority N for this process's threads (the
    realtime loop's processes; needs CAP_SYS_NICE or an rtprio limit). ``EHS_NICE=N``: a
    lower priority (the recorder, which is not on the loop's critical path).
    """
    try:
        if (prio := int(os.environ.get('EHS_RT_PRIORITY', '0'))) > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        if (nice := int(os.environ.get('EHS_NICE', '0'))) != 0:
            os.nice(nice)
    except (OSError, ValueError) as exc:
        return f'scheduling from EHS_RT_PRIORITY/EHS_NICE refused: {exc}'
    return None
