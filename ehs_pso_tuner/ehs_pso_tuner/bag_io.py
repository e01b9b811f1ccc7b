"""Episode bags: rosbag2 directories (metadata.yaml + one .mcap file, ros2msg schemas).

Written by the recorder node through ``rosbags``; read back here with ``rosbags`` into
:class:`~ehs_pso_tuner.episode.EpisodeData`. No rclpy import: bags can be scored anywhere.
"""
from __future__ import annotations

import os
import struct
from functools import lru_cache
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from ehs_plant_sim import topics
from ehs_plant_sim.outcomes import EpisodeEnd

from .episode import EpisodeData


class BagError(RuntimeError):
    """A bag is missing, unreadable or lacks what an episode needs; the message says which."""


def _msg_dir() -> Path:
    """Where ehs_interfaces' .msg files are: the installed share, else the source tree."""
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('ehs_interfaces')) / 'msg'
    except Exception:  # noqa: BLE001 (no ament index: fall back to the checkout)
        return Path(__file__).resolve().parents[2] / 'ehs_interfaces' / 'msg'


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """Jazzy's standard types plus ehs_interfaces, registered from the .msg text."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    add: dict = {}
    for path in sorted(_msg_dir().glob('*.msg')):
        add.update(get_types_from_msg(path.read_text(), f'ehs_interfaces/msg/{path.stem}'))
    ts.register(add)
    return ts


def bag_topic(name: str) -> str:
    """The name a graph topic is stored under in a bag (absolute, no namespace)."""
    return '/' + name


def cdr_stamp_ns(data: bytes | memoryview) -> int:
    """Stamp of a serialized message whose first field is a Header or a Time [ns].

    Every topic the project records starts with one (std_msgs/Header, rosgraph_msgs/Clock,
    diagnostic_msgs/DiagnosticArray), so the recorder can stamp bags in simulated time without
    deserializing: after the 4-byte CDR encapsulation come int32 sec and uint32 nanosec.
    """
    fmt = '<iI' if data[1] == 1 else '>iI'
    sec, nsec = struct.unpack_from(fmt, data, 4)
    return sec * 1_000_000_000 + nsec


class EpisodeBagWriter:
    """A rosbag2/MCAP writer with a connection per recorded topic."""

    def __init__(self, path: str | os.PathLike, namespace: str = '') -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path} exists already; choose a new bag directory')
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_custom_data('ehs.namespace', namespace or '/')
        self._writer.open()
        ts = typestore()
        self.connections = {name: self._writer.add_connection(bag_topic(name), msgtype,
                                                              typestore=ts)
                            for name, msgtype in topics.TOPIC_TYPES.items()}
        self.counts = dict.fromkeys(topics.TOPIC_TYPES, 0)

    def write(self, topic: str, data: bytes | memoryview, stamp_ns: int | None = None) -> None:
        """Write one serialized message of a graph topic, stamped from its header by default."""
        self._writer.write(self.connections[topic],
                           cdr_stamp_ns(data) if stamp_ns is None else stamp_ns, data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Finish the MCAP file and write metadata.yaml."""
        self._writer.close()


# Fields read per topic, into EpisodeData columns.
_COLUMNS = {
    topics.MEASUREMENT: (('force_n', 'force_n'), ('p1_pa', 'p1_pa'), ('p2_pa', 'p2_pa')),
    topics.STATE: (('x1_n', 'x1_force_n'), ('x2_n_per_s', 'x2_force_rate_n_per_s'),
                   ('x3_n', 'x3_net_force_n')),
    topics.REFERENCE: (('reference_n', 'force_n'),),
    topics.VALVE_COMMAND: (('voltage_v', 'voltage_v'),),
    topics.GROUND_TRUTH: (('true_force_n', 'x1_force_n'),
                          ('true_x2_n_per_s', 'x2_force_rate_n_per_s'),
                          ('true_x3_n', 'x3_net_force_n')),
}


def _messages_rosbags(path: Path, wanted: dict[str, str]):  # noqa: ANN202 (generator)
    """(graph topic, message) of a complete bag, through rosbags and the bag's own index."""
    with AnyReader([path], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic in wanted]
        for conn, _ts, raw in reader.messages(connections=conns):
            yield wanted[conn.topic], reader.deserialize(raw, conn.msgtype)


def stream_records(path: Path, notes: list[str]):  # noqa: ANN201 (generator)
    """(topic, msgtype, log time [ns], CDR bytes) of every message, in file order.

    For a bag cut short (no summary, a torn last chunk): mcap's stream reader walks the
    records, every message before the tear comes out, and a note says the bag was cut short.
    """
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    files = sorted(Path(path).glob('*.mcap'))
    if not files:
        raise BagError(f'{path} holds no .mcap file')
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    with files[0].open('rb') as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ''))
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    topic, msgtype = channels[rec.channel_id]
                    yield topic, msgtype, rec.log_time, rec.data
        except Exception as exc:  # noqa: BLE001 (a torn record fails in many ways)
            notes.append(f'the bag was cut short ({type(exc).__name__}): read what it holds '
                         'up to its last complete chunk')


def _messages_streamed(path: Path, wanted: dict[str, str], notes: list[str]):  # noqa: ANN202
    """(graph topic, message) of a bag cut short, through :func:`stream_records`."""
    ts = typestore()
    for topic, msgtype, _t, data in stream_records(path, notes):
        if topic in wanted:
            yield wanted[topic], ts.deserialize_cdr(data, msgtype)


def _end_code(value: int) -> EpisodeEnd:
    try:
        return EpisodeEnd(value)
    except ValueError:
        raise BagError(f'episode status with an unknown end code {value}') from None


def read_episode(path: str | os.PathLike) -> EpisodeData:
    """Read an episode bag into per-sample arrays (first message per sample index wins).

    Raises :class:`BagError` if the path is not a readable bag or lacks the measurement or
    reference topic; other missing samples stay NaN and are listed in ``notes``. A bag whose
    writer was killed (no index at the end) is read up to its last complete chunk.
    """
    path = Path(path)
    if not (path / 'metadata.yaml').is_file() and not list(path.glob('*.mcap')):
        raise BagError(f'{path} is not a rosbag2 directory (no metadata.yaml)')
    rows: dict[str, dict[int, tuple]] = {t: {} for t in _COLUMNS}
    stamps: dict[int, int] = {}
    notes: list[str] = []
    wanted = {bag_topic(t): t for t in (*_COLUMNS, topics.EPISODE_STATUS)}
    ended: list = []  # the episode's final status, if the bag has one

    def collect(messages) -> None:  # noqa: ANN001
        for name, msg in messages:
            if name == topics.EPISODE_STATUS:
                if msg.status != 0:  # RUNNING
                    ended[:] = [msg]
                continue
            k = int(msg.sample)
            if k in rows[name]:
                continue  # a retransmitted sample
            rows[name][k] = tuple(getattr(msg, f) for _c, f in _COLUMNS[name])
            if name == topics.MEASUREMENT:
                stamps[k] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    error: Exception | None = BagError('no metadata.yaml')
    if (path / 'metadata.yaml').is_file():
        try:
            collect(_messages_rosbags(path, wanted))
            error = None
        except Exception as exc:  # noqa: BLE001 (rosbags raises many kinds; fall back below)
            error = exc
            for r in rows.values():
                r.clear()
            stamps.clear()
            ended.clear()
    if error is not None:  # no index (a killed writer) or no metadata: stream the file
        try:
            collect(_messages_streamed(path, wanted, notes))
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise BagError(f'cannot read {path}: {error}; streaming it failed too: '
                           f'{exc}') from error
        if not rows[topics.MEASUREMENT]:
            raise BagError(f'cannot read {path}: {error}') from error
    for need in (topics.MEASUREMENT, topics.REFERENCE):
        if not rows[need]:
            raise BagError(f'{path} has no {bag_topic(need)} messages')
    n = max(rows[topics.MEASUREMENT]) + 1
    data = EpisodeData.empty(n)
    data.notes.extend(notes)
    if ended:
        data.end = _end_code(ended[0].end)
        if not data.end.ok:
            data.notes.append(f'episode ended early ({data.end.name}): {ended[0].reason}')
    t0 = stamps.get(0, min(stamps.values()))
    for k, s in stamps.items():
        data.t_s[k] = (s - t0) * 1e-9
    for name, cols in _COLUMNS.items():
        got = rows[name]
        for k, vals in got.items():
            if k < n:
                for (col, _f), v in zip(cols, vals, strict=True):
                    getattr(data, col)[k] = v
        missing = n - len([k for k in got if k < n])
        if missing:
            data.notes.append(f'{bag_topic(name)}: {missing} of {n} samples missing')
    # Samples without a measurement cannot be scored; keep the complete prefix.
    ok = ~(np.isnan(data.t_s) | np.isnan(data.force_n) | np.isnan(data.reference_n))
    if not ok.all():
        last = int(np.argmin(ok))
        data = data.head(last)
        data.notes.append(f'scored the first {last} complete samples')
    return data
