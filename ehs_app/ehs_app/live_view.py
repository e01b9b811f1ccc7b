"""A live view of the loop in Foxglove: the graph's topics on a Foxglove WebSocket server.

The C++ ``foxglove_bridge`` is not in the PyPI wheels; foxglove-sdk's server is. One node
subscribes to the graph's topics raw (serialized CDR, never deserialized here) and logs each
message on a Foxglove channel with its ``ros2msg`` schema, the way foxglove_bridge advertises
ROS 2 topics, so Foxglove's panels and message paths read them as from a ROS 2 connection.
Channels are named as in the bags (``/ehs/measurement``, no namespace), so one layout
(:func:`layout`, committed as ``docs/foxglove/ehs_live.json``) serves every namespace, the
live graph and a recorded bag alike.

The per-sample subscriptions are best effort: a view that falls behind drops messages, it never
holds the loop up. A tuning session's progress comes from ``/ehs/tuning/evaluation`` (what
``./ehs replay`` publishes) and, with ``session``, from following the session's log, so a
twin session (no ROS graph at all) shows too.
"""
from __future__ import annotations

import json
import threading
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data

from ehs_app.replay import message_class
from ehs_common import topics
from ehs_common.ros_shell import DIAGNOSTICS_QOS, LATCHED_QOS, LOOP_QOS, SpinThread
from ehs_episodes.bag_io import bag_topic, typestore
from ehs_pso_tuner.session_bag import EVALUATION_TOPIC, EVALUATION_TYPE, evaluation_cdr
from ehs_pso_tuner.session_log import read_log
from ehs_pso_tuner.session_settings import SETTINGS_FILE, TuningSettings

if TYPE_CHECKING:  # (imported where used: every ./ehs start builds the parser, which reads
    # DEFAULT_PORT here, and foxglove's import costs ~70 ms)
    import foxglove
    import foxglove.layouts as fl

DEFAULT_PORT = 8765  # foxglove_bridge's
# The graph topics served: all the bags have but the clock (1 kHz of nothing a view shows).
# Every message is received (10 % of a core for three topics at 1 kHz, docs/live.md), so by
# default only the per-sample topics the layout plots; ``all_topics`` adds the state and the
# ground truth.
GRAPH_TOPICS = {name: msgtype for name, msgtype in topics.TOPIC_TYPES.items()
                if name != topics.CLOCK}
UNPLOTTED = (topics.STATE, topics.GROUND_TRUTH)
# Channel name -> ROS type of everything the view can serve.
VIEW_TOPICS = {bag_topic(name): msgtype for name, msgtype in GRAPH_TOPICS.items()} | {
    EVALUATION_TOPIC: EVALUATION_TYPE}
SESSION_POLL_S = 0.5  # how often a followed session's log is read [s]


def _qos(name: str) -> QoSProfile:
    """Best effort for the per-sample topics (never back-pressure the loop); the rest as
    published, so the latched episode status arrives on joining."""
    if name in topics.PER_SAMPLE_TOPICS:
        return qos_profile_sensor_data
    if name == topics.EPISODE_STATUS:
        return LATCHED_QOS
    return DIAGNOSTICS_QOS if name == topics.DIAGNOSTICS else LOOP_QOS


class LiveView:
    """A Foxglove WebSocket server fed from a graph under ``namespace`` (rclpy initialised).

    ``every``: forward every n-th message of each per-sample topic (1: all; at 1 kHz a view
    rarely needs more than 100 Hz); every message is still received, so the cost to this
    process (docs/live.md) is the same whatever ``every`` is. ``all_topics``: the state and
    the ground truth too. ``session``: a tuning session directory whose evaluations are
    followed as they are logged.
    ``port`` 0 picks a free one (:attr:`port` says which).
    """

    def __init__(self, namespace: str = '', *, host: str = '127.0.0.1',
                 port: int = DEFAULT_PORT, every: int = 1, all_topics: bool = False,
                 session: Path | None = None, context: Any = None) -> None:
        if every < 1:
            raise ValueError(f'every must be at least 1 (got {every})')
        import foxglove
        self._fg = foxglove.Context()
        ts = typestore()
        served = {name: ty for name, ty in GRAPH_TOPICS.items()
                  if all_topics or name not in UNPLOTTED}
        self.channels: dict[str, foxglove.Channel] = {}
        for channel, msgtype in ({bag_topic(name): ty for name, ty in served.items()} | {
                EVALUATION_TOPIC: EVALUATION_TYPE}).items():
            msgdef, _ = ts.generate_msgdef(msgtype, ros_version=2)
            self.channels[channel] = foxglove.Channel(
                channel, schema=foxglove.Schema(name=msgtype, encoding='ros2msg',
                                                data=msgdef.encode()),
                message_encoding='cdr', context=self._fg)
        self.server = foxglove.start_server(name='ehs live view', host=host, port=port,
                                            context=self._fg)
        self.counts: Counter[str] = Counter()  # messages forwarded, by channel
        self.node: Node = rclpy.create_node('foxglove_view', namespace=namespace or '/',
                                            context=context, start_parameter_services=False)
        for name, msgtype in served.items():
            per_sample = name in topics.PER_SAMPLE_TOPICS
            self.node.create_subscription(
                message_class(msgtype), name,
                self._forwarder(bag_topic(name), every if per_sample else 1), _qos(name),
                raw=True)
        self.node.create_subscription(message_class(EVALUATION_TYPE), EVALUATION_TOPIC,
                                      self._forwarder(EVALUATION_TOPIC, 1), LOOP_QOS, raw=True)
        self._stop = threading.Event()
        self._follower: threading.Thread | None = None
        if session is not None:
            self._follower = threading.Thread(target=self._follow, args=(Path(session),),
                                              daemon=True)
            self._follower.start()
        self._spinner = SpinThread(self.node, 0.1, events=True)

    @property
    def port(self) -> int:
        """The TCP port the server listens on."""
        return int(self.server.port)

    def _forwarder(self, channel: str, every: int):  # noqa: ANN202 (a subscription callback)
        log = self.channels[channel].log
        seen = [0]

        def forward(data: bytes) -> None:
            seen[0] += 1
            if (seen[0] - 1) % every == 0:
                log(data, log_time=time.time_ns())
                self.counts[channel] += 1
        return forward

    def _follow(self, session: Path) -> None:
        """Log each evaluation of ``session`` once it is in its log (from the first)."""
        sent = 0
        settings: TuningSettings | None = None
        while True:
            if settings is None and (session / SETTINGS_FILE).exists():
                settings = TuningSettings.from_json(
                    json.loads((session / SETTINGS_FILE).read_text()))
            if settings is not None:
                entries = read_log(session)
                for e in entries[sent:]:
                    ns, raw = evaluation_cdr(e, settings)
                    self.channels[EVALUATION_TOPIC].log(raw, log_time=ns)
                    self.counts[EVALUATION_TOPIC] += 1
                sent = max(sent, len(entries))
            if self._stop.wait(SESSION_POLL_S):
                return

    def close(self) -> None:
        """Stop following, spinning and serving; destroy the node."""
        self._stop.set()
        if self._follower is not None:
            self._follower.join(2.0)
        self._spinner.stop()
        self.node.destroy_node()
        self.server.stop()


def layout() -> fl.Layout:
    """The Foxglove layout of the live view: force and reference, the chamber pressures, the
    valve command, the tuning progress, the episode status and every node's diagnostics."""
    import foxglove.layouts as fl

    def plot(title: str, series: list[tuple[str, str]], **config: Any) -> fl.PlotPanel:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=v, label=label) for v, label in series],
            show_legend=True, **config))

    m, r, v = (bag_topic(t) for t in (topics.MEASUREMENT, topics.REFERENCE, topics.VALVE_COMMAND))
    window = {'time_window_mode': 'sliding', 'following_view_width': 5.0}
    loop = fl.SplitContainer(direction='column', items=[
        fl.SplitItem(proportion=2, content=plot('Force [N]', [
            (f'{r}.force_n', 'reference r'), (f'{m}.force_n', 'measured F')], **window)),
        fl.SplitItem(content=plot('Chamber pressures [Pa]', [
            (f'{m}.p1_pa', 'P1 head end'), (f'{m}.p2_pa', 'P2 rod end')], **window)),
        fl.SplitItem(content=plot('Valve command [V]', [
            (f'{v}.voltage_v', 'Vin'), (f'{v}.u_v', 'u (eq 11)')], **window)),
    ])
    ev = EVALUATION_TOPIC
    side = fl.SplitContainer(direction='column', items=[
        fl.SplitItem(proportion=2, content=plot('Tuning: fitness per evaluation', [
            (f'{ev}{{status=="ok"}}.fitness', 'fitness (ok)'),
            (f'{ev}.best_fitness', 'best so far')],
            x_axis_val='custom', x_axis_path=fl.PlotXAxisPath(value=f'{ev}.evaluation'),
            x_axis_label='evaluation', time_range='all')),
        fl.SplitItem(content=fl.StateTransitionsPanel(
            title='Episode status (0 running, 1 completed, 2 failed)',
            config=fl.StateTransitionsConfig(paths=[fl.StateTransitionsSeries(
                value=f'{bag_topic(topics.EPISODE_STATUS)}.status', label='status')]))),
        fl.SplitItem(content=fl.DiagnosticsSummaryPanel(config=fl.DiagnosticsSummaryConfig(
            topic_to_render=bag_topic(topics.DIAGNOSTICS), sort_by_level=True))),
    ])
    return fl.Layout(content=fl.SplitContainer(direction='row', items=[
        fl.SplitItem(proportion=3, content=loop), fl.SplitItem(proportion=2, content=side)]))


def layout_json() -> str:
    """:func:`layout` as the JSON Foxglove imports (indented, for review in a diff)."""
    return json.dumps(json.loads(layout().to_json()), indent=2) + '\n'
