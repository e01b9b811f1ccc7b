"""The thin ROS shell shared by every node: QoS, parameters from records, diagnostics, spin.

Parameters are declared from the frozen dataclasses of the pure core, with descriptors built
from their bounds (ranges, read-only flags, descriptions with units). A change is validated
as a whole record before it is accepted and applied after (pre/post callbacks), so a refused
value never reaches the core.
"""
from __future__ import annotations

import dataclasses
import gc
import math
import os
import weakref
from collections.abc import Callable
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ehs_common.parameters import Bound, ParameterError, problems
from ehs_common.scheduling import apply_process_priority
from ehs_common.topics import DIAGNOSTICS, LOOP_HISTORY_DEPTH

# Loop topics: reliable, so that a lockstep sample is never dropped; a history deep enough
# that the recorder can fall behind by a few hundred samples without losing any (a lockstep
# simulator never runs further ahead of it: topics.RECORDER_LEAD_SAMPLES).
LOOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=LOOP_HISTORY_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# The recorder's progress: only the newest count matters.
PROGRESS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
# Diagnostics: once a second, the last ten kept (publishers and every subscriber here).
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
# Episode status: the last one is kept for late joiners.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _descriptor(name: str, f: dataclasses.Field, value: Any) -> ParameterDescriptor:
    bound: Bound | None = f.metadata.get('bound')
    d = ParameterDescriptor(name=name, description=bound.doc if bound else '',
                            read_only=bool(f.metadata.get('read_only', True)))
    if bound is not None and not isinstance(value, bool):
        if isinstance(value, int) and math.isfinite(bound.lo) and math.isfinite(bound.hi):
            d.integer_range = [IntegerRange(from_value=int(bound.lo), to_value=int(bound.hi),
                                            step=0)]
        elif isinstance(value, float) and math.isfinite(bound.lo) and math.isfinite(bound.hi):
            d.floating_point_range = [FloatingPointRange(from_value=float(bound.lo),
                                                         to_value=float(bound.hi), step=0.0)]
    return d


# The double parameters of each node's records. One pre-set callback per node converts them:
# rclpy concatenates what every pre-set callback returns, so one per record would pass each
# parameter on once per record.
_DOUBLES: weakref.WeakKeyDictionary[Node, set[str]] = weakref.WeakKeyDictionary()


def _convert_integers(node: Node, names: set[str]) -> None:
    """Make integer values of ``names`` arrive at ``node``'s checks as doubles."""
    from rclpy.parameter import Parameter
    doubles = _DOUBLES.get(node)
    if doubles is None:
        doubles = _DOUBLES[node] = set()

        def as_declared(params: list[Parameter]) -> list[Parameter]:
            return [Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
                    if p.name in doubles and p.type_ == Parameter.Type.INTEGER else p
                    for p in params]
        node.add_pre_set_parameters_callback(as_declared)
    doubles.update(names)


class RecordParameters:
    """ROS parameters mirroring one frozen dataclass record, validated as a whole."""

    def __init__(self, node: Node, record: Any, prefix: str = '',
                 on_change: Callable[[Any], None] | None = None,
                 check: Callable[[Any], str | None] | None = None) -> None:
        self._node = node
        self._check = check
        self._prefix = prefix
        self._names = {prefix + f.name: f.name for f in dataclasses.fields(record)}
        # Double parameters take integers too (`k1:=3000`, `piston_mass_kg: 5` in a YAML file,
        # `param set ... 3000` all send INTEGER): converted before rclpy's type check, so that
        # a refusal gives the range or the sign, never "expected DOUBLE got INTEGER".
        self._doubles = {prefix + f.name for f in dataclasses.fields(record)
                         if type(getattr(record, f.name)) is float}
        self.on_change = on_change
        # A runtime change may also be refused by whoever runs the loop: (candidate, current)
        # -> the reason, or None (a compiled loop that cannot take it mid-episode, say).
        self.guard: Callable[[Any, Any], str | None] | None = None
        values = {}
        # rclpy keeps the --ros-args / YAML overrides privately and applies them inside
        # declare_parameter; an integer one for a double is converted here and declared
        # in its place (no public accessor exists).
        overrides: dict[str, Any] = getattr(node, '_parameter_overrides', {})
        for f in dataclasses.fields(record):
            name = prefix + f.name
            default = getattr(record, f.name)
            given: Any = getattr(overrides.get(name), 'value', None)
            convert = name in self._doubles and type(given) is int
            try:
                p = node.declare_parameter(name, float(given) if convert else default,
                                           _descriptor(name, f, default),
                                           ignore_override=convert)
            except (InvalidParameterValueException, InvalidParameterTypeException) as exc:
                raise ParameterError(f'{node.get_name()}: refused start-up parameter {name}: '
                                     f'{exc}') from None
            values[f.name] = p.value
        candidate = dataclasses.replace(record, **values)
        reasons = self._problems(candidate)
        if reasons:
            raise ParameterError(f'{node.get_name()}: refused start-up parameters: '
                                 + '; '.join(reasons))
        self.value = candidate
        self._pending: Any = None
        _convert_integers(node, self._doubles)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def _problems(self, candidate: Any) -> list[str]:
        reasons = problems(candidate)
        if not reasons and self._check is not None and (why := self._check(candidate)):
            reasons.append(why)
        return reasons

    def _candidate(self, params: list) -> Any:
        changes = {self._names[p.name]: p.value for p in params if p.name in self._names}
        if not changes:
            return None
        return dataclasses.replace(self.value, **changes)

    def _validate(self, params: list) -> SetParametersResult:
        self._pending = None
        try:
            candidate = self._candidate(params)
        except TypeError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if candidate is None:
            return SetParametersResult(successful=True)
        reasons = self._problems(candidate)
        if not reasons and self.guard is not None and (why := self.guard(candidate, self.value)):
            reasons.append(why)
        if reasons:
            return SetParametersResult(successful=False, reason='; '.join(reasons))
        self._pending = candidate
        return SetParametersResult(successful=True)

    def _apply(self, params: list) -> None:
        if self._pending is None or not any(p.name in self._names for p in params):
            return
        self.value, self._pending = self._pending, None
        if self.on_change is not None:
            self.on_change(self.value)


class Diagnostics:
    """Publishes one DiagnosticStatus for the node on ``diagnostics`` once a second (wall)."""

    def __init__(self, node: Node, values: Callable[[], dict[str, Any]],
                 period_s: float = 1.0) -> None:
        self._node = node
        self._values = values
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.level = DiagnosticStatus.OK
        self.message = 'ok'
        self.stamp_ns = 0
        self._timer = node.create_timer(period_s, self.publish)

    def set(self, level: bytes, message: str) -> None:
        """Set the status level (DiagnosticStatus.OK/WARN/ERROR) and message."""
        self.level, self.message = level, message

    def publish(self) -> None:
        """Publish now (also called by the timer); stamped with the last sample time."""
        msg = DiagnosticArray()
        set_stamp(msg.header, self.stamp_ns)
        st = DiagnosticStatus(level=self.level, name=self._node.get_fully_qualified_name(),
                              message=self.message, hardware_id='ehs')
        st.values = [KeyValue(key=k, value=str(v)) for k, v in self._values().items()]
        msg.status = [st]
        self._pub.publish(msg)


def unmatched_links(publishers: dict[Any, int], subscriptions: dict[Any, int]) -> str | None:
    """Which publishers/subscriptions have fewer matched peers than required, or None.

    DDS matches each pair of endpoints on both sides independently, so a node checks its own
    ends before an episode: a sample sent before its reader matched would be lost.
    """
    short = [f'{p.topic_name} ({p.get_subscription_count()}/{n} subscribers)'
             for p, n in publishers.items() if p.get_subscription_count() < n]
    short += [f'{s.topic_name} ({s.get_publisher_count()}/{n} publishers)'
              for s, n in subscriptions.items() if s.get_publisher_count() < n]
    return 'waiting for ' + ', '.join(short) if short else None


def publisher_names(node: Node, topic: str) -> list[str]:
    """Fully qualified names of the nodes publishing ``topic`` (sorted); a node whose name
    discovery has not brought yet shows as '(a node not named yet)'."""
    out = []
    for i in node.get_publishers_info_by_topic(topic):
        known = not i.node_name.startswith('_NODE_NAME_UNKNOWN')
        out.append(f'{i.node_namespace.rstrip("/")}/{i.node_name}' if known
                   else '(a node not named yet)')
    return sorted(out)


def extra_publishers(node: Node, subscriptions: dict[Any, int]) -> str | None:
    """Loop inputs with more publishers than the loop allows (a second controller, a second
    plant), each named; None when there are none.

    Extra subscribers are harmless (a viewer, a recorder); a second publisher on a loop input
    feeds the loop a command or a sample it did not compute. A node's reset refuses then.
    """
    out = []
    for sub, allowed in subscriptions.items():
        if sub.get_publisher_count() > allowed:
            who = publisher_names(node, sub.topic_name)
            out.append(f'{sub.topic_name} has {len(who)} publishers ({", ".join(who)}), the '
                       f'loop allows {allowed}')
    if not out:
        return None
    return ('refused: ' + '; '.join(out) + ': stop the extra node or run it under another '
            'namespace or ROS_DOMAIN_ID')


def set_time(time_msg: Any, stamp_ns: int) -> None:
    """Write a time in nanoseconds into a builtin_interfaces/Time."""
    time_msg.sec, time_msg.nanosec = divmod(stamp_ns, 1_000_000_000)


def set_stamp(header: Any, stamp_ns: int) -> None:
    """Write a time in nanoseconds into a std_msgs/Header."""
    set_time(header.stamp, stamp_ns)


def stamp_ns(header: Any) -> int:
    """A std_msgs/Header's stamp in nanoseconds."""
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


class SpinThread:
    """Spins ``node`` in an executor of its own on a thread of its own until :meth:`stop`:
    for a node that must keep hearing while the calling thread waits or blocks. ``events``:
    the nodes' executor (:func:`make_executor`) for a node with many messages a second."""

    def __init__(self, node: Node, period_s: float = 0.01, events: bool = False) -> None:
        import threading
        self._executor = make_executor(node.context) if events else \
            SingleThreadedExecutor(context=node.context)
        self._executor.add_node(node)
        self._node = node
        self._stop = threading.Event()
        self._period_s = period_s
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=self._period_s)

    def stop(self) -> None:
        """Stop spinning and let go of the node (which stays: destroy it after; an events
        executor that still held it would keep it in the graph)."""
        self._stop.set()
        self._thread.join(2.0)
        self._executor.remove_node(self._node)
        self._executor.shutdown()


def make_executor(context: Any = None) -> Any:
    """The executor every node runs under: EventsExecutor unless EHS_EXECUTOR=single.

    The events executor cuts the per-callback overhead of rclpy severalfold, which is what
    bounds the lockstep loop; the single-threaded one is kept for comparison.
    """
    if os.environ.get('EHS_EXECUTOR', 'events') == 'single':
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def run_nodes(factories: list[Callable[[], Node]], args: list[str] | None = None,
              wire: Callable[[list[Node]], None] | None = None) -> int:
    """Create nodes in this process and spin them until shutdown (Jazzy idiom); ``wire``
    connects them in-process before they spin (a fused loop)."""
    refused = apply_process_priority()
    rclpy.init(args=args)
    nodes: list[Node] = []
    code = 0
    try:
        nodes = [f() for f in factories]
        if wire is not None:
            wire(nodes)
        if refused:
            nodes[0].get_logger().warning(refused)
        executor = make_executor()
        for n in nodes:
            executor.add_node(n)
        # Everything made at start-up moves out of the collector's reach: a full collection
        # over it would stall a realtime loop for tens of milliseconds.
        gc.collect()
        gc.freeze()
        # spin_once in a loop, not spin(): the EventsExecutor of the Jazzy wheel (rclpy 7.1.6)
        # never answers services from spin(), while spin_once serves them.
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterError as exc:
        print(f'error: {exc}', flush=True)
        code = 2
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
    return code
