"""What a simulated plant takes from a ``ros__parameters`` file: its parameters, simulation
settings and rig effects, starting from a profile. No rclpy.

The one reading of a plant's records: the graph's records (:mod:`ehs_episodes.node_parameters`)
and the simulated device (``sim_device --params``: a stand-in rig whose plant differs from the
model the nodes hold) both build their plant here.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from ehs_common import topics
from ehs_common.parameter_files import Sections, read_parameter_file, record_for, values_for
from ehs_common.parameters import PlantParameters, SimulationSettings
from ehs_plant_sim.rig_effects import PROFILES, PlantProfile, RigEffects, profile_defaults


class PlantRecords(NamedTuple):
    """The three records a :class:`~ehs_plant_sim.simulator.PlantSimulator` is built from."""

    plant: PlantParameters
    simulation: SimulationSettings
    effects: RigEffects


def plant_records(sections: Sections, namespace: str = '',
                  plant_profile: str = PROFILES[0]) -> PlantRecords:
    """The simulator node's records from ``sections``; its settings start from
    ``plant_profile`` (a file's ``plant_profile`` wins). Raises ParameterFileError."""
    node = topics.PLANT_NODE
    values = values_for(sections, node, namespace)
    name = record_for(PlantProfile(plant_profile), values, node=node)
    sim_defaults, effect_defaults = profile_defaults(name.plant_profile)
    return PlantRecords(record_for(PlantParameters(), values, node=node),
                        record_for(sim_defaults, values, node=node),
                        record_for(effect_defaults, values, node=node))


def plant_records_from_file(path: str | Path | None,
                            plant_profile: str = PROFILES[0]) -> PlantRecords:
    """:func:`plant_records` of a file (None or '': the profile's defaults)."""
    return plant_records(read_parameter_file(path) if path else [], '', plant_profile)
