"""What the commands share: the episode and graph options, default paths, progress."""
from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from ehs_common.metrics import EpisodeMetrics
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import BRIDGE_PORT, DEPLOYMENTS, RIGS, Deployment, GraphOptions, Rig
from ehs_observer.sources import MODES
from ehs_plant_sim.c_device import IMPLEMENTATIONS as DEVICE_IMPLEMENTATIONS
from ehs_plant_sim.options import CLOCK_MODES
from ehs_plant_sim.rig_effects import PROFILES

ESTIMATE_TRANSIENT_S = 0.5  # state errors are reported after this start-up transient

ROOT = Path(os.environ.get('EHS_ROOT', Path.cwd()))


def add_episode_options(p: argparse.ArgumentParser, d: EpisodeSpec | None = None) -> None:
    """The episode's flags, with ``d``'s values as defaults (EpisodeSpec's own if None)."""
    d = d or EpisodeSpec()  # the one source of the defaults
    p.add_argument('--gains', default=','.join(f'{k:g}' for k in dataclasses.astuple(d.gains)),
                   help='K1,K2,K3 (default %(default)s)')
    p.add_argument('--reference', default=d.reference,
                   help='step:F | square:LOW:HIGH:HZ | sine:MEAN:AMP:HZ | ramp:F0:F1:T | '
                   'chirp:MEAN:AMP:F0:F1:T | multisine:MEAN:AMP:F0:F1:N | prbs:MEAN:AMP:HOLD '
                   '[N, Hz, s] (default %(default)s)')
    p.add_argument('--duration', type=float, default=d.duration_s,
                   help='episode length [s] (default %(default)s)')
    p.add_argument('--period', type=float, default=d.period_s,
                   help='control period [s] (default %(default)s)')
    p.add_argument('--noise', choices=('on', 'off'), default='on' if d.noise else 'off',
                   help='sensor noise')
    p.add_argument('--seed', type=int, default=d.seed, help='noise seed')
    p.add_argument('--mode', choices=MODES, default=d.mode,
                   help='state source: sensors + differentiator, the Kalman observer, or the '
                   'extended-state observer (Kalman + lumped model error) (default %(default)s)')
    p.add_argument('--compensate', choices=('on', 'off'),
                   default='on' if d.compensate_disturbance else 'off',
                   help="eso: the law cancels the observer's lumped-error estimate (the "
                   "controller's compensate_disturbance; default %(default)s)")
    p.add_argument('--cutoff', type=float, default=d.derivative_cutoff_hz,
                   help='low-pass corner on the force derivative [Hz], 0 = off')


def episode_spec(a: argparse.Namespace) -> EpisodeSpec:
    return EpisodeSpec(gains=Gains.parse(a.gains), reference=a.reference, duration_s=a.duration,
                       period_s=a.period, noise=a.noise == 'on', seed=a.seed, mode=a.mode,
                       derivative_cutoff_hz=a.cutoff,
                       compensate_disturbance=a.compensate == 'on')


def format_metrics(m: EpisodeMetrics) -> str:
    """The figures a person reads after an episode."""
    return '\n'.join([
        f'  ITAE (eq 21)        {m.itae_n_s2:12.3f} N s^2',
        f'  IAE                 {m.iae_n_s:12.3f} N s',
        f'  rise time 10-90 %   {m.rise_time_s:12.4f} s',
        f'  overshoot           {m.overshoot_pct:12.3f} %',
        f'  steady-state error  {m.steady_state_error_n:12.3f} N',
        f'  samples             {m.samples:12d}   ({m.duration_s:g} s)'])


def default_bag(kind: str) -> Path:
    """A fresh bag or session path under bags/."""
    return ROOT / 'bags' / f'{kind}-{time.strftime("%Y%m%d-%H%M%S")}-{os.getpid()}'


def progress_printer(stream: TextIO = sys.stderr) -> Callable[[int, int, float, int, float], None]:
    """Progress on a terminal: iteration, best fitness, episodes per second, ETA."""
    tty = stream.isatty()
    state = {'last': 0.0}

    def show(iteration: int, iterations: int, best: float, new: int, wall: float) -> None:
        now = time.monotonic()
        last = iteration >= iterations
        if not tty and not last and now - state['last'] < 10.0:
            return
        state['last'] = now
        rate = new / wall if wall > 0 else 0.0
        eta = ''
        if new and iteration:
            eta = f'ETA {(iterations - iteration) * wall / iteration:6.0f} s'
        line = (f'iteration {iteration:4d}/{iterations}  best {best:12.4f}  '
                f'{rate:6.2f} episodes/s  {eta}')
        stream.write(('\r' + line) if tty else line + '\n')
        if tty and last:
            stream.write('\n')
        stream.flush()
    return show


def add_graph_options(p: argparse.ArgumentParser) -> None:
    """The graph's options."""
    g = GraphOptions()  # the one source of the defaults
    p.set_defaults(realtime_deployment=Deployment.COMPILED)
    default = (f'{Deployment.COMPILED.value} for realtime episodes and the bridge, else '
               f'{g.deployment.value}')
    p.add_argument('--deployment', choices=DEPLOYMENTS,
                   default=None, help='one process per node; all in one; observer + '
                   'controller in one; rig + observer + controller in one; fused: those three '
                   "with the rig's loop thread calling the other two (realtime; no DDS hop in "
                   'the loop); compiled: those three, each realtime sample in compiled code '
                   f'off the GIL (docs/live.md) (default {default})')
    p.add_argument('--composed', action='store_true', help='same as --deployment composed')
    p.add_argument('--plant', choices=PROFILES, default=g.plant,
                   help="the simulated plant: paper (eqs 1-5, Table 1) or rig (valve orifice "
                   "and spool, cavitation, relief, entrained air, leakage, friction, sensor "
                   "bandwidth, noise and ADC; docs/fidelity.md); --params overrides any value "
                   "(default %(default)s)")
    p.add_argument('--rig', choices=RIGS, default=g.rig,
                   help='the simulator node, or the hardware bridge (default %(default)s)')
    p.add_argument('--clock', choices=CLOCK_MODES, default=g.clock_mode,
                   help='simulator clock (the bridge is always realtime)')
    p.add_argument('--device', default='', help='bridge: HOST:PORT of the rig I/O box '
                   '(default: start a simulated device on loopback)')
    p.add_argument('--key-file', default='', help='bridge with --device: the shared HMAC key')
    p.add_argument('--bridge-port', type=int, default=0,
                   help="UDP port the bridge binds to (default with --device: the --params "
                   f"file's bind_port, else {BRIDGE_PORT}; else any free one), on its bind_host: "
                   '127.0.0.1 unless a --params file sets it')
    p.add_argument('--rt-priority', type=int, default=0,
                   help='SCHED_FIFO priority of the loop processes, 1..99 (default off; '
                   'deployment compiled: its loop thread alone)')
    p.add_argument('--allow-normal-scheduling', action='store_true',
                   help='with --rt-priority: if the OS refuses SCHED_FIFO, run at normal '
                   'priority (default: refuse to start, naming the fix)')
    p.add_argument('--cpu', dest='rt_cpu', type=int, default=g.rt_cpu,
                   help='deployment compiled: pin its loop thread to this CPU (default: any)')
    p.add_argument('--params', dest='params_file', default='',
                   help='a ros__parameters YAML for the nodes, loaded last (e.g. the rig\'s '
                   'safety.* limits)')
    p.add_argument('--device-params', dest='device_params_file', default='',
                   help='the simulated plant\'s own ros__parameters file (the simulator\'s, or '
                   'the simulated device\'s behind --rig bridge), on top of --params: a '
                   'stand-in rig whose plant differs from the model the other nodes hold')
    p.add_argument('--device-clock-ppm', type=float, default=g.device_clock_ppm,
                   help='--rig bridge with the simulated device: its clock runs this many ppm '
                   'fast (negative: slow) of the host\'s, as an I/O box\'s crystal may')
    p.add_argument('--device-impl', choices=DEVICE_IMPLEMENTATIONS, default=g.device_impl,
                   help='--rig bridge with the simulated device: its protocol side in python, '
                   'or c (the C99 library an I/O box links, ehs_device/; the plant answers '
                   'its hooks), or compiled (that library paced by compiled code, off the '
                   'GIL: it ticks on time; plain sensors only)')


def graph_options(a: argparse.Namespace) -> GraphOptions:
    clock = 'realtime' if a.rig == 'bridge' else a.clock
    return GraphOptions(deployment=_deployment(a, clock),
                        rig=Rig(a.rig),
                        clock_mode=clock, device=a.device, key_file=a.key_file,
                        bridge_port=a.bridge_port, rt_priority=a.rt_priority, rt_cpu=a.rt_cpu,
                        params_file=str(Path(a.params_file).resolve()) if a.params_file else '',
                        plant=a.plant, device_params_file=str(Path(a.device_params_file).resolve())
                        if a.device_params_file else '', device_clock_ppm=a.device_clock_ppm,
                        device_impl=a.device_impl,
                        allow_normal_scheduling=a.allow_normal_scheduling)


def _deployment(a: argparse.Namespace, clock: str) -> Deployment:
    """--deployment, --composed, or the default: the compiled loop for realtime episodes, the
    simulator's and the bridge's (a rig's PC runs more than the loop), one process per node
    otherwise."""
    if a.composed:
        return Deployment.COMPOSED
    if a.deployment is not None:
        return Deployment(a.deployment)
    if clock == 'realtime':  # (the bridge's always is)
        return Deployment(a.realtime_deployment)
    return GraphOptions().deployment


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) or SIGTERM; ``exit_code`` is the shell's 128 + signal number."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.exit_code = 128 + signum


_signals_seen: list[int] = []  # every SIGINT/SIGTERM this process has taken


def raise_interrupted(signum: int, _frame: object) -> None:
    _signals_seen.append(signum)
    raise Interrupted(signum)


def interrupted_inside(exc: BaseException) -> Interrupted | None:
    """The interruption that a binding turned into ``exc``, if a signal came: pybind11 (rclpy)
    reports an exception raised while it converts a call's argument as its own RuntimeError
    ("Unable to convert call argument"), so Ctrl-C at that instant arrives as that error."""
    if isinstance(exc, Interrupted):
        return exc
    return Interrupted(_signals_seen[-1]) if _signals_seen else None
