"""The ros2 CLI's everyday verbs for a live graph (the PyPI wheels lack ``ros2``):
``./ehs node list``, ``./ehs topic list|echo|hz``, ``./ehs param list|get|set|dump|load``,
``./ehs service list|call``, ``./ehs diagnostics`` (a live view of every node's status), and
``./ehs record`` (the graph's recorder, on demand, like ``ros2 bag record``)."""
from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Callable
from typing import Any

RECORD_READY_S = 30.0  # how long `record` lets the recorder's topics match their publishers


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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
    po = verbs.add_parser('load', help="set a node's values from a ros__parameters YAML (one "
                          'atomic change: all or none)')
    po.add_argument('node')
    po.add_argument('file')
    po.set_defaults(func=cmd_param_load)

    service = sub.add_parser('service', help='services of the running graph (like ros2 service)')
    verbs = service.add_subparsers(dest='verb', required=True)
    sl = verbs.add_parser('list', help="every service discovered (the nodes' parameter "
                          'services with --all)')
    sl.add_argument('-t', '--show-types', action='store_true', help='with their types')
    sl.add_argument('--all', action='store_true', help='parameter services too')
    sl.set_defaults(func=cmd_service_list)
    sc = verbs.add_parser('call', help='call a service: NAME [TYPE] [VALUES]')
    sc.add_argument('name', help='e.g. /ehs/plant/start_episode')
    sc.add_argument('rest', nargs='*', metavar='TYPE VALUES',
                    help="the type (pkg/srv/Name; looked up when left out) and the request "
                    "as YAML, e.g. '{duration_s: 2.0}'")
    sc.add_argument('--timeout', type=float, default=10.0, help='give up after [s]')
    sc.set_defaults(func=cmd_service_call)

    diag = sub.add_parser('diagnostics', help="a live view of every node's /diagnostics")
    diag.add_argument('--once', action='store_true', help='one snapshot, then exit')
    diag.add_argument('-v', '--verbose', action='store_true', help='every key/value')
    diag.add_argument('--period', type=float, default=1.0, help='refresh every [s]')
    diag.set_defaults(func=cmd_diagnostics)

    rec = sub.add_parser('record', help="record the running graph's topics into a new bag "
                         "(its recorder node; like ros2 bag record) until Ctrl-C")
    rec.add_argument('-o', '--output', required=True, help='the bag directory to create')
    rec.add_argument('--namespace', default='', help="the graph's namespace")
    rec.add_argument('--duration', type=float, default=0.0, help='stop after [s] (0: Ctrl-C)')
    rec.set_defaults(func=cmd_record)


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
    return functools.wraps(body)(run)  # (the body stays reachable as __wrapped__)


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


@_verb
def cmd_param_load(t: Any, a: argparse.Namespace) -> None:
    """Load a file's values for the node; a refusal prints the node's reason, nothing set."""
    names = t.param_load(a.node, a.file)
    print(f'Set {len(names)} parameters on {a.node}: {", ".join(names)}')


@_verb
def cmd_service_list(t: Any, a: argparse.Namespace) -> None:
    """Print each service (and its type with -t)."""
    for name, types in t.service_list(include_hidden=a.all):
        print(f'{name} [{types}]' if a.show_types else name)


@_verb
def cmd_service_call(t: Any, a: argparse.Namespace) -> None:
    """Call a service as ros2 service call does; print the request and the response."""
    srv_type, text = '', ''
    for item in a.rest:
        if not srv_type and not text and item.count('/') == 2 and '{' not in item:
            srv_type = item
        else:
            text = f'{text} {item}'.strip()
    import yaml
    try:
        values = yaml.safe_load(text) if text else {}
    except yaml.YAMLError:
        values = None
    if not isinstance(values, dict):
        raise t.ToolError(f"the request must be YAML fields, e.g. '{{duration_s: 2.0}}', got "
                          f'{text!r}')
    print(f'requester: making request to {a.name}', flush=True)
    response = t.service_call(a.name, srv_type, values, a.timeout)
    print('response:\n' + t.message_to_yaml(response), end='')


def _diagnostics_table(statuses: dict[str, Any], verbose: bool) -> str:
    """One block: each node's level, message and its key figures."""
    levels = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
    key_figures = ('running', 'samples_published', 'samples', 'deadline_latency_p99_ms',
                   'latency_p99_ms', 'misses_per_10k', 'late_periods', 'fault', 'k1', 'k2',
                   'k3', 'mode', 'reference', 'recording', 'bag')
    lines = []
    for name, st in statuses.items():
        level = levels.get(st.level[0] if isinstance(st.level, bytes) else int(st.level), '?')
        lines.append(f'{name:28s} {level:5s} {st.message}')
        values = {kv.key: kv.value for kv in st.values}
        shown = values if verbose else {k: values[k] for k in key_figures if values.get(k)}
        lines += [f'    {k}: {v}' for k, v in shown.items()]
    return '\n'.join(lines) if lines else '(no node publishes diagnostics)'


@_verb
def cmd_diagnostics(t: Any, a: argparse.Namespace) -> None:
    """Print every node's diagnostics, refreshed each --period until Ctrl-C (or once)."""
    if a.once:
        print(_diagnostics_table(t.diagnostics_snapshot(a.period), a.verbose))
        return
    tty = sys.stdout.isatty()
    with t.DiagnosticsView() as view:  # one node for the whole view
        while True:
            block = _diagnostics_table(view.collect(a.period, patience_s=0.0), a.verbose)
            print(('\033[H\033[2J' if tty else '---\n') + block, flush=True)


@_verb
def cmd_record(t: Any, a: argparse.Namespace) -> None:
    """Start the graph's recorder into a new bag; stop it on Ctrl-C or after --duration."""
    import time
    from pathlib import Path

    from ehs_app.cli.common import Interrupted
    ns = a.namespace.rstrip('/')
    bag = str(Path(a.output).resolve())
    topics = dict(t.topic_list())
    truth = f'{ns}/ehs/ground_truth' in topics
    # A recorder whose subscriptions have not yet matched their publishers answers not_ready
    # (typed): ask again, as the episode runner does, until it starts or refuses for another
    # reason, or discovery has had RECORD_READY_S.
    deadline = time.monotonic() + RECORD_READY_S
    while True:
        started = t.service_call(f'{ns}/ehs/recorder/start',
                                 'ehs_interfaces/srv/StartRecording',
                                 {'bag_path': bag, 'ground_truth': truth})
        if started.success or not started.not_ready or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    if not started.success:
        raise t.ToolError(f'the recorder refused: {started.message}')
    print(f'recording into {bag} (Ctrl-C stops)', flush=True)
    try:
        t0 = time.monotonic()
        while not a.duration or time.monotonic() - t0 < a.duration:
            time.sleep(0.1)
    except Interrupted:
        pass
    finally:
        stopped = t.service_call(f'{ns}/ehs/recorder/stop', 'ehs_interfaces/srv/StopRecording',
                                 {'expected_samples': 0, 'force': True})
        counts = ', '.join(f'{n} {c}' for n, c in zip(stopped.topics, stopped.counts,
                                                      strict=True))
        print(f'{stopped.message}: {counts}', flush=True)
