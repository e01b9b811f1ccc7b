"""Parameter files: read as rcl reads them, checked against what each node declares, refused in
one line; and the declared sets are those of the live nodes."""
from __future__ import annotations

from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context

from ehs_common import topics
from ehs_controller.controller_node import ControllerNode
from ehs_episodes.node_parameters import (
    NODE_RECORDS,
    ROS_BUILTIN,
    GraphRecords,
    ParameterFileError,
    applies,
    declared,
    load_checked,
    read_parameter_file,
    values_for,
)
from ehs_episodes.recorder_node import RecorderNode
from ehs_observer.observer_node import ObserverNode
from ehs_plant_sim.plant_node import PlantNode


def _file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / 'p.yaml'
    path.write_text(text)
    return path


@pytest.mark.parametrize('section, node, namespace, expected', [
    ('/**', 'plant_sim', '', True),
    ('/**', 'plant_sim', '/rig1', True),
    ('/**/plant_sim', 'plant_sim', '/a/b', True),
    ('/**/plant_sim', 'observer', '', False),
    ('plant_sim', 'plant_sim', '', True),
    ('plant_sim', 'plant_sim', '/rig1', False),
    ('/rig1/plant_sim', 'plant_sim', '/rig1', True),
    ('/rig1/plant_sim', 'plant_sim', '/rig2', False),
    ('/*/controller', 'controller', '/rig1', True),
    ('/*/controller', 'controller', '', False),
])
def test_sections_address_nodes_as_rcl_matches_them(section, node, namespace, expected) -> None:
    assert applies(section, node, namespace) is expected


def test_numbers_nesting_and_later_sections_as_rcl_reads_them(tmp_path: Path) -> None:
    # (7 kg, not Table 1's 5 kg: a node that ignored the file would still pass on a default)
    path = _file(tmp_path, '/**:\n  ros__parameters:\n    bulk_modulus_pa: 0.5e9\n'
                 '    piston_mass_kg: 7\n    safety:\n      force_limit_n: 3000\n'
                 '/**/plant_sim:\n  ros__parameters:\n    piston_mass_kg: 6.5\n')
    sections = load_checked(path)
    plant = values_for(sections, 'plant_sim')
    assert plant == {'bulk_modulus_pa': 5e8, 'piston_mass_kg': 6.5,
                     'safety.force_limit_n': 3000.0}
    assert all(isinstance(v, float) for v in plant.values())  # ints made floats
    assert values_for(sections, 'observer')['piston_mass_kg'] == 7.0
    records = GraphRecords.from_sections(sections)
    assert records.plant.piston_mass_kg == 6.5 and records.safety.force_limit_n == 3000.0
    for held in (records.observer_plant, records.controller_plant):
        assert (held.piston_mass_kg, held.bulk_modulus_pa) == (7.0, 5e8)


@pytest.mark.parametrize('text, message', [
    ('/**:\n  ros__parameters:\n    safety.force_limt_n: 100.0\n',
     r"unknown parameter 'safety.force_limt_n' in section '/\*\*' \(did you mean "
     r"'safety.force_limit_n'\?\)"),
    ('/**/observer:\n  ros__parameters:\n    key_file: x\n',
     r"unknown parameter 'key_file' in section '/\*\*/observer'"),
    ('/**/nobody:\n  ros__parameters:\n    k1: 1.0\n', r"addresses none of the nodes"),
    ('/**:\n  ros__parameters:\n   a: [\n', r'not valid YAML at line 4'),
    ('- 1\n- 2\n', r'must map node names'),
    ('/**:\n  k1: 2.0\n', r"section '/\*\*' has no ros__parameters"),
    ('/**/plant_sim:\n  ros__parameters:\n    piston_mass_kg: -5.0\n',
     r'plant_sim: piston_mass_kg must be > 0'),
])
def test_a_bad_file_is_refused_in_one_line_naming_what(tmp_path: Path, text: str,
                                                       message: str) -> None:
    with pytest.raises(ParameterFileError, match=message) as err:
        GraphRecords.from_file(_file(tmp_path, text))
    assert '\n' not in str(err.value)


def test_a_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ParameterFileError, match='does not exist'):
        read_parameter_file(tmp_path / 'none.yaml')


def test_the_shared_file_passes_its_own_check() -> None:
    root = Path(__file__).resolve().parents[1]
    sections = load_checked(root / 'ehs_plant_sim' / 'config' / 'ehs_params.yaml')
    assert GraphRecords.from_sections(sections) == GraphRecords()


@pytest.mark.node
def test_the_declared_parameters_are_those_of_the_live_nodes() -> None:
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        for cls, name in ((PlantNode, topics.PLANT_NODE), (ObserverNode, topics.OBSERVER_NODE),
                          (ControllerNode, topics.CONTROLLER_NODE),
                          (RecorderNode, topics.RECORDER_NODE)):
            node = cls(context=ctx, namespace='/declared')
            try:
                live = set(node._parameters) - ROS_BUILTIN
            finally:
                node.destroy_node()
            assert live == set(declared(name)), name
        assert topics.BRIDGE_NODE in NODE_RECORDS  # checked in test_bridge.py
    finally:
        rclpy.try_shutdown(context=ctx)
