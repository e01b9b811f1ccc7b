"""What the ``ros2`` CLI does for a live graph, where the PyPI wheels do not ship it: list
nodes and topics, echo a topic, measure its rate, list, get, set and dump parameters.

Each call makes one short-lived node on the caller's ROS domain (discovery as the caller's
environment says: the CLI keeps it on localhost) and waits for discovery before it answers.
The argument shapes are ros2's, so that ``./ehs param set /controller k1 3000`` reads as
``ros2 param set /controller k1 3000`` does on a full install.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import rclpy
import yaml
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import qos_profile_sensor_data

from ehs_app.replay import message_class
from ehs_common.ros_shell import SpinThread

DISCOVERY_S = 2.0  # how long a listing waits for the graph to be discovered [s]


class ToolError(RuntimeError):
    """A node, topic or parameter that is not there, or a refused change; says which."""


def _node(context: Any = None) -> Node:
    return rclpy.create_node(f'ehs_cli_{int(time.monotonic() * 1e6) % 10**9}', context=context,
                             start_parameter_services=False)


def _wait(condition: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def node_list(timeout_s: float = DISCOVERY_S, context: Any = None) -> list[str]:
    """Fully qualified names of the nodes discovered (this tool's own node left out)."""
    node = _node(context)
    try:
        _wait(lambda: len(node.get_node_names_and_namespaces()) > 1, timeout_s)
        time.sleep(0.2)  # the rest of a graph announces itself within a few hundred ms
        me = node.get_name()
        return sorted(f'{ns.rstrip("/")}/{name}' for name, ns in
                      node.get_node_names_and_namespaces() if name != me)
    finally:
        node.destroy_node()


def topic_list(timeout_s: float = DISCOVERY_S, context: Any = None) -> list[tuple[str, str]]:
    """(topic, type) of every topic discovered."""
    node = _node(context)
    try:
        own = {'/parameter_events', '/rosout'}
        _wait(lambda: any(t not in own for t, _ in node.get_topic_names_and_types()),
              timeout_s)
        time.sleep(0.2)
        return sorted((t, ', '.join(types)) for t, types in node.get_topic_names_and_types())
    finally:
        node.destroy_node()


def _topic_type(node: Node, topic: str, timeout_s: float) -> str:
    found: list[str] = []

    def look() -> bool:
        found[:] = [ty for t, types in node.get_topic_names_and_types() if t == topic
                    for ty in types]
        return bool(found)
    if not _wait(look, timeout_s):
        raise ToolError(f'topic {topic} is not published (nobody offers it within '
                        f'{timeout_s:g} s; ./ehs topic list shows what is)')
    return found[0]


def topic_echo(topic: str, count: int, on_message: Callable[[Any], None],
               timeout_s: float = 10.0, context: Any = None) -> int:
    """Hand ``count`` messages of ``topic`` to ``on_message``; returns how many came."""
    node = _node(context)
    got: list[Any] = []
    try:
        cls = message_class(_topic_type(node, topic, timeout_s))
        node.create_subscription(cls, topic, got.append, 100)
        spinner = SpinThread(node)
        try:
            seen = 0
            deadline = time.monotonic() + timeout_s
            while seen < count and time.monotonic() < deadline:
                while got and seen < count:
                    on_message(got.pop(0))
                    seen += 1
                time.sleep(0.01)
        finally:
            spinner.stop()
        return seen
    finally:
        node.destroy_node()


def topic_hz(topic: str, window: int = 1000, timeout_s: float = 10.0,
             context: Any = None) -> tuple[float, int]:
    """The rate of ``topic`` [Hz] over ``window`` messages (or what ``timeout_s`` gives), and
    how many it was measured over."""
    node = _node(context)
    stamps: list[float] = []
    try:
        cls = message_class(_topic_type(node, topic, timeout_s))
        node.create_subscription(cls, topic, lambda _m: stamps.append(time.monotonic()),
                                 qos_profile_sensor_data)
        spinner = SpinThread(node, 0.001)
        try:
            _wait(lambda: len(stamps) > window, timeout_s)
        finally:
            spinner.stop()
        if len(stamps) < 2:
            raise ToolError(f'{topic}: fewer than 2 messages in {timeout_s:g} s')
        return (len(stamps) - 1) / (stamps[-1] - stamps[0]), len(stamps)
    finally:
        node.destroy_node()


def message_to_dict(msg: Any) -> Any:
    """A message as plain data (nested dicts, lists, numbers, strings), field by field: what
    rosidl_runtime_py's message_to_ordereddict gives (that package is not in the wheels)."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return {f: message_to_dict(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)) or hasattr(msg, 'tolist'):
        return [message_to_dict(v) for v in (msg.tolist() if hasattr(msg, 'tolist') else msg)]
    return msg


def message_to_yaml(msg: Any) -> str:
    """A message as ros2 topic echo prints it."""
    return yaml.safe_dump(message_to_dict(msg), sort_keys=False, default_flow_style=False)


def parse_value(text: str) -> Any:
    """A value as ros2 param set reads it: YAML (3000 an integer, 3000.0 a double, true a
    bool, [1, 2] a list), anything else a string."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    return text if value is None or isinstance(value, dict) else value


class _Params:
    """A parameter client of one remote node, its services waited for."""

    def __init__(self, target: str, timeout_s: float, context: Any) -> None:
        self.node = _node(context)
        self.client = AsyncParameterClient(self.node, target)
        self.spinner = SpinThread(self.node)
        self.timeout_s = timeout_s
        if not self.client.wait_for_services(timeout_sec=timeout_s):
            self.close()
            raise ToolError(f'node {target} is not running (its parameter services did not '
                            f'answer within {timeout_s:g} s; ./ehs node list shows what is)')

    def call(self, future: Any) -> Any:
        if not _wait(future.done, self.timeout_s):
            raise ToolError(f'no answer within {self.timeout_s:g} s')
        return future.result()

    def close(self) -> None:
        self.spinner.stop()
        self.node.destroy_node()


def param_list(target: str, timeout_s: float = 5.0, context: Any = None) -> list[str]:
    """The names of ``target``'s parameters."""
    p = _Params(target, timeout_s, context)
    try:
        return sorted(p.call(p.client.list_parameters()).result.names)
    finally:
        p.close()


def param_get(target: str, names: list[str], timeout_s: float = 5.0,
              context: Any = None) -> dict[str, Any]:
    """Values of ``names`` on ``target`` (raises ToolError naming one it does not have)."""
    p = _Params(target, timeout_s, context)
    try:
        have = set(p.call(p.client.list_parameters()).result.names)
        missing = [n for n in names if n not in have]
        if missing:
            raise ToolError(f'{target} has no parameter {", ".join(missing)}')
        values = p.call(p.client.get_parameters(names)).values
        return {n: parameter_value_to_python(v) for n, v in zip(names, values, strict=True)}
    finally:
        p.close()


def param_set(target: str, values: dict[str, Any], timeout_s: float = 5.0,
              context: Any = None) -> None:
    """Set ``values`` on ``target`` as one atomic change (raises ToolError with the node's
    reason if refused: nothing of a refused set is applied)."""
    p = _Params(target, timeout_s, context)
    try:
        result = p.call(p.client.set_parameters_atomically(
            [Parameter(n, value=v) for n, v in values.items()])).result
        if not result.successful:
            raise ToolError(f'{target} refused {", ".join(values)}: {result.reason}')
    finally:
        p.close()


def param_dump(target: str, timeout_s: float = 5.0, context: Any = None) -> str:
    """``target``'s parameters as a ``ros__parameters`` YAML file."""
    names = param_list(target, timeout_s, context)
    values = param_get(target, names, timeout_s, context) if names else {}
    nested: dict[str, Any] = {}
    for name, value in values.items():  # dotted names nest, as ros2 param dump writes them
        *path, leaf = name.split('.')
        here = nested
        for part in path:
            here = here.setdefault(part, {})
        here[leaf] = value
    return yaml.safe_dump({target: {'ros__parameters': nested}}, sort_keys=True)
