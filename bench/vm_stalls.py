"""Is this machine fit for a 1 kHz loop? Wake-up stalls of a trivial SCHED_FIFO thread, and
the hypervisor's steal time over each, with 0, 1, ... busy processes beside it, in one run.

A thread at SCHED_FIFO asks for 1 ms sleeps for ``--seconds``; every wake-up later than
``--gap-ms`` after the previous one is a stall, listed with the steal time the kernel
accounted to each CPU over it (``/proc/stat``, the 8th field: time the hypervisor ran
something else while this VM's vCPU wanted to run). A stall that the steal covers is the host
taking the vCPU away, which no priority inside the VM can prevent; one without steal is the
kernel or the VM's own load. No ROS, no project code: the floor under the loop's deadlines.
Run: ./ehs bench vm_stalls [--busy 0,1,2] [--seconds 30] [--rt-priority 50]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

TICK_MS = 1000 / os.sysconf('SC_CLK_TCK')  # /proc/stat's unit [ms]


def steal_ms() -> dict[str, float]:
    """Steal time accounted to each CPU so far [ms]."""
    with open('/proc/stat') as f:
        return {p[0]: int(p[8]) * TICK_MS for p in (line.split() for line in f)
                if p[0].startswith('cpu') and p[0] != 'cpu'}


def stalls(seconds: float, gap_s: float) -> tuple[int, list[tuple[float, float]]]:
    """Wake-ups, and (stall [ms], the largest per-CPU steal over it [ms]) for each stall."""
    out = []
    n = 0
    t0, s0 = time.monotonic(), steal_ms()
    end = t0 + seconds
    while t0 < end:
        time.sleep(0.001)
        t1, s1 = time.monotonic(), steal_ms()
        n += 1
        if t1 - t0 > gap_s:
            out.append(((t1 - t0) * 1e3, max(s1[c] - s0[c] for c in s1)))
        t0, s0 = t1, s1
    return n, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--busy', default='0,1,2', help='busy processes beside it, per row')
    ap.add_argument('--seconds', type=float, default=30.0, help='per row [s]')
    ap.add_argument('--gap-ms', type=float, default=10.0, help='a stall is longer than this')
    ap.add_argument('--rt-priority', type=int, default=50, help='SCHED_FIFO priority')
    a = ap.parse_args()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.rt_priority))
    except OSError as exc:
        sys.exit(f'error: SCHED_FIFO {a.rt_priority} refused ({exc}): run where it is allowed')
    print(f'a SCHED_FIFO {a.rt_priority} thread sleeping 1 ms at a time, {a.seconds:g} s a row; '
          f'stalls = wake-ups more than {a.gap_ms:g} ms apart:')
    for busy in (int(b) for b in a.busy.split(',')):
        hogs = [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                                 preexec_fn=lambda: os.sched_setscheduler(
                                     0, os.SCHED_OTHER, os.sched_param(0)))
                for _ in range(busy)]
        try:
            n, found = stalls(a.seconds, a.gap_ms * 1e-3)
        finally:
            for h in hogs:
                h.kill()
                h.wait()
        covered = sum(1 for g, s in found if s >= 0.8 * g)
        worst = max((g for g, _ in found), default=0.0)
        print(f'  {busy} busy: {n} wake-ups, {len(found)} stalls (worst {worst:.1f} ms), '
              f'{covered} of them covered by the hypervisor\'s steal time')
        for g, s in sorted(found, reverse=True)[:5]:
            print(f'      stall {g:6.1f} ms, steal over it {s:5.0f} ms')


if __name__ == '__main__':
    main()
