"""Nodes of the graph composed into one process under the events executor (same topics, bags).

DDS still carries every message, but between nodes of one process a round trip costs ~30 us
instead of ~500 us between processes. ``composed_graph`` holds every node (the lockstep loop
runs several times faster); ``loop_graph`` holds the observer and the controller only, so the
rig (simulator or bridge, with the safety supervisor) and the recorder stay processes of their
own: two process hops per sample instead of three. ``sim_loop`` and ``bridge_loop`` hold the
rig, the observer and the controller: no process hop in the realtime loop, the recorder apart.
``sim_fused`` and ``bridge_fused`` hold the same three, fused (the ros2_control pattern): the
rig's loop thread calls the observer's and the controller's steps itself for each sample, the
valve gets its command, and only then do the sample's topics go out; no DDS hop in the loop.
"""
from __future__ import annotations

import sys
import time
from typing import Any

from ehs_interfaces.msg import Measurement, ValveCommand
from rclpy.node import Node
from rclpy.publisher import Publisher

from ehs_common.ros_shell import run_nodes
from ehs_controller.controller_node import ControllerNode
from ehs_episodes.recorder_node import RecorderNode
from ehs_observer.observer_node import ObserverNode
from ehs_plant_sim.plant_node import PlantNode
from ehs_rig.bridge_node import BridgeNode
from ehs_rig.rig_node import RigNode
from ehs_rig.safety import BRIDGE_STAGES, SIM_STAGES


def main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_pso_tuner composed_graph``."""
    sys.exit(run_nodes([PlantNode, ObserverNode, ControllerNode, RecorderNode], args))


def loop_main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_pso_tuner loop_graph`` (observer + controller)."""
    sys.exit(run_nodes([ObserverNode, ControllerNode], args))


def sim_loop_main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_pso_tuner sim_loop`` (simulator + observer + controller)."""
    sys.exit(run_nodes([PlantNode, ObserverNode, ControllerNode], args))


def bridge_loop_main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_pso_tuner bridge_loop`` (bridge + observer + controller)."""
    sys.exit(run_nodes([BridgeNode, ObserverNode, ControllerNode], args))


class _Fused:
    """The observer and the controller nodes' steps, called by the rig's loop thread."""

    def __init__(self, observer: ObserverNode, controller: ControllerNode) -> None:
        self.observer = observer
        self.controller = controller

    def step(self, m: Measurement, marks: list[float]) -> ValveCommand:
        state = self.observer.observe(m)
        marks.append(time.monotonic())
        cmd = self.controller.control(state)
        marks.append(time.monotonic())
        self.observer.heard(cmd.sample, cmd.voltage_v)  # the Kalman observer's input
        return cmd

    def pending(self) -> list[tuple[Publisher, Any]]:
        return [*self.observer.pending(), *self.controller.pending()]


# How long a thread may hold the GIL while another waits for it [s]: Python's 5 ms default
# would be a late period whenever the executor thread runs a callback as the loop wakes up.
FUSED_SWITCH_INTERVAL_S = 2e-4


def _fuse(nodes: list[Node]) -> None:
    sys.setswitchinterval(FUSED_SWITCH_INTERVAL_S)
    rig, observer, controller = nodes
    assert isinstance(rig, RigNode) and isinstance(observer, ObserverNode) \
        and isinstance(controller, ControllerNode)
    observer.loop_lock = controller.loop_lock = rig.loop_lock
    rig.fuse(_Fused(observer, controller),
             BRIDGE_STAGES if isinstance(rig, BridgeNode) else SIM_STAGES)


def _fused_nodes(rig: Any) -> list[Any]:
    return [rig, lambda: ObserverNode(fused=True), lambda: ControllerNode(fused=True)]


def sim_fused_main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_episodes sim_fused`` (simulator, realtime, fused loop)."""
    sys.exit(run_nodes(_fused_nodes(PlantNode), args, wire=_fuse))


def bridge_fused_main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_episodes bridge_fused`` (bridge, fused loop)."""
    sys.exit(run_nodes(_fused_nodes(BridgeNode), args, wire=_fuse))
