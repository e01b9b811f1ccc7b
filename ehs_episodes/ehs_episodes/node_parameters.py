"""What each node of the graph declares, and what a ``ros__parameters`` file gives each node.

The graph's nodes load the shared Table 1 file, then a user's ``--params`` file, then the
episode's options (later wins). The twin builds the same core objects from the same records,
so it takes its values from here: one file, the same physics in both. A user's file is checked
before any node starts: a key that no node it addresses declares (a misspelled
``safety.*`` limit) is refused with its name, never left to pass as the default. No rclpy.
"""
from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ehs_common import topics
from ehs_common.parameter_files import (
    ParameterFileError,
    Sections,
    applies,
    dump_sections,
    read_parameter_file,
    record_for,
    values_for,
)
from ehs_common.parameters import PlantParameters, SimulationSettings
from ehs_controller.backstepping import Gains
from ehs_controller.options import ControllerOptions
from ehs_episodes.bag_io import RecorderOptions
from ehs_episodes.graph_options import GraphOptions
from ehs_observer.eso import EsoSettings
from ehs_observer.kalman import KalmanSettings
from ehs_observer.options import ObserverOptions
from ehs_plant_sim.options import PlantNodeOptions
from ehs_plant_sim.plant_file import plant_records
from ehs_plant_sim.rig_effects import PAPER, PROFILES, PlantProfile, RigEffects
from ehs_rig.options import BridgeOptions
from ehs_rig.safety import SafetyLimits

# node name -> the records it declares as parameters, each with its name prefix. A test
# compares these with the parameters that live nodes declare.
NODE_RECORDS: dict[str, tuple[tuple[type, str], ...]] = {
    topics.PLANT_NODE: ((PlantParameters, ''), (SimulationSettings, ''),
                        (SafetyLimits, 'safety.'), (PlantNodeOptions, ''), (PlantProfile, ''),
                        (RigEffects, '')),
    topics.BRIDGE_NODE: ((PlantParameters, ''), (SimulationSettings, ''),
                         (SafetyLimits, 'safety.'), (BridgeOptions, '')),
    topics.OBSERVER_NODE: ((PlantParameters, ''), (KalmanSettings, ''), (EsoSettings, 'eso.'),
                           (ObserverOptions, '')),
    topics.CONTROLLER_NODE: ((PlantParameters, ''), (Gains, ''), (ControllerOptions, '')),
    topics.RECORDER_NODE: ((RecorderOptions, ''),),
}
# Declared by rclpy itself on every node.
ROS_BUILTIN = frozenset({'use_sim_time', 'start_type_description_service'})
__all__ = ['ROS_BUILTIN', 'GraphRecords', 'ParameterFileError', 'Sections', 'applies',
           'check_sections', 'declared', 'dump_sections', 'load_checked', 'read_parameter_file',
           'record_for', 'simulated_plant_values', 'values_for']


def declared(node: str) -> dict[str, Any]:
    """Every parameter ``node`` declares, with its default value."""
    out: dict[str, Any] = {}
    for record, prefix in NODE_RECORDS[node]:
        for f in dataclasses.fields(record):
            out[prefix + f.name] = getattr(record(), f.name)
    return out


def check_sections(sections: Sections, namespace: str = '',
                   source: str = 'parameter file') -> Sections:
    """Sections with every key known to a node it addresses, ints given for real-valued
    parameters made floats (as a user means ``k1: 3000``); raises on anything else.

    Graph-agnostic: a section may address a node that this graph does not run (a file shared
    by the simulator and the bridge), but each key must be one that a node it addresses
    declares.
    """
    problems: list[str] = []
    out: Sections = []
    nodes = list(NODE_RECORDS)
    for section, values in sections:
        targets = [n for n in nodes if applies(section, n, namespace)]
        if not targets:
            problems.append(f'section {section!r} addresses none of the nodes '
                            f'({", ".join(nodes)}) under namespace {namespace or "/"!r}')
            continue
        known: dict[str, Any] = {}
        for n in targets:
            known.update(declared(n))
        fixed = {}
        for key, value in values.items():
            if key not in known and key not in ROS_BUILTIN:
                near = difflib.get_close_matches(key, list(known), n=1)
                problems.append(f'unknown parameter {key!r} in section {section!r}'
                                + (f' (did you mean {near[0]!r}?)' if near else ''))
                continue
            default = known.get(key)
            if isinstance(default, float) and isinstance(value, int) \
                    and not isinstance(value, bool):
                value = float(value)
            fixed[key] = value
        out.append((section, fixed))
    if problems:
        raise ParameterFileError(f'{source}: ' + '; '.join(problems))
    return out


def load_checked(path: str | Path, namespace: str = '') -> Sections:
    """:func:`read_parameter_file` and :func:`check_sections` in one."""
    return check_sections(read_parameter_file(path), namespace, source=f'parameter file {path}')


@dataclass(frozen=True)
class GraphRecords:
    """The records each node of a simulated graph holds (its own copy of Table 1 each)."""

    plant: PlantParameters = PlantParameters()
    simulation: SimulationSettings = SimulationSettings()
    effects: RigEffects = PAPER
    safety: SafetyLimits = SafetyLimits()
    observer_plant: PlantParameters = PlantParameters()
    kalman: KalmanSettings = KalmanSettings()
    eso: EsoSettings = EsoSettings()
    observer: ObserverOptions = ObserverOptions()
    controller_plant: PlantParameters = PlantParameters()
    controller: ControllerOptions = ControllerOptions()

    @classmethod
    def from_sections(cls, sections: Sections, namespace: str = '',
                      plant_profile: str = PROFILES[0]) -> GraphRecords:
        """What the simulator, the observer and the controller get from ``sections``; the
        simulator's settings start from ``plant_profile`` (a file's ``plant_profile`` wins)."""
        plant = values_for(sections, topics.PLANT_NODE, namespace)
        obs = values_for(sections, topics.OBSERVER_NODE, namespace)
        ctl = values_for(sections, topics.CONTROLLER_NODE, namespace)
        sim = plant_records(sections, namespace, plant_profile)
        return cls(
            plant=sim.plant, simulation=sim.simulation, effects=sim.effects,
            safety=record_for(SafetyLimits(), plant, 'safety.', topics.PLANT_NODE),
            observer_plant=record_for(PlantParameters(), obs, node=topics.OBSERVER_NODE),
            kalman=record_for(KalmanSettings(), obs, node=topics.OBSERVER_NODE),
            eso=record_for(EsoSettings(), obs, 'eso.', topics.OBSERVER_NODE),
            observer=record_for(ObserverOptions(), obs, node=topics.OBSERVER_NODE),
            controller_plant=record_for(PlantParameters(), ctl, node=topics.CONTROLLER_NODE),
            controller=record_for(ControllerOptions(), ctl, node=topics.CONTROLLER_NODE))

    @classmethod
    def from_file(cls, path: str | Path | None, namespace: str = '',
                  plant_profile: str = PROFILES[0]) -> GraphRecords:
        """From a user's parameter file ('' or None: the profile's defaults, Table 1)."""
        sections = load_checked(path, namespace) if path else []
        return cls.from_sections(sections, namespace, plant_profile)

    @classmethod
    def for_graph(cls, options: GraphOptions, namespace: str = '') -> GraphRecords:
        """What the nodes of a graph started with ``options`` hold (its file, its plant; the
        simulated plant's own file, if any, on top for the plant only)."""
        sections = load_checked(options.params_file, namespace) if options.params_file else []
        if options.device_params_file:
            sections = [*sections, (f'/**/{topics.PLANT_NODE}',
                                    simulated_plant_values(options, namespace))]
        return cls.from_sections(sections, namespace, options.plant)


def simulated_plant_values(options: GraphOptions, namespace: str = '') -> dict[str, Any]:
    """What the simulated plant takes from its own file (``device_params_file``), checked
    (a key no node declares is refused by name); empty without one."""
    if not options.device_params_file:
        return {}
    return values_for(load_checked(options.device_params_file, namespace), topics.PLANT_NODE,
                      namespace)
