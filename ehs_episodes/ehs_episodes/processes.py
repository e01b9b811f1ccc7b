"""The node processes of one graph instance: which units a deployment starts, their
parameter files, their scheduling, their logs, and stopping them.

A unit is one process: a node (``ros2 run`` style) or several nodes composed in one
(:data:`UNITS`). Either way the same node classes, topics and bags. Each is its executable's
entry point in a fork of a server that has imported them all (:mod:`.forked`: no 0.6-1.0 s
of imports a node), or the executable itself (``EHS_FORKSERVER=0``). The rig is the simulator
(``lockstep`` or ``realtime``) or the hardware bridge in front of a device on the UDP
protocol (a simulated device process, or an external one).
"""
from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import yaml
from ament_index_python.packages import get_package_prefix, get_package_share_directory

from ehs_common import topics
from ehs_common.outcomes import EpisodeEnd
from ehs_common.scheduling import fifo_refusal
from ehs_episodes import forked
from ehs_episodes.dds_shm import clean_dead_segments
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import Deployment, GraphOptions, Rig
from ehs_episodes.node_parameters import dump_sections, load_checked, simulated_plant_values
from ehs_plant_sim.rig_effects import profile_parameters

RIG_UNIT = '{rig}'      # the rig's own node: the simulator or the bridge
COMPOSED_UNIT = 'composed_graph'
# Each deployment's units, in the order they start: (unit name, package, executable), the
# rig's name and executable filled in per rig.
UNITS: dict[Deployment, tuple[tuple[str, str, str], ...]] = {
    Deployment.SEPARATE: ((RIG_UNIT, '', ''),
                          (topics.OBSERVER_NODE, 'ehs_observer', 'observer'),
                          (topics.CONTROLLER_NODE, 'ehs_controller', 'controller'),
                          (topics.RECORDER_NODE, 'ehs_episodes', 'recorder')),
    Deployment.COMPOSED: ((COMPOSED_UNIT, 'ehs_episodes', 'composed_graph'),),
    Deployment.LOOP: ((RIG_UNIT, '', ''),
                      (topics.RECORDER_NODE, 'ehs_episodes', 'recorder'),
                      ('loop_graph', 'ehs_episodes', 'loop_graph')),
    Deployment.RIG_LOOP: (('rig_loop', 'ehs_episodes', '{rig}_loop'),
                          (topics.RECORDER_NODE, 'ehs_episodes', 'recorder')),
    Deployment.FUSED: (('fused', 'ehs_episodes', '{rig}_fused'),
                       (topics.RECORDER_NODE, 'ehs_episodes', 'recorder')),
    Deployment.COMPILED: (('compiled', 'ehs_episodes', '{rig}_compiled'),
                          (topics.RECORDER_NODE, 'ehs_episodes', 'recorder')),
}
RIG_NODES = {Rig.SIM: (topics.PLANT_NODE, 'ehs_plant_sim', 'plant_sim'),
             Rig.BRIDGE: (topics.BRIDGE_NODE, 'ehs_rig', 'rig_bridge')}


def units(deployment: Deployment, rig: Rig) -> dict[str, tuple[str, str]]:
    """{unit name: (package, executable)} of ``deployment`` on ``rig``, in start order."""
    out = {}
    for name, package, exe in UNITS[deployment]:
        if name == RIG_UNIT:
            name, package, exe = RIG_NODES[rig]
        out[name] = (package, exe.format(rig=rig.value))
    return out


class GraphError(RuntimeError):
    """The graph could not run the episode; the message names the node or link at fault.

    ``end``: the rig ended the episode (its code; ``end.candidate_caused`` says whether the
    gains did it); None when the graph itself failed (a node died, a service timed out).
    ``fault_latched``: the rig refuses to go on until an operator clears its safety fault.
    ``bag_complete``: for an episode the rig ended, whether its bag holds every sample that
    went out on every per-sample topic (False: a node stopped answering); None otherwise.
    """

    def __init__(self, message: str, end: EpisodeEnd | None = None,
                 fault_latched: bool = False, bag_complete: bool | None = None) -> None:
        super().__init__(message)
        self.end = end
        self.fault_latched = fault_latched
        self.bag_complete = bag_complete


class RealtimeRightsError(GraphError):
    """``rt_priority`` asked for SCHED_FIFO and the OS refuses it to this user."""


def executable(package: str, name: str) -> str:
    """Path of a node executable through the ament index, as ``ros2 run`` finds it."""
    path = Path(get_package_prefix(package)) / 'lib' / package / name
    if not os.access(path, os.X_OK):
        raise GraphError(f'no executable {name} in package {package} ({path})')
    return str(path)


def shared_params_file() -> str:
    """The Table 1 parameter file every node loads."""
    return str(Path(get_package_share_directory('ehs_plant_sim')) / 'config' / 'ehs_params.yaml')


def episode_params(spec: EpisodeSpec, plant_node: str = topics.PLANT_NODE) -> dict:
    """``ros__parameters`` for the graph's nodes that carry this episode's options."""
    out = {'/**': {'ros__parameters': {'period_s': spec.period_s}}}
    for node, values in spec.node_parameters(plant_node).items():
        out[f'/**/{node}'] = {'ros__parameters': dict(values)}
    return out


# Ports the kernel never hands out by itself (above Linux's default ephemeral range,
# /proc/sys/net/ipv4/ip_local_port_range), split into one slice per ROS domain: a port chosen
# here and released before its process binds it (a bridge about to start, or to be resumed
# after a kill) cannot be taken meanwhile by any socket's automatic port, nor by a graph of
# another domain choosing its own (two test workers, two sessions side by side).
UNCLAIMED_PORTS = (61000, 65536)
DOMAINS = 233  # ROS_DOMAIN_ID 0-232 (Fast DDS's own limit on Linux)
PORTS_PER_DOMAIN = (UNCLAIMED_PORTS[1] - UNCLAIMED_PORTS[0]) // DOMAINS
_handed_out = itertools.count()


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nobody uses now, from this ROS domain's slice of the
    ports the kernel never picks itself; successive calls go round the slice."""
    import socket
    domain = int(os.environ.get('ROS_DOMAIN_ID') or 0) % DOMAINS
    first = UNCLAIMED_PORTS[0] + domain * PORTS_PER_DOMAIN
    for _ in range(PORTS_PER_DOMAIN):
        port = first + next(_handed_out) % PORTS_PER_DOMAIN
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(('127.0.0.1', port))
            except OSError:
                continue  # in use: the next one
            return port
    raise OSError(f'no free UDP port in {first}-{first + PORTS_PER_DOMAIN - 1} '
                  f'(ROS domain {domain}\'s slice)')


def check_realtime_rights(options: GraphOptions) -> None:
    """Refuse, before any process starts, an ``rt_priority`` the OS will not grant (unless
    ``allow_normal_scheduling``): a loop that silently ran at normal priority would miss
    deadlines that the user believes are guarded."""
    prio = options.rt_priority
    if prio and not options.allow_normal_scheduling and (why := fifo_refusal(prio)):
        raise RealtimeRightsError(
            f'SCHED_FIFO priority {prio} refused by the OS ({why}): give this user realtime '
            f'rights (docs/live.md, "Realtime rights"), or pass --allow-normal-scheduling to '
            f'run the loop at normal priority')


class GraphProcesses:
    """The node processes of one graph instance, deployed and wired as ``options`` say.

    ``rig='bridge'`` starts the hardware bridge and, unless ``device`` (HOST:PORT of a rig's
    I/O box, with its ``key_file``) is given, a simulated device process behind it (loopback
    UDP, a fresh key in the log directory); ``clock_mode`` applies to the simulator.
    ``params`` adds ``ros__parameters`` per node name; ``device_args`` go to ``sim_device``.
    Options may also be given one by one: ``GraphProcesses(namespace='/a', rig='bridge')``.
    """

    def __init__(self, namespace: str = '', options: GraphOptions | None = None, *,
                 params: dict[str, dict] | None = None, device_args: list[str] | None = None,
                 **graph: str | int) -> None:
        self.namespace = namespace
        self.options = replace(options or GraphOptions(), **graph)  # type: ignore[arg-type]
        self.params = params or {}
        self.device_args = device_args or []
        self.procs: dict[str, subprocess.Popen[bytes] | forked.ForkedProcess] = {}
        self._argv: dict[str, list[str]] = {}
        self.log_dir = Path(tempfile.mkdtemp(prefix='ehs-graph-'))

    @property
    def rig(self) -> Rig:
        """The simulator or the bridge."""
        return self.options.rig

    @property
    def device(self) -> str:
        """HOST:PORT of an external device ('' = a simulated one or none)."""
        return self.options.device

    @property
    def plant_node(self) -> str:
        """Name of the node on the rig side of the contract."""
        return self.options.plant_node

    @property
    def realtime(self) -> bool:
        """The rig runs on the wall clock (the bridge always does)."""
        return self.options.realtime

    @property
    def ground_truth(self) -> bool:
        """Only a simulator knows the true states."""
        return self.options.ground_truth

    def start(self, spec: EpisodeSpec) -> None:
        """Start every unit of the deployment with the shared parameter file, the user's
        file (checked first) and this episode's options."""
        if self.rig is Rig.BRIDGE and self.options.deployment is Deployment.COMPOSED:
            raise GraphError('the bridge runs as its own process: use deployment separate or loop')
        check_realtime_rights(self.options)
        clean_dead_segments()
        ros_args = ['--ros-args', '--params-file', shared_params_file()]
        if self.options.params_file:
            # Checked before any process starts (a misspelled key is refused by name), and
            # handed to the nodes as checked: ints for real-valued parameters made floats.
            user_file = self.log_dir / 'user_params.yaml'
            user_file.write_text(dump_sections(load_checked(self.options.params_file,
                                                            self.namespace)))
            ros_args += ['--params-file', str(user_file)]
        params = self.log_dir / 'episode_params.yaml'
        params.write_text(yaml.safe_dump(self._node_values(spec)))
        ros_args += ['--params-file', str(params), '--log-level', 'warn']
        if self.namespace:
            ros_args += ['-r', f'__ns:={self.namespace}']
        for name, (pkg, exe) in units(self.options.deployment, self.rig).items():
            self._spawn(name, [executable(pkg, exe), *ros_args])

    def _node_values(self, spec: EpisodeSpec) -> dict[str, dict]:
        """``ros__parameters`` per node: the episode's options, the rig's link or plant,
        the observer's command input, then :attr:`params`."""
        values = episode_params(spec, self.plant_node)
        plant = values[f'/**/{self.plant_node}']['ros__parameters']
        if self.rig is Rig.BRIDGE:
            plant.update(self._external_device() if self.device else self._start_device(spec))
        else:
            plant['clock_mode'] = self.options.clock_mode
            plant.update(profile_parameters(self.options.plant))
            # the stand-in rig's own plant, on top
            plant.update(simulated_plant_values(self.options, self.namespace))
        if self.realtime:
            # The observer takes the voltage the rig reports its valve held, never waits.
            values[f'/**/{topics.OBSERVER_NODE}']['ros__parameters']['command_input'] = 'applied'
        for node, extra in self.params.items():
            values.setdefault(f'/**/{node}', {'ros__parameters': {}})['ros__parameters'].update(
                extra)
        return values

    def _spawn(self, name: str, argv: list[str]) -> None:
        env = dict(os.environ)
        if name == topics.RECORDER_NODE:
            # Off a realtime loop's critical path. Under normal scheduling: yield the CPU to it.
            # Not in lockstep (the loop waits for no one, and a recorder starved behind it
            # loses its whole backlog when it dies: 700 ms of samples, with a core busy). Under
            # SCHED_FIFO: one priority below the loop, so that the machine's other load cannot
            # starve it either (two busy processes left a normal-priority recorder 124 ms
            # behind the loop, all of it lost when it was killed).
            if self.realtime and not self.options.rt_priority:
                env['EHS_NICE'] = '10'
            elif self.options.rt_priority:
                env['EHS_RT_PRIORITY'] = str(max(1, self.options.rt_priority - 1))
        elif self.options.rt_priority and name != COMPOSED_UNIT:
            env['EHS_RT_PRIORITY'] = str(self.options.rt_priority)
        if self.options.rt_cpu >= 0 and name != topics.RECORDER_NODE:
            env['EHS_RT_CPU'] = str(self.options.rt_cpu)
        self._argv[name] = argv
        if forked.available():  # the same executable's entry point, without its imports
            self.procs[name] = forked.ForkedProcess(argv, env, str(self.log_dir / f'{name}.log'))
            return
        log = open(self.log_dir / f'{name}.log', 'ab')  # noqa: SIM115 (kept for the process)
        self.procs[name] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                            start_new_session=True, env=env,
                                            preexec_fn=forked.die_with_parent)

    def respawn(self, name: str) -> None:
        """Start process ``name`` again, as it was started (after it died)."""
        old = self.procs[name]
        if old.poll() is None:
            raise GraphError(f'{name} is still running (pid {old.pid})')
        self._spawn(name, self._argv[name])

    def _external_device(self) -> dict:
        host, _, port = self.device.rpartition(':')
        if not (host and port.isdigit() and self.options.key_file):
            raise GraphError(f'device must be HOST:PORT with a key file, got {self.device!r}')
        # The port: --bridge-port, else the user's file's bind_port, else the node's default
        # (BRIDGE_PORT): a rig file's value is not overridden by a default.
        return {'key_file': self.options.key_file, 'device_host': host, 'device_port': int(port),
                **({'bind_port': self.options.bridge_port} if self.options.bridge_port else {})}

    def _start_device(self, spec: EpisodeSpec) -> dict:
        """The simulated rig behind the bridge; returns the bridge's link parameters."""
        key = self.log_dir / 'rig.key'
        key.write_bytes(os.urandom(24).hex().encode())
        key.chmod(0o600)
        bridge_port, device_port = self.options.bridge_port or free_udp_port(), free_udp_port()
        simulated_plant_values(self.options, self.namespace)  # refused before the device starts
        self._spawn('sim_device', [
            executable('ehs_plant_sim', 'sim_device'), '--key-file', str(key),
            '--bind', f'127.0.0.1:{device_port}', '--bridge', f'127.0.0.1:{bridge_port}',
            '--seed', str(spec.seed), '--noise' if spec.noise else '--no-noise',
            '--period-ms', repr(spec.period_s * 1e3), '--plant', self.options.plant,
            '--clock-ppm', repr(self.options.device_clock_ppm),
            '--impl', self.options.device_impl,
            *(['--params', self.options.device_params_file]
              if self.options.device_params_file else []),
            *self.device_args])
        return {'key_file': str(key), 'bind_port': bridge_port, 'device_port': device_port}

    def dead(self) -> dict[str, int]:
        """Processes that have exited, with their return codes."""
        return {n: code for n, p in self.procs.items() if (code := p.poll()) is not None}

    def log_tail(self, name: str, lines: int = 8) -> str:
        """The end of a process's output, for error messages."""
        path = self.log_dir / f'{name}.log'
        return '\n'.join(path.read_text(errors='replace').splitlines()[-lines:]) if path.exists() \
            else ''

    def stop(self, timeout_s: float = 5.0, ok: bool = True) -> None:
        """SIGINT every process, then SIGKILL what is left after ``timeout_s``.

        The log directory goes with them when ``ok`` (the caller's work went well) and every
        process had run to the stop and ended by it; else it is kept and its path printed
        (stderr), for the one who must find out what happened."""
        died = self.dead()  # before the stop: these ended on their own
        for p in self.procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        killed = []
        for name, p in self.procs.items():
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
                killed.append(name)
        clean_dead_segments()  # of those that had to be killed, and of any before them
        if ok and not died and not killed:
            shutil.rmtree(self.log_dir, ignore_errors=True)
        elif self.log_dir.exists():
            why = (f'{", ".join(died)} exited by itself' if died else
                   f'{", ".join(killed)} had to be killed' if killed else 'the run failed')
            print(f'graph logs kept ({why}): {self.log_dir}', file=sys.stderr)
