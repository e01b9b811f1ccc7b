"""``ros__parameters`` YAML files as rcl reads them: sections, node-name patterns, records.

What any process needs to read a parameter file without rclpy: the nodes' loader in
:mod:`ehs_episodes.node_parameters` (which checks keys against what the nodes declare) and
the simulated device (its own plant file) both read through here.
"""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

import yaml

from ehs_common.parameters import ParameterError, replace_validated


class ParameterFileError(ParameterError):
    """A parameter file that cannot be used; the message (one line) says where and why."""


Sections = list[tuple[str, dict[str, Any]]]  # (node pattern, flattened ros__parameters)


def _flatten(values: dict[str, Any], prefix: str = '') -> dict[str, Any]:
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
