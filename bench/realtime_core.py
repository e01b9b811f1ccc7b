"""Realtime core benchmark: the compiled loop's latency from each deadline beside cyclictest's.

For each load (none; another process keeping a core busy) and scheduling (normal; SCHED_FIFO
at --rt-priority), it runs, in this one run: ``cyclictest -m -p P -i 1000 -l N`` (Debian's
rt-tests: the machine's own wake-up latency at that priority and load), then the compiled
loop (ehs_episodes.rt_loop) for N periods of 1 ms on the paper plant, with a Python thread in
its process that never lets go of the interpreter (a pure-Python spin: the executor, the live
view, a tuner at their worst) and another taking the loop's rows every 10 ms (the publisher's
place). It prints the loop's wake-up and valve-write latency from each deadline (p50, p99,
p99.9, max) and the misses (a valve write more than one period after its deadline) per 10 000.
Targets (issue 25, with a core busy): SCHED_FIFO p99 <= 2 x cyclictest's p99 + 50 us and
<= 5 misses per 10 000; normal scheduling p99 <= 1 ms.
Run: ./ehs bench realtime_core [--periods 10000] [--rt-priority 20] [--runs 1] [--cpu -1]
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import _cyclictest as cyclictest
import numpy as np

from ehs_common.parameters import replace_validated
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.rt_loop import N_ROW, RING_EXTRA, LoopScheduling, RealtimeLoop, Word
from ehs_episodes.twin_batch import BatchEpisode

DEADLINE, WAKE, VALVE = (N_ROW + RING_EXTRA.index(c) for c in ('deadline_ns', 'wake_ns',
                                                                 'valve_ns'))


@contextlib.contextmanager
def busy_core(on: bool) -> Iterator[None]:
    """Another process spinning a core for the block's duration (or nothing)."""
    hog = subprocess.Popen([sys.executable, '-c', 'while True: pass']) if on else None
    try:
        yield
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()


def loop_run(periods: int, scheduling: LoopScheduling) -> tuple[np.ndarray, np.ndarray, int,
                                                                  list[str]]:
    """The compiled loop for ``periods`` samples beside a GIL-holding spin and a 10 ms taker:
    (wake-up, valve-write) latency per sample [us], the rows dropped, the warnings."""
    r = GraphRecords()
    # Stalls are measured here, not ended: the watchdog far away.
    r = dataclasses.replace(r, safety=replace_validated(
        r.safety, measurement_timeout_periods=1_000_000, command_timeout_periods=1_000_000))
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=(periods - 1) * 1e-3,
                       reference='sine:1000:200:1', noise=True)
    loop = RealtimeLoop(BatchEpisode(spec, r), ring_rows=1 << 14)
    stop = threading.Event()

    def spin() -> None:  # pure Python: holds the GIL but for the interpreter's switches
        x = 0
        while not stop.is_set():
            for _ in range(10_000):
                x += 1

    def taker() -> None:
        while not stop.wait(0.01):
            loop.take()

    threads = [threading.Thread(target=spin, daemon=True),
               threading.Thread(target=taker, daemon=True)]
    loop.start(scheduling)
    for t in threads:
        t.start()
    loop.go()
    loop.join()
    stop.set()
    for t in threads:
        t.join()
    rows = loop.taken()
    wake = (rows[:, WAKE] - rows[:, DEADLINE]) * 1e-3
    valve = (rows[:, VALVE] - rows[:, DEADLINE]) * 1e-3
    return wake, valve, int(loop.ctl[Word.DROPS]), loop.warnings


def row(loaded: bool, prio: int, ct: cyclictest.WakeUps | None, wake: np.ndarray,
        valve: np.ndarray, drops: int) -> str:
    """One line of the table, with the target's verdict."""
    misses = float(np.sum(valve > 1000.0)) * 1e4 / len(valve)
    p99 = float(np.percentile(valve, 99))
    ctp = f'{ct.p99_us:14.0f} {ct.max_us:6.0f} {ct.over_1ms:4d}' if ct else \
        f'{"-":>14} {"":6} {"":4}'
    sched = f'FIFO {prio}' if prio else 'normal'
    return (f'{"core busy" if loaded else "idle":>9} {sched:>7} | '
            f'{np.percentile(wake, 50):8.0f} {np.percentile(wake, 99):6.0f} '
            f'{np.percentile(valve, 50):9.0f} {p99:6.0f} {np.percentile(valve, 99.9):7.0f} '
            f'{valve.max():7.0f} {misses:8.1f} | {ctp} | '
            f'{cyclictest.verdict(prio, ct, p99, misses)}'
            + (f' ({drops} rows dropped)' if drops else ''))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--periods', type=int, default=10_000)
    ap.add_argument('--rt-priority', type=int, default=20)
    ap.add_argument('--runs', type=int, default=1, help='runs of each row')
    ap.add_argument('--cpu', type=int, default=-1, help='pin the loop thread to this CPU')
    a = ap.parse_args()
    warm = RealtimeLoop(BatchEpisode(EpisodeSpec(duration_s=0.01)))  # the compiled code loads
    warm.start()
    warm.go()
    warm.join()
    if shutil.which('cyclictest') is None:
        print(cyclictest.MISSING)
    print(f'{a.periods} periods of 1 ms; loop latency from each deadline [us]; a GIL-holding '
          'Python thread in the loop\'s process throughout')
    print(f'{"load":>9} {"sched":>7} | {"wake p50":>8} {"p99":>6} {"valve p50":>9} {"p99":>6} '
          f'{"p99.9":>7} {"max":>7} {"miss/1e4":>8} | {"cyclictest p99":>14} {"max":>6} '
          f'{">1ms":>4} | target')
    for loaded in (False, True):
        for prio in (0, a.rt_priority):
            for _ in range(a.runs):
                with busy_core(loaded):
                    time.sleep(0.2)
                    ct = cyclictest.run(a.periods, prio)
                    wake, valve, drops, warnings = loop_run(
                        a.periods, LoopScheduling(rt_priority=prio, cpu=a.cpu))
                print(row(loaded, prio, ct, wake, valve, drops))
                for w in warnings:
                    print('   ', w)


if __name__ == '__main__':
    main()
