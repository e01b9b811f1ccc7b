"""Realtime benchmark: measurement-to-command latency and missed deadlines, unloaded and loaded.

For each rig (simulator in realtime mode; bridge to a simulated device over UDP), deployment
and load (none; another process spinning a core), it runs one --periods long episode at a
1 ms period and prints, as the rig measured them and reported on /diagnostics, the latency
p50/p99/max and the missed deadlines (a command later than one period) per 10 000 periods,
taken from each sample's start: the simulator's tick deadline (so a late wake-up counts), or
the device's reading (its delivery over the link included). The rig's watchdogs are set to
10 s so that stalls are measured rather than ended; the periods whose latency passed the
default 20-period watchdog are counted too, and for the fused deployment the stage that made
the most periods late is named. Beside each episode, at the same priority and load,
cyclictest (Debian's rt-tests) measures the machine's own wake-up latency; with a core busy
each row prints issue 25's target: SCHED_FIFO p99 <= 2 x cyclictest's p99 + 50 us and <= 5
misses per 10 000; normal scheduling p99 <= 1 ms. (The fused deployment's own targets:
SCHED_FIFO p99 <= 0.5 ms and <= 5 misses per 10 000; normal scheduling p99 <= 2 ms and no
period past the 20-period watchdog.)
With --views 0,1 each row is also run with the Foxglove live view serving the graph (in the
benchmark's process, every message forwarded) to a WebSocket client subscribed to every
channel: what watching the loop costs it.
Run: ./ehs bench realtime_latency [--periods 10000] [--rigs sim,bridge]
     [--deployments separate,rig_loop,fused] [--rt-priority 0,20] [--views 0,1]
     [--device-impl compiled|c|python]
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import shutil
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import _cyclictest as cyclictest
import yaml

from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import EpisodeRunner, init_ros
from ehs_episodes.processes import GraphError, GraphProcesses
from ehs_plant_sim.c_device import IMPLEMENTATIONS as DEVICE_IMPLEMENTATIONS

RELAXED = {'/**': {'ros__parameters': {'safety': {'command_timeout_periods': 10_000,
                                                  'measurement_timeout_periods': 10_000}}}}


@contextlib.contextmanager
def watched(namespace: str) -> Iterator[None]:
    """The live view of ``namespace`` with a WebSocket client subscribed to every channel."""
    from websockets.sync.client import connect

    from ehs_app.live_view import LiveView
    view = LiveView(namespace, port=0)
    ws = connect(f'ws://127.0.0.1:{view.port}', subprotocols=['foxglove.sdk.v1'], legacy=True)

    def read() -> None:
        with contextlib.suppress(Exception):  # (closed at the end)
            for frame in ws:
                if isinstance(frame, str) and (op := json.loads(frame))['op'] == 'advertise':
                    ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                        {'id': ch['id'], 'channelId': ch['id']} for ch in op['channels']]}))
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        yield
    finally:
        ws.close()
        reader.join(5.0)
        view.close()


def run(rig: str, deployment: str, rt: int, loaded: bool, spec: EpisodeSpec,
        tmp: Path, view: bool = False, device_impl: str = 'compiled'
        ) -> tuple[dict[str, str], cyclictest.WakeUps | None]:
    """One realtime episode: the rig's diagnostics at its end, and cyclictest's wake-ups at
    the same priority, run beside the episode; the bridge's with the simulated device of
    ``device_impl`` (sim_device --impl) behind it."""
    params = tmp / 'relaxed.yaml'
    params.write_text(yaml.safe_dump(RELAXED))
    name = f'/rt_{rig}_{deployment}_{rt}_{int(loaded)}_{int(view)}'
    procs = GraphProcesses(namespace=name, rig=rig, clock_mode='realtime', deployment=deployment,
                           rt_priority=rt, params_file=str(params),
                           **({'device_impl': device_impl} if rig == 'bridge' else {}))
    procs.start(spec)
    runner = EpisodeRunner(procs, name)
    load = None
    try:
        runner.wait_ready(120.0)
        # (the view joins the graph before the warm-up: its discovery is not measured)
        with watched(name) if view else contextlib.nullcontext():
            runner.run_episode(dataclasses.replace(spec, duration_s=0.5),
                               tmp / f'{name[1:]}-warmup')
            if loaded:
                load = subprocess.Popen([sys.executable, '-c', 'while True: pass'])
            beside = cyclictest.start(spec.samples, rt)
            try:
                res = runner.run_episode(spec, tmp / name[1:],
                                         timeout_s=spec.duration_s * 3 + 30)
            except BaseException:
                cyclictest.stop(beside)
                raise
            return res.rig, cyclictest.result(beside)
    finally:
        if load is not None:
            load.kill()
            load.wait()
        runner.close()
        procs.stop()


def result_columns(r: dict[str, str], ct: cyclictest.WakeUps | None, rt: int,
                   loaded: bool) -> str:
    """A row's results: the rig's latency, cyclictest's beside it, and (with a core busy)
    issue 25's verdict."""
    late = {k[len('late_by_'):]: int(v) for k, v in r.items() if k.startswith('late_by_')}
    worst = max(late, key=late.__getitem__) if any(late.values()) else ''
    p99_ms, misses = float(r['deadline_latency_p99_ms']), float(r['deadline_misses_per_10k'])
    ctp = f'{ct.p99_us:9.0f} {ct.max_us / 1e3:6.2f} {ct.over_1ms:5d}' if ct else \
        f'{"-":>9} {"":6} {"":5}'
    return (f'{float(r["deadline_latency_p50_ms"]):7.3f} {p99_ms:7.3f} '
            f'{float(r["deadline_latency_max_ms"]):7.2f} {misses:9.1f} '
            f'{r.get("deadline_latency_over_20_periods", "?"):>8s} {ctp}  '
            f'{f"{worst} ({late[worst]})" if worst else "-":10s}  '
            f'{cyclictest.verdict(rt, ct, p99_ms * 1e3, misses) if loaded else ""}')


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--periods', type=int, default=10_000)
    ap.add_argument('--rigs', default='sim,bridge')
    ap.add_argument('--deployments', default='separate,rig_loop,fused')
    ap.add_argument('--rt-priority', default='0,20',
                    help='SCHED_FIFO priorities to try (0 = normal scheduling)')
    ap.add_argument('--views', default='0', help='without (0) and/or with (1) the live view')
    ap.add_argument('--device-impl', choices=DEVICE_IMPLEMENTATIONS, default='compiled',
                    help="the simulated device behind the bridge (sim_device --impl): the one "
                    "paced by compiled code runs no Python in its periods")
    a = ap.parse_args()
    init_ros()
    spec = EpisodeSpec(gains=Gains(2681.0, 500.0, 100.0), duration_s=(a.periods - 1) * 1e-3,
                       mode='kalman', reference='sine:1000:300:2')
    if shutil.which('cyclictest') is None:
        print(cyclictest.MISSING)
    print(f'{"rig":6s} {"deployment":10s} {"sched":8s} {"load":6s} {"view":4s} {"p50 ms":>7s} '
          f'{"p99 ms":>7s} {"max ms":>7s} {"miss/10k":>9s} {"> 20 ms":>8s} '
          f'{"ct p99 us":>9s} {"max ms":>6s} {">1 ms":>5s}  {"late stage":10s}  '
          'target (a core busy)', flush=True)
    with tempfile.TemporaryDirectory(prefix='ehs-bench-rt-') as tmp:
        for rig in a.rigs.split(','):
            for deployment in a.deployments.split(','):
                for rt in (int(v) for v in a.rt_priority.split(',')):
                    for loaded, view in ((ld, v) for ld in (False, True)
                                         for v in (bool(int(x)) for x in a.views.split(','))):
                        sched = f'fifo {rt}' if rt else 'normal'
                        row = (f'{rig:6s} {deployment:10s} {sched:8s} '
                               f'{"1 core" if loaded else "none":6s} {"yes" if view else "no":4s}')
                        try:
                            r, ct = run(rig, deployment, rt, loaded, spec, Path(tmp), view,
                                        a.device_impl)
                        except GraphError as exc:
                            print(f'{row} failed: '
                                  f'{str(exc).splitlines()[0]}', flush=True)
                            continue
                        print(f'{row} {result_columns(r, ct, rt, loaded)}', flush=True)
    print('Latency from each sample\'s start (the tick\'s deadline; the device\'s reading) to '
          'its command reaching the valve; "> 20 ms" counts the periods that would have '
          'tripped the default 20-period watchdog; ct: cyclictest at the same priority, run '
          'beside the episode (the machine\'s own wake-up latency at that load); late stage: '
          'fused only, the stage that made the most late periods late (and how many).')


if __name__ == '__main__':
    main()
