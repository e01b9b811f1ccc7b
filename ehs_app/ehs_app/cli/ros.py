"""The ros2 CLI's everyday verbs for a live graph (the PyPI wheels lack ``ros2``):
``./ehs node list``, ``./ehs topic list|echo|hz``, ``./ehs param list|get|set|dump``."""
from __future__ import annotations

import argparse
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the three commands and their verbs (ros2's argument shapes)."""
    node = sub.add_parser('node', help='nodes of the running graph (like ros2 node)')
    verbs = node.add_subparsers(dest='verb', required=True)
    verbs.add_parser('list', help='every node discovered').set_defaults(func=cmd_node_list)

    topic = sub.add_parser('topic', help='topics of the running graph (like ros2 topic)')
    verbs = topic.add_subparsers(dest='verb', required=True)
    tl = verbs.add_parser('list', help='every topic discovered')
    tl.add_argument('-t', '--show-types', action='store_true', help='with their types')
    tl.set_defaults(func=cmd_topic_list)
    te = verbs.add_parser('echo', help="print a topic's messages")
    te.add_argument('topic')
    te.add_argument('--once', action='store_true', help='one message, then exit')
    te.add_argument('-n', '--count', type=int, default=0, help='this many, then exit (0: on)')
    te.add_argument('--timeout', type=float, default=10.0, help='give up after [s]')
    te.set_defaults(func=cmd_topic_echo)
    th = verbs.add_parser('hz', help="a topic's rate")
    th.add_argument('topic')
    th.add_argument('-w', '--window', type=int, default=1000, help='messages to average over')
    th.add_argument('--timeout', type=float, default=10.0, help='give up after [s]')
    th.set_defaults(func=cmd_topic_hz)

    param = sub.add_parser('param', help='parameters of a running node (like ros2 param)')
    verbs = param.add_subparsers(dest='verb', required=True)
    pl = verbs.add_parser('list', help="a node's parameter names")
    pl.add_argument('node')
    pl.set_defaults(func=cmd_param_list)
    pg = verbs.add_parser('get', help="a parameter's value")
    pg.add_argument('node')
    pg.add_argument('name')
    pg.set_defaults(func=cmd_param_get)
    ps = verbs.add_parser('set', help='set a parameter (refused with the node\'s reason)')
    ps.add_argument('node')
    ps.add_argument('name')
    ps.add_argument('value', help='YAML: 3000, 3000.0, true, a string')
    ps.set_defaults(func=cmd_param_set)
    pd = verbs.add_parser('dump', help="a node's parameters as a ros__parameters YAML")
    pd.add_argument('node')
    pd.set_defaults(func=cmd_param_dump)


def _tools():  # noqa: ANN202 (the module, imported when a verb runs: rclpy is slow to load)
    from ehs_app import ros_tools
    from ehs_episodes.graph import init_ros
    init_ros()
    return ros_tools


def _failed(exc: Exception) -> int:
    print(f'error: {exc}', file=sys.stderr)
    return 1


def cmd_node_list(a: argparse.Namespace) -> int:
    """Print each node's name."""
    for name in _tools().node_list():
        print(name)
    return 0


def cmd_topic_list(a: argparse.Namespace) -> int:
    """Print each topic (and its type with -t)."""
    for name, types in _tools().topic_list():
        print(f'{name} [{types}]' if a.show_types else name)
    return 0


def cmd_topic_echo(a: argparse.Namespace) -> int:
    """Print messages as YAML-ish text, separated by ``---`` like ros2 topic echo."""
    t = _tools()
    count = 1 if a.once else a.count or 10**12
    try:
        t.topic_echo(a.topic, count, lambda m: print(t.message_to_yaml(m) + '---', flush=True),
                     a.timeout if count < 10**12 else 10**9)
    except t.ToolError as exc:
        return _failed(exc)
    return 0


def cmd_topic_hz(a: argparse.Namespace) -> int:
    """Print the measured rate."""
    t = _tools()
    try:
        hz, n = t.topic_hz(a.topic, a.window, a.timeout)
    except t.ToolError as exc:
        return _failed(exc)
    print(f'average rate: {hz:.3f} Hz over {n} messages')
    return 0


def cmd_param_list(a: argparse.Namespace) -> int:
    """Print the parameter names."""
    t = _tools()
    try:
        names = t.param_list(a.node)
    except t.ToolError as exc:
        return _failed(exc)
    for n in names:
        print(f'  {n}')
    return 0


def cmd_param_get(a: argparse.Namespace) -> int:
    """Print one value."""
    t = _tools()
    try:
        value = t.param_get(a.node, [a.name])[a.name]
    except t.ToolError as exc:
        return _failed(exc)
    print(f'{type(value).__name__} value is: {value}')
    return 0


def cmd_param_set(a: argparse.Namespace) -> int:
    """Set one value; a refusal prints the node's reason and exits 1."""
    t = _tools()
    try:
        t.param_set(a.node, {a.name: t.parse_value(a.value)})
    except t.ToolError as exc:
        return _failed(exc)
    print('Set parameter successful')
    return 0


def cmd_param_dump(a: argparse.Namespace) -> int:
    """Print the node's parameters as a parameter file."""
    t = _tools()
    try:
        print(t.param_dump(a.node), end='')
    except t.ToolError as exc:
        return _failed(exc)
    return 0
