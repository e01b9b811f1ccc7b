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
from dataclasses import dataclass
from pathlib import Path

from rclpy.node import Node
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock

from .bag_io import BagError, stream_records, typestore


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
                    if ts >= t0 + start_s * 1e9]
            types = {c.topic: c.msgtype for c in conns}
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 (rosbags raises many kinds)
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
                if t >= t0 + start_s * 1e9]
        types = {topic: ty for topic, ty, _t, _d in records}
    rows.sort(key=lambda r: r[0])
    return rows, types


class BagPlayer(Node):
    """A node that publishes a bag's messages at the recorded pace."""

    def __init__(self, bag: Path, *, rate: float = 1.0, topics: list[str] | None = None,
                 start_s: float = 0.0, namespace: str = '', **kwargs) -> None:
        super().__init__('bag_player', namespace=namespace or '/', **kwargs)
        if not rate > 0:
            raise BagError(f'rate must be > 0, got {rate}')
        self.rate = rate
        self.notes: list[str] = []  # e.g. the bag was cut short
        self.rows, types = _load(bag, topics, start_s, self.notes)
        if not self.rows:
            raise BagError(f'{bag} has no messages after {start_s:g} s')
        self.pubs = {t: self.create_publisher(message_class(ty), t.lstrip('/'), 1000)
                     for t, ty in types.items()}
        self._has_clock = any(t.lstrip('/') == 'clock' for t in types)
        self._clock_pub = None if self._has_clock else self.create_publisher(Clock, 'clock', 10)

    def wait_for_subscribers(self, topic: str, count: int, timeout_s: float) -> bool:
        """Wait (spinning nothing) until ``topic`` has ``count`` matched subscribers."""
        pub = self.pubs.get(topic) or self.pubs.get('/' + topic.lstrip('/'))
        deadline = time.monotonic() + timeout_s
        while pub is not None and pub.get_subscription_count() < count:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def play(self) -> ReplayStats:
        """Publish every message at its time; returns the lateness of each publication."""
        t_bag0 = self.rows[0][0]
        wall0 = time.perf_counter()
        late = []
        last_clock = -1
        clock = Clock()
        for ts, topic, raw in self.rows:
            due = wall0 + (ts - t_bag0) * 1e-9 / self.rate
            while True:
                left = due - time.perf_counter()
                if left <= 0:
                    break
                time.sleep(left - 0.0005 if left > 0.001 else 0)
            if self._clock_pub is not None and ts != last_clock:
                clock.clock.sec, clock.clock.nanosec = divmod(ts, 1_000_000_000)
                self._clock_pub.publish(clock)
                last_clock = ts
            self.pubs[topic].publish(raw)
            late.append(time.perf_counter() - due)
        return ReplayStats(len(self.rows), late, time.perf_counter() - wall0)


def play_session(session: Path, *, rate: float = 1.0, topics: list[str] | None = None,
                 namespace: str = '', log=print) -> int:  # noqa: ANN001
    """Play a session's episodes in evaluation order, each announced by its TuningEvaluation.

    Episodes whose bag is missing or unreadable are skipped with a message; returns how many
    were played.
    """
    from .session import read_log
    entries = read_log(session)
    if not entries:
        raise BagError(f'{session} has no logged evaluations')
    evaluations = {}
    log_bag = session / 'log'
    if (log_bag / 'metadata.yaml').exists():
        for _ts, _topic, raw in _load(log_bag, ['/ehs/tuning/evaluation'], 0.0)[0]:
            msg = typestore().deserialize_cdr(raw, 'ehs_interfaces/msg/TuningEvaluation')
            evaluations[(msg.iteration, msg.particle)] = raw
    from ehs_interfaces.msg import TuningEvaluation
    node = Node('session_player', namespace=namespace or '/')
    pub = node.create_publisher(TuningEvaluation, 'ehs/tuning/evaluation', 100)
    played = 0
    try:
        for e in sorted(entries, key=lambda e: e.evaluation):
            raw = evaluations.get((e.iteration, e.particle))
            if raw is not None:
                pub.publish(raw)
            if not e.bag:
                continue
            try:
                player = BagPlayer(session / e.bag, rate=rate, topics=topics,
                                   namespace=namespace)
            except BagError as exc:
                log(f'skipping evaluation {e.evaluation}: {exc}')
                continue
            try:
                player.play()
                played += 1
                log(f'played {e.bag} (iteration {e.iteration}, particle {e.particle}, '
                    f'fitness {e.fitness:.3f})')
            finally:
                player.destroy_node()
    finally:
        node.destroy_node()
    return played
