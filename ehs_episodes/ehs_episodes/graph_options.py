"""How a graph is deployed and which rig it drives, as one record. No rclpy.

The one source of these choices and their defaults: the graph launcher, the tuning sessions
and the CLI's flags all take them from here.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from enum import StrEnum

from ehs_common import topics
from ehs_common.parameters import ParameterError
from ehs_plant_sim.c_device import IMPLEMENTATIONS as DEVICE_IMPLEMENTATIONS
from ehs_plant_sim.options import CLOCK_MODES
from ehs_plant_sim.rig_effects import PROFILES
from ehs_rig.rig_protocol import BRIDGE_ADDRESS


class Deployment(StrEnum):
    """How the graph's nodes are put in processes (the units: ehs_episodes.processes.UNITS)."""

    SEPARATE = 'separate'  # one process per node (as ros2 run starts them)
    COMPOSED = 'composed'  # every node in one
    LOOP = 'loop'          # observer and controller in one, the rig and the recorder in their own
    RIG_LOOP = 'rig_loop'  # the rig, observer and controller in one, the recorder in its own
    # as rig_loop, the rig's loop thread calling the observer and the controller itself
    # (realtime only: no DDS hop in the loop)
    FUSED = 'fused'
    # as fused, each realtime sample in the compiled loop off the GIL (ehs_episodes.compiled;
    # the simulator's or the bridge's, realtime only)
    COMPILED = 'compiled'


class Rig(StrEnum):
    """What the graph drives."""

    SIM = 'sim'        # the simulator node
    BRIDGE = 'bridge'  # the hardware bridge to a device on the UDP protocol (a simulated
    #                    device process, or a rig's I/O box)


DEPLOYMENTS = tuple(d.value for d in Deployment)
RIGS = tuple(r.value for r in Rig)
BRIDGE_PORT = BRIDGE_ADDRESS[1]  # the bridge node's default port (in front of a device)


@dataclass(frozen=True)
class GraphOptions:
    """Where and how a graph's episodes run."""

    deployment: Deployment = Deployment.SEPARATE  # (its value, as a string, is taken too)
    rig: Rig = Rig.SIM
    clock_mode: str = CLOCK_MODES[0]  # sim only (a bridge is realtime)
    device: str = ''       # bridge: HOST:PORT of an external device ('' = a simulated one)
    key_file: str = ''     # bridge with an external device: the shared key
    bridge_port: int = 0   # bridge: UDP port it binds to (0: BRIDGE_PORT / any free one)
    rt_priority: int = 0   # SCHED_FIFO priority of the rig and loop processes (0: off)
    # rt_priority that the OS refuses: run at normal scheduling instead of refusing to start
    allow_normal_scheduling: bool = False
    rt_cpu: int = -1       # deployment compiled: the CPU its loop thread is pinned to (-1: any)
    params_file: str = ''  # a ros__parameters YAML loaded last (e.g. a rig's safety limits)
    plant: str = PROFILES[0]  # the simulated plant's profile, paper | rig (the twin's too)
    # the simulated plant's own file (the simulator node's, or the simulated device's behind a
    # bridge): a stand-in rig whose plant differs from the model the other nodes hold
    device_params_file: str = ''
    # the simulated device's clock runs this many ppm fast (negative: slow) of the host's
    device_clock_ppm: float = 0.0
    # the simulated device's protocol side: python, c (the C99 library of ehs_device), or
    # compiled (that library paced by compiled code: it ticks on time)
    device_impl: str = DEVICE_IMPLEMENTATIONS[0]

    def __post_init__(self) -> None:
        for name, kind in (('deployment', Deployment), ('rig', Rig)):
            try:  # (from JSON and the CLI they come as strings)
                object.__setattr__(self, name, kind(getattr(self, name)))
            except ValueError:
                raise ParameterError(f'{name} must be one of {", ".join(kind)}, got '
                                     f'{getattr(self, name)!r}') from None
        for name, value, choices in (('clock_mode', self.clock_mode, CLOCK_MODES),
                                     ('plant', self.plant, PROFILES)):
            if value not in choices:
                raise ParameterError(f'{name} must be one of {", ".join(choices)}, got '
                                     f'{value!r}')
        if self.plant != PROFILES[0] and self.device:
            raise ParameterError('a plant profile is for a simulated plant: an external device '
                                 'is a real one')
        if self.device and self.rig is not Rig.BRIDGE:
            raise ParameterError('a device needs rig bridge')
        if self.device_clock_ppm and (self.device or self.rig is not Rig.BRIDGE):
            raise ParameterError('device_clock_ppm is for the simulated device behind the '
                                 'bridge')
        if self.device_impl not in DEVICE_IMPLEMENTATIONS:
            raise ParameterError(f'device_impl must be one of {", ".join(DEVICE_IMPLEMENTATIONS)}'
                                 f', got {self.device_impl!r}')
        if self.device_impl != DEVICE_IMPLEMENTATIONS[0] and (self.device or
                                                              self.rig is not Rig.BRIDGE):
            raise ParameterError('device_impl is for the simulated device behind the bridge')
        if not abs(self.device_clock_ppm) <= 1e4:
            raise ParameterError(f'device_clock_ppm must be within +/-10000, got '
                                 f'{self.device_clock_ppm}')
        if self.device_params_file and self.device:
            raise ParameterError('device_params_file is for a simulated plant: an external '
                                 'device is a real one')
        if self.deployment is Deployment.FUSED and not self.realtime:
            raise ParameterError('deployment fused is a realtime loop: use clock_mode realtime '
                                 'or rig bridge')
        if self.deployment is Deployment.COMPILED and not self.realtime:
            raise ParameterError('deployment compiled runs realtime episodes: use clock_mode '
                                 'realtime or rig bridge')
        if self.rt_cpu != -1 and self.deployment is not Deployment.COMPILED:
            raise ParameterError('rt_cpu pins the compiled loop\'s thread: use deployment '
                                 'compiled')
        if not -1 <= self.rt_cpu < (os.cpu_count() or 1):
            raise ParameterError(f'rt_cpu must be -1 (any) or a CPU of this machine, 0 to '
                                 f'{(os.cpu_count() or 1) - 1}, got {self.rt_cpu}')
        if not 0 <= self.rt_priority <= 99:
            raise ParameterError(f'rt_priority must be 0 (off) to 99, got {self.rt_priority}')
        if not 0 <= self.bridge_port <= 65535:
            raise ParameterError(f'bridge_port must be 0 to 65535, got {self.bridge_port}')

    @property
    def realtime(self) -> bool:
        """The rig runs on the wall clock (the bridge always does)."""
        return self.rig is Rig.BRIDGE or self.clock_mode == 'realtime'

    @property
    def plant_node(self) -> str:
        """Name of the node on the rig side of the contract."""
        return topics.BRIDGE_NODE if self.rig is Rig.BRIDGE else topics.PLANT_NODE

    @property
    def ground_truth(self) -> bool:
        """Only a simulator knows the true states."""
        return self.rig is Rig.SIM

    def describe(self) -> str:
        """One phrase for progress lines: ``separate, simulator, lockstep``."""
        rig = ('bridge to ' + (self.device or 'a simulated device')) if self.rig is Rig.BRIDGE \
            else f'simulator ({self.plant} plant), {self.clock_mode}'
        return f'{self.deployment.value}, {rig}'
