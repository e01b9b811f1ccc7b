"""What the ``ros2`` CLI does for a live graph, where the PyPI wheels do not ship it: list
nodes and topics, echo a topic, measure its rate, list, get, set, dump and load parameters,
list and call services, read every node's diagnostics.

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
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from ehs_app.replay import message_class
from ehs_common.ros_shell import DIAGNOSTICS_QOS, SpinThread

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


def _discovered_type(names_and_types: Callable[[], list[tuple[str, list[str]]]], name: str,
                     timeout_s: float) -> str | None:
    """The type of topic or service ``name`` once discovery shows it, or None by the timeout."""
    found: list[str] = []

    def look() -> bool:
        found[:] = [ty for n, types in names_and_types() if n == name for ty in types]
        return bool(found)
    return found[0] if _wait(look, timeout_s) else None


def _topic_type(node: Node, topic: str, timeout_s: float) -> str:
    found = _discovered_type(node.get_topic_names_and_types, topic, timeout_s)
    if found is None:
        raise ToolError(f'topic {topic} is not published (nobody offers it within '
                        f'{timeout_s:g} s; ./ehs topic list shows what is)')
    return found


def _matching_qos(node: Node, topic: str) -> QoSProfile:
    """What ros2 topic echo subscribes with: reliable if every publisher is, else best effort
    (a reliable reader matches no best-effort writer)."""
    infos = node.get_publishers_info_by_topic(topic)
    reliable = bool(infos) and all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                                   for i in infos)
    return QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT)


def topic_echo(topic: str, count: int, on_message: Callable[[Any], None],
               timeout_s: float = 10.0, context: Any = None) -> int:
    """Hand ``count`` messages of ``topic`` to ``on_message``; returns how many came."""
    node = _node(context)
    got: list[Any] = []
    try:
        cls = message_class(_topic_type(node, topic, timeout_s))
        node.create_subscription(cls, topic, got.append, _matching_qos(node, topic))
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
             context: Any = None, clock: Callable[[], float] = time.monotonic
             ) -> tuple[float, int]:
    """The rate of ``topic`` [Hz] over ``window`` messages (or what ``timeout_s`` gives), and
    how many it was measured over; ``clock`` [s] stamps each arrival (injected by tests)."""
    node = _node(context)
    stamps: list[float] = []
    try:
        cls = message_class(_topic_type(node, topic, timeout_s))
        node.create_subscription(cls, topic, lambda _m: stamps.append(clock()),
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


def param_load(target: str, path: str, timeout_s: float = 5.0, context: Any = None) -> list[str]:
    """Set every value a ``ros__parameters`` file gives ``target`` (its sections for that
    node: ``/**``, ``/**/NAME``, ``/NS/NAME``...) as one atomic change, as ros2 param load
    does; returns the names set. Raises ToolError with the node's reason if refused."""
    from ehs_common.parameter_files import read_parameter_file, values_for
    from ehs_common.parameters import ParameterError
    namespace, _, name = target.rstrip('/').rpartition('/')
    try:
        values = values_for(read_parameter_file(path), name, namespace)
    except (OSError, ParameterError) as exc:
        raise ToolError(f'{path}: {exc}') from None
    if not values:
        raise ToolError(f'{path} has no parameters for {target}')
    param_set(target, values, timeout_s, context)
    return sorted(values)


def service_list(timeout_s: float = DISCOVERY_S, context: Any = None,
                 include_hidden: bool = False) -> list[tuple[str, str]]:
    """(service, type) of every service discovered; the parameter services of each node only
    with ``include_hidden`` (ros2 lists them too, but they drown the graph's own)."""
    node = _node(context)
    try:
        _wait(lambda: any('/ehs/' in s for s, _ in node.get_service_names_and_types()),
              timeout_s)
        time.sleep(0.2)
        out = []
        for name, types in node.get_service_names_and_types():
            if not include_hidden and ('_parameter' in name.rsplit('/', 1)[-1]
                                       or name.endswith('/get_type_description')
                                       or node.get_name() in name):
                continue
            out.append((name, ', '.join(types)))
        return sorted(out)
    finally:
        node.destroy_node()


def service_class(srv_type: str) -> type:
    """The Python class of ``pkg/srv/Name`` from this install."""
    import importlib
    try:
        pkg, kind, name = srv_type.split('/')
        if kind != 'srv':
            raise ValueError
        cls: type = getattr(importlib.import_module(f'{pkg}.srv'), name)
    except (ValueError, ImportError, AttributeError):
        raise ToolError(f'service type {srv_type} is not installed here (pkg/srv/Name, e.g. '
                        'std_srvs/srv/Trigger)') from None
    return cls


_FLOATS = ('double', 'float')
_INTS = ('int8', 'uint8', 'int16', 'uint16', 'int32', 'uint32', 'int64', 'uint64')


def _field_value(key: str, kind: str, value: Any) -> Any:
    """``value`` as field ``key`` of type ``kind`` takes it, or ToolError saying why: the
    generated message classes do not check, and their C conversion aborts the process."""
    if kind in _FLOATS:
        if isinstance(value, str) and value.lower().lstrip('+-') in ('nan', 'inf', '.nan',
                                                                      '.inf'):
            value = float(value.replace('.', ''))
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ToolError(f'{key} takes a number, got {value!r}')
        return float(value)
    if kind in _INTS:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ToolError(f'{key} takes an integer, got {value!r}')
        if kind.startswith('u') and value < 0:
            raise ToolError(f'{key} takes an integer >= 0, got {value}')
        return value
    if kind == 'boolean' and not isinstance(value, bool):
        raise ToolError(f'{key} takes true or false, got {value!r}')
    if kind == 'string' and not isinstance(value, str):
        raise ToolError(f'{key} takes a string, got {value!r}')
    return value


def fill_message(msg: Any, values: dict[str, Any]) -> Any:
    """Set ``values`` on ``msg`` field by field; an integer where a double is expected is
    converted (as a user means it); an unknown field is refused by name with the fields."""
    fields = msg.get_fields_and_field_types()
    for key, value in values.items():
        if key not in fields:
            raise ToolError(f'{type(msg).__name__} has no field {key!r} (fields: '
                            f'{", ".join(fields) or "none"})')
        value = _field_value(key, fields[key], value)
        try:
            setattr(msg, key, value)
        except (TypeError, ValueError, AssertionError) as exc:
            raise ToolError(f'{key}: {exc}') from None
    return msg


def service_call(name: str, srv_type: str = '', values: dict[str, Any] | None = None,
                 timeout_s: float = 10.0, context: Any = None) -> Any:
    """Call service ``name`` (its type looked up in the graph when not given) with a request
    made of ``values``; returns the response."""
    node = _node(context)
    try:
        if not srv_type:
            found = _discovered_type(node.get_service_names_and_types, name, timeout_s)
            if found is None:
                raise ToolError(f'service {name} is not offered (./ehs service list shows '
                                'what is)')
            srv_type = found
        cls = service_class(srv_type)
        request = fill_message(cls.Request(), values or {})  # type: ignore[attr-defined]
        client = node.create_client(cls, name)
        spinner = SpinThread(node)
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise ToolError(f'service {name} did not appear within {timeout_s:g} s')
            future = client.call_async(request)
            if not _wait(future.done, timeout_s):
                raise ToolError(f'{name}: no answer within {timeout_s:g} s')
            return future.result()
        finally:
            spinner.stop()
    finally:
        node.destroy_node()


class DiagnosticsView:
    """Every node's latest ``/diagnostics`` status, from one long-lived node (a live view
    that made a node per refresh would churn the graph: each node joining and leaving costs
    every participant discovery work, and can stall a realtime loop's writes, docs/live.md).
    Subscribes to each ``*/diagnostics`` topic as it is discovered; use as a context."""

    def __init__(self, context: Any = None) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        self._type = DiagnosticArray
        self.node = _node(context)
        self.latest: dict[str, Any] = {}
        self._subscribed: set[str] = set()
        self._spinner = SpinThread(self.node)
        self.refresh_topics()

    def _take(self, msg: Any) -> None:
        for st in msg.status:
            self.latest[st.name] = st

    def refresh_topics(self) -> None:
        """Subscribe to diagnostics topics discovered since the last call."""
        topics = {n for n, _ in self.node.get_topic_names_and_types()
                  if n.endswith('/diagnostics')} | {'/diagnostics'}
        for topic in topics - self._subscribed:
            self.node.create_subscription(self._type, topic, self._take, DIAGNOSTICS_QOS)
            self._subscribed.add(topic)

    def unheard(self) -> set[str]:
        """Nodes publishing on a subscribed topic whose status has not come yet."""
        return {f'{i.node_namespace.rstrip("/")}/{i.node_name}' for t in self._subscribed
                for i in self.node.get_publishers_info_by_topic(t)} - set(self.latest)

    def collect(self, window_s: float, patience_s: float = 5.0) -> dict[str, Any]:
        """The statuses after ``window_s`` [s], and up to ``patience_s`` [s] more while a
        node that publishes diagnostics has not been heard yet."""
        end = time.monotonic() + window_s
        while time.monotonic() < end or (self.unheard() and time.monotonic() < end + patience_s):
            self.refresh_topics()
            time.sleep(0.1)
        return dict(sorted(self.latest.items()))

    def close(self) -> None:
        self._spinner.stop()
        self.node.destroy_node()

    def __enter__(self) -> DiagnosticsView:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def diagnostics_snapshot(window_s: float = 1.5, context: Any = None) -> dict[str, Any]:
    """The latest ``/diagnostics`` status of every node heard within ``window_s`` [s] (and a
    little more for a node discovered but not heard yet), by name (each a DiagnosticStatus)."""
    with DiagnosticsView(context) as view:
        def discovered() -> bool:  # a publisher of diagnostics is known, or has been heard
            view.refresh_topics()
            return bool(view.latest or view.unheard())
        _wait(discovered, DISCOVERY_S)
        return view.collect(window_s)
