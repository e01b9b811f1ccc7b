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
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ehs_common import topics
from ehs_common.parameters import (
    ParameterError,
    PlantParameters,
    SimulationSettings,
    replace_validated,
)
from ehs_controller.backstepping import Gains
from ehs_controller.options import ControllerOptions
from ehs_episodes.bag_io import RecorderOptions
from ehs_episodes.graph_options import GraphOptions
from ehs_observer.kalman import KalmanSettings
from ehs_observer.options import ObserverOptions
from ehs_plant_sim.options import PlantNodeOptions
from ehs_plant_sim.rig_effects import (
    PAPER,
    PROFILES,
    PlantProfile,
    RigEffects,
    profile_defaults,
)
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
    topics.OBSERVER_NODE: ((PlantParameters, ''), (KalmanSettings, ''), (ObserverOptions, '')),
    topics.CONTROLLER_NODE: ((PlantParameters, ''), (Gains, ''), (ControllerOptions, '')),
    topics.RECORDER_NODE: ((RecorderOptions, ''),),
}
# Declared by rclpy itself on every node.
ROS_BUILTIN = frozenset({'use_sim_time', 'start_type_description_service'})


class ParameterFileError(ParameterError):
    """A parameter file that cannot be used; the message (one line) says where and why."""


Sections = list[tuple[str, dict[str, Any]]]  # (node pattern, flattened ros__parameters)


def declared(node: str) -> dict[str, Any]:
    """Every parameter ``node`` declares, with its default value."""
    out: dict[str, Any] = {}
    for record, prefix in NODE_RECORDS[node]:
        for f in dataclasses.fields(record):
            out[prefix + f.name] = getattr(record(), f.name)
    return out


def _flatten(values: dict, prefix: str = '') -> dict[str, Any]:
    # rcl reads nested mappings as dotted names: {safety: {force_limit_n: 1}} is
    # safety.force_limit_n.
    out: dict[str, Any] = {}
    for k, v in values.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f'{prefix}{k}.'))
        else:
            out[f'{prefix}{k}'] = v
    return out


class _RclLoader(yaml.SafeLoader):
    """YAML as rcl reads parameter files: ``1e9`` and ``0.5e9`` are numbers, not text.

    PyYAML follows YAML 1.1, whose floats need a dot and a signed exponent; rcl's parser
    takes anything strtod takes.
    """


_RclLoader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r'''^(?:[-+]?[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                   |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
                   |[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                   |[-+]?\.(?:inf|Inf|INF)
                   |\.(?:nan|NaN|NAN))$''', re.X),
    list('-+0123456789.'))


def read_parameter_file(path: str | Path) -> Sections:
    """The sections of a ``ros__parameters`` YAML file, in file order.

    Raises :class:`ParameterFileError` (one line) for a missing or unreadable file, invalid
    YAML, or a layout that is not ``NODE: {ros__parameters: {NAME: VALUE}}``.
    """
    p = Path(path)
    if not p.is_file():
        raise ParameterFileError(f'parameter file {p} does not exist')
    try:
        doc = yaml.load(p.read_text(), Loader=_RclLoader)  # a SafeLoader
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = getattr(exc, 'problem', None) or type(exc).__name__
        raise ParameterFileError(f'parameter file {p} is not valid YAML{where}: '
                                 f'{problem}') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterFileError(f'parameter file {p} cannot be read: {exc}') from None
    if not isinstance(doc, dict) or not doc:
        raise ParameterFileError(f'parameter file {p} must map node names to '
                                 f'{{ros__parameters: ...}}, e.g. "/**: {{ros__parameters: '
                                 f'{{period_s: 0.001}}}}"')
    sections: Sections = []
    for node, body in doc.items():
        if not isinstance(body, dict) or not isinstance(body.get('ros__parameters'), dict):
            raise ParameterFileError(f'parameter file {p}: section {node!r} has no '
                                     f'ros__parameters mapping')
        sections.append((str(node), _flatten(body['ros__parameters'])))
    return sections


def _pattern(section: str) -> re.Pattern[str]:
    """rcl's node-name matching: '/**' any number of tokens, '*' one token."""
    key = section if section.startswith('/') else '/' + section
    parts = []
    for token in key.strip('/').split('/'):
        if token == '**':
            parts.append('(?:/[^/]+)*')
        else:
            parts.append('/' + re.escape(token).replace(r'\*', '[^/]+'))
    return re.compile(''.join(parts) + '$')


def applies(section: str, node: str, namespace: str = '') -> bool:
    """Whether a file section addresses ``node`` under ``namespace``."""
    fqn = f'{namespace.rstrip("/")}/{node}' if namespace.strip('/') else f'/{node}'
    return bool(_pattern(section).match(fqn))


def values_for(sections: Sections, node: str, namespace: str = '') -> dict[str, Any]:
    """What ``node`` gets from the sections (later sections win)."""
    out: dict[str, Any] = {}
    for section, values in sections:
        if applies(section, node, namespace):
            out.update(values)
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


def dump_sections(sections: Sections) -> str:
    """The sections as a ``ros__parameters`` YAML file (what the nodes are given)."""
    return yaml.safe_dump({s: {'ros__parameters': v} for s, v in sections}, sort_keys=False)


def record_for(record: Any, values: dict[str, Any], prefix: str = '', node: str = '') -> Any:
    """``record`` with the fields that ``values`` set (names with ``prefix``), validated."""
    changes = {f.name: values[prefix + f.name] for f in dataclasses.fields(record)
               if prefix + f.name in values}
    try:
        return replace_validated(record, **changes)
    except ParameterError as exc:
        raise ParameterFileError(f'{node}: {exc}') from None


@dataclass(frozen=True)
class GraphRecords:
    """The records each node of a simulated graph holds (its own copy of Table 1 each)."""

    plant: PlantParameters = PlantParameters()
    simulation: SimulationSettings = SimulationSettings()
    effects: RigEffects = PAPER
    safety: SafetyLimits = SafetyLimits()
    observer_plant: PlantParameters = PlantParameters()
    kalman: KalmanSettings = KalmanSettings()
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
        name = record_for(PlantProfile(plant_profile), plant, node=topics.PLANT_NODE)
        sim_defaults, effect_defaults = profile_defaults(name.plant_profile)
        return cls(
            plant=record_for(PlantParameters(), plant, node=topics.PLANT_NODE),
            simulation=record_for(sim_defaults, plant, node=topics.PLANT_NODE),
            effects=record_for(effect_defaults, plant, node=topics.PLANT_NODE),
            safety=record_for(SafetyLimits(), plant, 'safety.', topics.PLANT_NODE),
            observer_plant=record_for(PlantParameters(), obs, node=topics.OBSERVER_NODE),
            kalman=record_for(KalmanSettings(), obs, node=topics.OBSERVER_NODE),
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
        """What the nodes of a graph started with ``options`` hold (its file, its plant)."""
        return cls.from_file(options.params_file, namespace, options.plant)
