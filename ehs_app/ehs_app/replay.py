"""Play a bag back into a live graph at its recorded pace, like ``ros2 bag play --clock``.

Every connection of the bag is published on its topic (made relative, so ``--namespace``
applies) with its recorded type, as the recorded serialized bytes. ``clock`` is published
from the bag when it holds one, otherwise from the messages' log times, so nodes with
``use_sim_time`` follow it. Works for any rosbag2 MCAP bag whose types are known to this
install (the project's, and the standard ones).
"""
from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.publisher import Publisher
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock

from ehs_episodes.bag_io import (
    SIMULATED_STAMP_NS,
    BagError,
    cdr_stamp_ns,
    stream_records,
    typestore,
)
from ehs_pso_tuner.session_bag import EVALUATION_TOPIC, EVALUATION_TYPE


@dataclass
class ReplayStats:
    """What a replay did, and how late it published [s]."""

    messages: int
    lateness_s: list[float]
    duration_s: float


def message_class(msgtype: str) -> type:
    """The Python class of ``pkg/msg/Name`` from this install."""
    pkg, kind, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ImportError, AttributeError):
        raise BagError(f'message type {msgtype} is not installed here') from None


def _load(path: Path, topics: list[str] | None, start_s: float,
          notes: list[str]) -> tuple[list, dict]:
    if not (path / 'metadata.yaml').is_file():
        raise BagError(f'{path} is not a rosbag2 directory (no metadata.yaml)')

    def wanted(topic: str) -> bool:
        return topics is None or topic in topics or topic.lstrip('/') in topics
    try:
        with AnyReader([path], default_typestore=typestore()) as reader:
            conns = [c for c in reader.connections if wanted(c.topic)]
            if not conns:
                raise BagError(f'{path} has none of the topics {topics}')
            t0 = reader.start_time
            rows = [(ts, c.topic, bytes(raw)) for c, ts, raw in reader.messages(conns)
                    if ts >= t0 + round(start_s * 1e9)]
            types = {c.topic: c.msgtype for c in conns}
    except BagError:
        raise
    except Exception as exc:
        # No index (a recorder killed mid-write): stream what the file holds.
        try:
            records = [r for r in stream_records(path, notes) if wanted(r[0])]
        except Exception as exc2:  # noqa: BLE001
            raise BagError(f'cannot read {path}: {exc}; streaming it failed too: '
                           f'{exc2}') from exc
        if not records:
            raise BagError(f'cannot read {path}: {exc}') from exc
        t0 = min(r[2] for r in records)
        rows = [(t, topic, bytes(data)) for topic, _ty, t, data in records
                if t >= t0 + round(start_s * 1e9)]
        types = {topic: ty for topic, ty, _t, _d in records}
    rows = _graph_times(rows)
    rows.sort(key=lambda r: r[0])
    return rows, types


def _graph_times(rows: list) -> list:
    """Rows at the times the graph stamped them: the writer moved simulated-time stamps onto
    the wall clock by one offset (``EpisodeBagWriter.write``); played on the wall clock those
    would put /clock decades ahead of the headers. A row is moved back when its log time is
    its header stamp plus that offset (the first row more than a day from its stamp gives
    it); rows the writer left (wall-clock stamps, or foreign bags) stay as they are."""
    stamps = [cdr_stamp_ns(raw) if len(raw) >= 12 else t for t, _topic, raw in rows]
    offset = next((t - s for (t, _topic, _raw), s in zip(rows, stamps, strict=True)
                   if abs(t - s) > SIMULATED_STAMP_NS), 0)
    if not offset:
        return rows
    return [(t - offset if t - s == offset else t, topic, raw)
            for (t, topic, raw), s in zip(rows, stamps, strict=True)]


class _Publishers:
    """One publisher per topic on ``node``, created on first use with the bag's type."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.by_topic: dict[str, Publisher] = {}

    def add(self, topic: str, msgtype: str) -> None:
        if topic not in self.by_topic:
            self.by_topic[topic] = self.node.create_publisher(message_class(msgtype),
                                                              topic.lstrip('/'), 1000)

    def wait_matched(self, topics: list[str], timeout_s: float) -> bool:
        """Wait (spinning nothing) until each of ``topics`` has a matched subscriber."""
        deadline = time.monotonic() + timeout_s
        while any(self.by_topic[t].get_subscription_count() < 1 for t in topics
                  if t in self.by_topic):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True


def _play_rows(rows: list, pubs: _Publishers, rate: float, clock_pub: Publisher | None, *,
               now: Callable[[], float] = time.perf_counter,
               sleep: Callable[[float], None] = time.sleep) -> ReplayStats:
    """Publish every (log time [ns], topic, CDR bytes) at its time; returns the lateness.

    ``now`` [s] and ``sleep`` are the wall clock's (injected by the tests, which check the
    pace against a clock that moves only when this sleeps)."""
    t_bag0 = rows[0][0]
    wall0 = now()
    late = []
    last_clock = -1
    clock = Clock()
    for ts, topic, raw in rows:
        due = wall0 + (ts - t_bag0) * 1e-9 / rate
        while True:
            left = due - now()
            if left <= 0:
                break
            sleep(left - 0.0005 if left > 0.001 else 0)
        if clock_pub is not None and ts != last_clock:
            clock.clock.sec, clock.clock.nanosec = divmod(ts, 1_000_000_000)
            clock_pub.publish(clock)
            last_clock = ts
        pubs.by_topic[topic].publish(raw)
        late.append(now() - due)
    return ReplayStats(len(rows), late, now() - wall0)


class BagPlayer(Node):
    """A node that publishes a bag's messages at the recorded pace."""

    def __init__(self, bag: Path, *, rate: float = 1.0, topics: list[str] | None = None,
                 start_s: float = 0.0, namespace: str = '', **kwargs: Any) -> None:
        super().__init__('bag_player', namespace=namespace or '/', **kwargs)
        if not rate > 0:
            raise BagError(f'rate must be > 0, got {rate}')
        self.rate = rate
        self.notes: list[str] = []  # e.g. the bag was cut short
        self.rows, types = _load(bag, topics, start_s, self.notes)
        if not self.rows:
            raise BagError(f'{bag} has no messages after {start_s:g} s')
        self._pubs = _Publishers(self)
        for t, ty in types.items():
            self._pubs.add(t, ty)
        self.pubs = self._pubs.by_topic
        self._has_clock = any(t.lstrip('/') == 'clock' for t in types)
        self._clock_pub = None if self._has_clock else self.create_publisher(Clock, 'clock', 10)

    def play(self, wait_s: float = 0.0, *, now: Callable[[], float] = time.perf_counter,
             sleep: Callable[[float], None] = time.sleep) -> ReplayStats:
        """Publish every message at its time; returns the lateness of each publication.

        With ``wait_s`` > 0, first wait up to that long until every topic's publisher has
        matched a subscriber: a subscriber seen from its own side only may not yet know this
        publisher, and a volatile reader drops what comes before it does.
        """
        if wait_s:
            self._pubs.wait_matched(list(self.pubs), wait_s)
        return _play_rows(self.rows, self._pubs, self.rate, self._clock_pub, now=now,
                          sleep=sleep)


def play_session(session: Path, *, rate: float = 1.0, topics: list[str] | None = None,
                 namespace: str = '', log=print, wait_s: float = 0.0) -> int:  # noqa: ANN001
    """Play a session's episodes in evaluation order, each announced by its TuningEvaluation.

    One node and one publisher per topic serve every episode, so that a subscriber matched
    once hears them all; with ``wait_s`` > 0 each new topic first waits up to that long for a
    subscriber. Episodes whose bag is missing or unreadable are skipped with a message;
    returns how many were played.
    """
    from ehs_pso_tuner.session_log import read_log
    from ehs_pso_tuner.session_settings import SessionError
    try:
        entries = read_log(session)
    except SessionError as exc:
        raise BagError(str(exc)) from None
    if not entries:
        raise BagError(f'{session} has no logged evaluations')
    evaluations = {}
    log_bag = session / 'log'
    if (log_bag / 'metadata.yaml').exists():
        notes: list[str] = []
        for _ts, _topic, raw in _load(log_bag, [EVALUATION_TOPIC], 0.0, notes)[0]:
            msg: Any = typestore().deserialize_cdr(raw, EVALUATION_TYPE)
            evaluations[(msg.iteration, msg.particle)] = raw
        for note in notes:
            log(f'session log: {note}')
    node = Node('session_player', namespace=namespace or '/')
    pubs = _Publishers(node)
    pubs.add(EVALUATION_TOPIC, EVALUATION_TYPE)
    clock_pub = node.create_publisher(Clock, 'clock', 10)
    played = 0
    try:
        for e in sorted(entries, key=lambda e: e.evaluation):
            raw = evaluations.get((e.iteration, e.particle))
            if raw is not None:
                if wait_s:
                    pubs.wait_matched([EVALUATION_TOPIC], wait_s)
                pubs.by_topic[EVALUATION_TOPIC].publish(raw)
            if not e.bag:
                continue
            notes = []
            try:
                rows, types = _load(session / e.bag, topics, 0.0, notes)
            except BagError as exc:
                log(f'skipping evaluation {e.evaluation}: {exc}')
                continue
            for t, ty in types.items():
                pubs.add(t, ty)
            if wait_s:
                pubs.wait_matched(list(types), wait_s)
            has_clock = any(t.lstrip('/') == 'clock' for t in types)
            _play_rows(rows, pubs, rate, None if has_clock else clock_pub)
            played += 1
            log(f'played {e.bag} (iteration {e.iteration}, particle {e.particle}, '
                f'fitness {e.fitness:.3f})' + ''.join(f'; {n}' for n in notes))
    finally:
        node.destroy_node()
    return played
