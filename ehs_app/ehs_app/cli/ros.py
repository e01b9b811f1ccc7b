"""The ros2 CLI's everyday verbs for a live graph (the PyPI wheels lack ``ros2``):
``./ehs node list``, ``./ehs topic list|echo|hz``, ``./ehs param list|get|set|dump``."""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any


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


def _verb(body: Callable[[Any, argparse.Namespace], None]) -> Callable[[argparse.Namespace],
                                                                       int]:
    """A command: rclpy up, the body run with the tools module, a ToolError one line, exit 1."""
    def run(a: argparse.Namespace) -> int:
        from ehs_app import ros_tools
        from ehs_episodes.graph import init_ros
        init_ros()
        try:
            body(ros_tools, a)
        except ros_tools.ToolError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 1
        return 0
    run.__doc__ = body.__doc__
    return run


@_verb
def cmd_node_list(t: Any, a: argparse.Namespace) -> None:
    """Print each node's name."""
    for name in t.node_list():
        print(name)


@_verb
def cmd_topic_list(t: Any, a: argparse.Namespace) -> None:
    """Print each topic (and its type with -t)."""
    for name, types in t.topic_list():
        print(f'{name} [{types}]' if a.show_types else name)


@_verb
def cmd_topic_echo(t: Any, a: argparse.Namespace) -> None:
    """Print messages as YAML, separated by ``---`` like ros2 topic echo."""
    count = 1 if a.once else a.count or 10**12
    t.topic_echo(a.topic, count, lambda m: print(t.message_to_yaml(m) + '---', flush=True),
                 a.timeout if count < 10**12 else 10**9)


@_verb
def cmd_topic_hz(t: Any, a: argparse.Namespace) -> None:
    """Print the measured rate."""
    hz, n = t.topic_hz(a.topic, a.window, a.timeout)
    print(f'average rate: {hz:.3f} Hz over {n} messages')


@_verb
def cmd_param_list(t: Any, a: argparse.Namespace) -> None:
    """Print the parameter names."""
    for n in t.param_list(a.node):
        print(f'  {n}')


@_verb
def cmd_param_get(t: Any, a: argparse.Namespace) -> None:
    """Print one value."""
    value = t.param_get(a.node, [a.name])[a.name]
    print(f'{type(value).__name__} value is: {value}')


@_verb
def cmd_param_set(t: Any, a: argparse.Namespace) -> None:
    """Set one value; a refusal prints the node's reason and exits 1."""
    t.param_set(a.node, {a.name: t.parse_value(a.value)})
    print('Set parameter successful')


@_verb
def cmd_param_dump(t: Any, a: argparse.Namespace) -> None:
    """Print the node's parameters as a parameter file."""
    print(t.param_dump(a.node), end='')
