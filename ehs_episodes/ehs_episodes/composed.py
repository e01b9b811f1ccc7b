"""Nodes of the graph composed into one process under the events executor (same topics, bags).

DDS still carries every message, but between nodes of one process a round trip costs ~30 us
instead of ~500 us between processes. ``composed_graph`` holds every node (the lockstep loop
runs several times faster); ``loop_graph`` holds the observer and the controller only, so the
rig (simulator or bridge, with the safety supervisor) and the recorder stay processes of their
own: two process hops per sample instead of three. ``sim_loop`` and ``bridge_loop`` hold the
rig, the observer and the controller: no process hop in the realtime loop, the recorder apart.
"""
from __future__ import annotations

import sys

from ehs_common.ros_shell import run_nodes
from ehs_controller.controller_node import ControllerNode
from ehs_episodes.recorder_node import RecorderNode
from ehs_observer.observer_node import ObserverNode
from ehs_plant_sim.plant_node import PlantNode
from ehs_rig.bridge_node import BridgeNode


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
