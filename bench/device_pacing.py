"""Benchmark: how regularly each simulated device ticks (``sim_device --impl``), idle and with a
core busy.

For each implementation (python; c, the C library paced by Python; compiled, the C library paced
by compiled code) it starts ``sim_device`` at a 1 ms period and answers every reading at once
from this process with a command that names the reading (its sample number), for --periods
readings. It prints, from the readings' own timestamps (the device's tick times, on
CLOCK_MONOTONIC), the interval between ticks (p50, p99, max) and the intervals over 2 ms (a
period's slot missed), and the readings whose valve voltage is not the answer to the reading
before (the device ticked again before the answer came: it held an older command), per 10 000.
The answers come from this process, Python at normal scheduling, in every row alike: "held"
counts its delays too.
Run: ./ehs bench device_pacing [--periods 10000] [--impls python,c,compiled] [--rt-priority 0]
"""
from __future__ import annotations

import argparse
import os
import select
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ehs_episodes.processes import executable
from ehs_plant_sim.c_device import IMPLEMENTATIONS
from ehs_rig import rig_protocol as rp

PERIOD_S = 1e-3
SLOT_MISSED_S = 2e-3


def run(impl: str, periods: int, loaded: bool, rt: int, tmp: Path) -> str:
    """One row: ``periods`` readings of the device ``impl``, each answered at once."""
    key_file = tmp / 'rig.key'
    key_file.write_bytes(os.urandom(24).hex().encode())
    key_file.chmod(0o600)
    key = rp.load_key(key_file)
    bridge = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    bridge.bind(('127.0.0.1', 0))
    device = ('127.0.0.1', rp.kernel_udp_port())
    env = {**os.environ, 'EHS_RT_PRIORITY': str(rt)}
    proc = subprocess.Popen([executable('ehs_plant_sim', 'sim_device'), '--key-file',
                             str(key_file), '--bind', '%s:%d' % device, '--bridge',
                             '%s:%d' % bridge.getsockname(), '--impl', impl],
                            env=env, stdout=subprocess.DEVNULL)
    load = subprocess.Popen([sys.executable, '-c', 'while True: pass']) if loaded else None
    accept, sender = rp.PacketFilter(key, device), rp.Sender(key)
    stamps, held, answered = np.zeros(periods, dtype=np.int64), 0, -1
    try:
        k = -100  # (the first 100 readings are the warm-up)
        while k < periods:
            if not select.select([bridge], [], [], 30.0)[0]:
                return 'no reading for 30 s (the device failed: run sim_device alone to see why)'
            data, source = bridge.recvfrom(2048)
            m = accept.accept(data, source, time.monotonic_ns())
            if m is None or m.kind != rp.MEASUREMENT:
                continue
            if k >= 0:
                stamps[k] = m.timestamp_ns
                held += answered >= 0 and m.d != _volts(answered)
            answered = int(m.ref)
            bridge.sendto(sender.packet(rp.COMMAND, time.monotonic_ns(), m.ref,
                                        _volts(answered)), device)
            k += 1
    finally:
        if load is not None:
            load.kill()
            load.wait()
        proc.kill()
        proc.wait()
        bridge.close()
    gaps_ms = np.diff(stamps) * 1e-6
    p50, p99 = np.percentile(gaps_ms, [50, 99])
    missed = int(np.sum(gaps_ms > SLOT_MISSED_S * 1e3))
    per_10k = 1e4 / len(gaps_ms)
    return (f'{p50:7.3f} {p99:7.3f} {gaps_ms.max():7.2f} {missed * per_10k:10.1f} '
            f'{held * per_10k:9.1f}')


def _volts(sample: int) -> float:
    """The command that names reading ``sample`` (within the valve's +/- 10 V)."""
    return (sample % 2000) * 1e-3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--periods', type=int, default=10_000)
    ap.add_argument('--impls', default=','.join(IMPLEMENTATIONS))
    ap.add_argument('--rt-priority', type=int, default=0,
                    help="the device's SCHED_FIFO priority (0 = normal scheduling)")
    a = ap.parse_args()
    print(f'{"impl":9s} {"load":6s} {"tick interval ms: p50":>21s} {"p99":>7s} {"max":>7s} '
          f'{"> 2 ms/10k":>10s} {"held/10k":>9s}', flush=True)
    with tempfile.TemporaryDirectory(prefix='ehs-bench-device-') as tmp:
        for impl in a.impls.split(','):
            for loaded in (False, True):
                row = run(impl, a.periods, loaded, a.rt_priority, Path(tmp))
                print(f'{impl:9s} {"1 core" if loaded else "none":6s} {"":13s} {row}',
                      flush=True)
    print('Tick interval: between consecutive readings\' timestamps (the device\'s tick times); '
          '> 2 ms: a period\'s slot missed; held: a reading whose valve voltage is not the '
          'answer to the reading before (the device ticked before the answer came).')


if __name__ == '__main__':
    main()
