"""Episode bags: rosbag2 directories (metadata.yaml + one .mcap file, ros2msg schemas).

Written by the recorder node with the ``mcap`` writer (small chunks: a killed recorder loses
little); read back here with ``rosbags`` (or, cut short, mcap's stream reader) into
:class:`~ehs_episodes.episode.EpisodeData`. No rclpy import: bags can be scored anywhere.
"""
from __future__ import annotations

import json
import os
import struct
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rosbags.highlevel import AnyReader
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from ehs_common import topics
from ehs_common.outcomes import EpisodeEnd
from ehs_common.parameters import setting
from ehs_episodes.episode import EpisodeData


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
    add: dict[str, Any] = {}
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
    return int(sec) * 1_000_000_000 + int(nsec)


# The QoS each topic is published with (ehs_common.ros_shell), as recorded in the bag so
# that a player can offer it again (a test compares these with the nodes' profiles).
_LOOP_QOS = Qos(QosHistory.KEEP_LAST, topics.LOOP_HISTORY_DEPTH, QosReliability.RELIABLE,
                QosDurability.VOLATILE, *(QosTime(0, 0),) * 2, QosLiveliness.AUTOMATIC,
                QosTime(0, 0), False)
_LATCHED_QOS = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE,
                   QosDurability.TRANSIENT_LOCAL, *(QosTime(0, 0),) * 2, QosLiveliness.AUTOMATIC,
                   QosTime(0, 0), False)
_DIAGNOSTICS_QOS = _LOOP_QOS._replace(depth=10)
TOPIC_QOS = {name: _LOOP_QOS for name in topics.TOPIC_TYPES} | {
    topics.EPISODE_STATUS: _LATCHED_QOS, topics.DIAGNOSTICS: _DIAGNOSTICS_QOS}

# A recorder killed mid-episode loses what is not yet in a finished chunk, plus what it had
# received and not yet written. At 1 kHz the loop's topics take ~0.8 kB a sample, so 4 KiB
# chunks hold ~5 ms of samples (the target: lose at most 50 ms; 16 KiB chunks lost up to
# 98 ms in bench/recorder_kill.py, the recorder's backlog on top of the chunk); the file is
# unbuffered, so each finished chunk is in the OS at once.
CHUNK_BYTES = 4 * 1024
# A stamp this far from the wall clock is simulated time: its log time is moved (write()).
SIMULATED_STAMP_NS = 86_400 * 10**9


@dataclass(frozen=True)
class RecorderOptions:
    """The recorder node's parameters."""

    chunk_size_bytes: int = setting(CHUNK_BYTES, 'MCAP chunk size [bytes]: a killed recorder '
                                    'loses at most the chunk being filled (4 KiB: ~5 ms of '
                                    'samples at 1 kHz)', 1024, 64 * 2**20)


class _UnbufferedFile:
    """A file whose every write reaches the OS at once (a SIGKILL loses none of it).

    Not an ``io.RawIOBase``: the mcap writer wraps those in a buffer of its own, which it
    neither flushes per chunk nor at the end.
    """

    def __init__(self, path: Path) -> None:
        self._f = open(path, 'wb', buffering=0)  # noqa: SIM115 (closed in close())
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            view = view[self._f.write(view):]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is held here."""

    def close(self) -> None:
        self._f.close()


class EpisodeBagWriter:
    """A rosbag2 directory with one MCAP file (ros2msg schemas, CDR) for the graph's topics.

    Written with the ``mcap`` writer in chunks of ``chunk_bytes``; ``episode`` (the episode's
    options, gains included) goes into the file as an MCAP metadata record at the start, so
    that even a bag cut short says what it recorded. ``metadata.yaml`` is written on close.
    """

    def __init__(self, path: str | os.PathLike[str], namespace: str = '',
                 episode: dict[str, Any] | None = None, chunk_bytes: int = CHUNK_BYTES) -> None:
        from mcap.writer import CompressionType, Writer
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path} exists already; choose a new bag directory')
        self.path.mkdir(parents=True)
        self._file_name = f'{self.path.name}_0.mcap'
        self._file = _UnbufferedFile(self.path / self._file_name)
        # (the mcap writer needs only write() and tell(), which _UnbufferedFile has)
        self._mcap = Writer(self._file, chunk_size=chunk_bytes,  # type: ignore[arg-type]
                            compression=CompressionType.NONE)
        self._mcap.start(profile='ros2', library='ehs')
        self.custom_data = {'ehs.namespace': namespace or '/'}
        if episode is not None:
            self.custom_data['ehs.episode'] = json.dumps(episode)
        self._mcap.add_metadata('ehs', self.custom_data)
        ts = typestore()
        self.connections: dict[str, int] = {}
        self._meta = []
        for name, msgtype in topics.TOPIC_TYPES.items():
            msgdef, _ = ts.generate_msgdef(msgtype, ros_version=2)
            schema = self._mcap.register_schema(name=msgtype, encoding='ros2msg',
                                                data=msgdef.encode())
            qos = dump_qos_v9([TOPIC_QOS[name]])
            self.connections[name] = self._mcap.register_channel(
                topic=bag_topic(name), message_encoding='cdr', schema_id=schema,
                metadata={'offered_qos_profiles': yaml.safe_dump(qos)})
            self._meta.append((name, msgtype, qos, ts.hash_rihs01(msgtype)))
        self.counts = dict.fromkeys(topics.TOPIC_TYPES, 0)
        self._t_min, self._t_max = 2**63 - 1, 0
        self.log_time_offset_ns: int | None = None  # set by the first simulated-time stamp
        self._opened_ns = time.time_ns()

    def write(self, topic: str, data: bytes | memoryview, stamp_ns: int | None = None) -> None:
        """Write one serialized message of a graph topic, stamped from its header by default.

        Log times are on the wall clock: a lockstep episode's stamps are simulated time from
        0, which viewers would show as 1970, so a stamp more than a day from the wall clock is
        moved by one offset (the wall clock at the first such message minus its stamp),
        recorded as ``ehs.log_time_offset_ns``; stamps already on the wall clock (a realtime
        rig's) stay. Header stamps keep the graph's time.
        """
        t = cdr_stamp_ns(data) if stamp_ns is None else stamp_ns
        if abs(self._opened_ns - t) > SIMULATED_STAMP_NS:
            if self.log_time_offset_ns is None:
                self.log_time_offset_ns = time.time_ns() - t
            t += self.log_time_offset_ns
        self._mcap.add_message(self.connections[topic], t, bytes(data), t)
        self.counts[topic] += 1
        self._t_min, self._t_max = min(self._t_min, t), max(self._t_max, t)

    def close(self) -> None:
        """Finish the MCAP file (summary, index) and write metadata.yaml."""
        self.custom_data['ehs.log_time_offset_ns'] = str(self.log_time_offset_ns or 0)
        self._mcap.add_metadata('ehs.time', {
            'log_time_offset_ns': self.custom_data['ehs.log_time_offset_ns']})
        self._mcap.finish()  # type: ignore[no-untyped-call]  # (mcap's writer is untyped)
        self._file.close()
        total = sum(self.counts.values())
        start = self._t_min if total else 0
        duration = max(0, self._t_max - self._t_min) if total else 0
        info = {
            'version': 9, 'storage_identifier': 'mcap',
            'relative_file_paths': [self._file_name],
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': total,
            'topics_with_message_count': [
                {'topic_metadata': {'name': bag_topic(name), 'type': msgtype,
                                    'serialization_format': 'cdr',
                                    'offered_qos_profiles': qos,
                                    'type_description_hash': rihs01},
                 'message_count': self.counts[name]}
                for name, msgtype, qos, rihs01 in self._meta],
            'compression_format': '', 'compression_mode': '',
            'files': [{'path': self._file_name, 'starting_time': {
                'nanoseconds_since_epoch': start}, 'duration': {'nanoseconds': duration},
                'message_count': total}],
            'custom_data': self.custom_data, 'ros_distro': 'jazzy'}
        tmp = self.path / 'metadata.yaml.tmp'
        tmp.write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False))
        tmp.replace(self.path / 'metadata.yaml')


def episode_options(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The episode options a bag was recorded with (``ehs.episode``), or None.

    From metadata.yaml, else from the MCAP metadata record (a bag cut short has no
    metadata.yaml).
    """
    path = Path(path)
    meta = path / 'metadata.yaml'
    if meta.is_file():
        info = yaml.safe_load(meta.read_text()).get('rosbag2_bagfile_information', {})
        text = (info.get('custom_data') or {}).get('ehs.episode')
        return json.loads(text) if text else None
    from mcap.records import Metadata
    try:
        for rec in mcap_records(path, []):
            if isinstance(rec, Metadata) and 'ehs.episode' in rec.metadata:
                return dict(json.loads(rec.metadata['ehs.episode']))
    except BagError:  # no .mcap file
        return None
    return None


# Fields read per topic, into EpisodeData columns.
_COLUMNS = {
    topics.MEASUREMENT: (('force_n', 'force_n'), ('p1_pa', 'p1_pa'), ('p2_pa', 'p2_pa'),
                         ('applied_v', 'valve_applied_v'), ('rig_sample', 'rig_sample')),
    topics.STATE: (('x1_n', 'x1_force_n'), ('x2_n_per_s', 'x2_force_rate_n_per_s'),
                   ('x3_n', 'x3_net_force_n')),
    topics.REFERENCE: (('reference_n', 'force_n'),),
    topics.VALVE_COMMAND: (('voltage_v', 'voltage_v'),),
    topics.GROUND_TRUTH: (('true_force_n', 'x1_force_n'),
                          ('true_x2_n_per_s', 'x2_force_rate_n_per_s'),
                          ('true_x3_n', 'x3_net_force_n')),
}


def _messages_rosbags(path: Path, wanted: dict[str, str]) -> Iterator[tuple[str, Any]]:
    """(graph topic, message) of a complete bag, through rosbags and the bag's own index."""
    with AnyReader([path], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic in wanted]
        for conn, _ts, raw in reader.messages(connections=conns):
            yield wanted[conn.topic], reader.deserialize(raw, conn.msgtype)


class ReadNotes(list[str]):
    """What a reader noticed, in words; ``cut_short``: the bag ends in a torn record."""

    cut_short = False


def mcap_records(path: Path, notes: list[str]) -> Iterator[Any]:
    """Every record of the bag's MCAP file, in file order, through mcap's stream reader: a bag
    cut short (no summary, a torn last chunk) gives every record before the tear, and a note
    says it was cut short (``notes.cut_short`` for :class:`ReadNotes`). Raises BagError
    without an .mcap file."""
    from mcap.stream_reader import StreamReader
    files = sorted(Path(path).glob('*.mcap'))
    if not files:
        raise BagError(f'{path} holds no .mcap file')
    with files[0].open('rb') as f:
        try:
            yield from StreamReader(f, skip_magic=False).records
        except Exception as exc:  # noqa: BLE001 (a torn record fails in many ways)
            notes.append(f'the bag was cut short ({type(exc).__name__}): read what it holds '
                         'up to its last complete chunk')
            if isinstance(notes, ReadNotes):
                notes.cut_short = True


def stream_records(path: Path, notes: list[str], schemas_out: dict[str, str] | None = None
                   ) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, msgtype, log time [ns], CDR bytes) of every message, in file order.

    For a bag cut short (no summary, a torn last chunk): mcap's stream reader walks the
    records, every message before the tear comes out, and a note says the bag was cut short.
    ``schemas_out`` receives each type's definition as the bag holds it (msgtype -> text).
    """
    from mcap.records import Channel, Message, Schema
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    for rec in mcap_records(path, notes):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec.name
            if schemas_out is not None and rec.encoding == 'ros2msg':
                schemas_out[rec.name] = rec.data.decode()
        elif isinstance(rec, Channel):
            channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ''))
        elif isinstance(rec, Message) and rec.channel_id in channels:
            topic, msgtype = channels[rec.channel_id]
            yield topic, msgtype, rec.log_time, rec.data


def _messages_streamed(path: Path, wanted: dict[str, str],
                       notes: list[str]) -> Iterator[tuple[str, Any]]:
    """(graph topic, message) of a bag cut short, through :func:`stream_records`."""
    # The bag's own definitions, as rosbags' AnyReader uses them for complete bags: a bag
    # recorded before a message gained a field reads as it was written.
    defs: dict[str, str] = {}
    ts, known = typestore(), 0
    for topic, msgtype, _t, data in stream_records(path, notes, defs):
        if len(defs) != known:
            known = len(defs)
            own: dict[str, Any] = {}
            for name, text in defs.items():
                own.update(get_types_from_msg(text, name))
            ts = get_typestore(Stores.EMPTY)
            ts.register({k: v for k, v in typestore().fielddefs.items() if k not in own} | own)
        if topic in wanted:
            yield wanted[topic], ts.deserialize_cdr(data, msgtype)


def _end_code(value: int) -> EpisodeEnd:
    try:
        return EpisodeEnd(value)
    except ValueError:
        raise BagError(f'episode status with an unknown end code {value}') from None


def read_episode(path: str | os.PathLike[str]) -> EpisodeData:
    """Read an episode bag into per-sample arrays (first message per sample index wins).

    Raises :class:`BagError` if the path is not a readable bag or lacks the measurement or
    reference topic; other missing samples stay NaN and are listed in ``notes``. A bag whose
    writer was killed (no index at the end) is read up to its last complete chunk.
    """
    path = Path(path)
    if not (path / 'metadata.yaml').is_file() and not list(path.glob('*.mcap')):
        raise BagError(f'{path} is not a rosbag2 directory (no metadata.yaml)')
    notes = ReadNotes()
    got = _read_samples(path, notes)
    for need in (topics.MEASUREMENT, topics.REFERENCE):
        if not got.rows[need]:
            raise BagError(f'{path} has no {bag_topic(need)} messages')
    return _episode_of(got, notes)


@dataclass
class _Samples:
    """What a bag holds, per topic and sample index, before it is put on one grid."""

    rows: dict[str, dict[int, tuple[Any, ...]]] = field(
        default_factory=lambda: {t: {} for t in _COLUMNS})
    stamps: dict[int, int] = field(default_factory=dict)  # each measurement's stamp [ns]
    ended: list[Any] = field(default_factory=list)  # the episode's final status, if any

    def collect(self, messages: Iterable[tuple[str, Any]]) -> None:
        """Take (topic, message) pairs; the first message of a sample wins."""
        for name, msg in messages:
            if name == topics.EPISODE_STATUS:
                if msg.status != 0:  # RUNNING
                    self.ended[:] = [msg]
                continue
            k = int(msg.sample)
            if k in self.rows[name]:
                continue  # a retransmitted sample
            # (a field the bag's definition lacks, e.g. in an older bag, stays NaN)
            self.rows[name][k] = tuple(getattr(msg, f, np.nan) for _c, f in _COLUMNS[name])
            if name == topics.MEASUREMENT:
                self.stamps[k] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _read_samples(path: Path, notes: ReadNotes) -> _Samples:
    """The bag's samples through its index (rosbags), or by streaming the file when it has no
    index (a killed writer) or no metadata."""
    wanted = {bag_topic(t): t for t in (*_COLUMNS, topics.EPISODE_STATUS)}
    error: Exception | None = BagError('no metadata.yaml')
    got = _Samples()
    if (path / 'metadata.yaml').is_file():
        try:
            got.collect(_messages_rosbags(path, wanted))
            return got
        except Exception as exc:  # noqa: BLE001 (rosbags raises many kinds; fall back below)
            error = exc
            got = _Samples()
    try:
        got.collect(_messages_streamed(path, wanted, notes))
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise BagError(f'cannot read {path}: {error}; streaming it failed too: '
                       f'{exc}') from error
    if not got.rows[topics.MEASUREMENT]:
        raise BagError(f'cannot read {path}: {error}') from error
    return got


def _episode_of(got: _Samples, notes: ReadNotes) -> EpisodeData:
    """The samples on one grid from sample 0, the complete prefix kept, with the notes."""
    n = max(got.rows[topics.MEASUREMENT]) + 1
    data = EpisodeData.empty(n)
    data.notes.extend(notes)
    data.cut_short = notes.cut_short
    if got.ended:
        data.end = _end_code(got.ended[0].end)
        if not data.end.ok:
            data.notes.append(f'episode ended early ({data.end.name}): {got.ended[0].reason}')
    t0 = got.stamps.get(0, min(got.stamps.values()))
    for k, s in got.stamps.items():
        data.t_s[k] = (s - t0) * 1e-9
    for name, cols in _COLUMNS.items():
        rows = got.rows[name]
        for k, vals in rows.items():
            if k < n:
                for (col, _f), v in zip(cols, vals, strict=True):
                    getattr(data, col)[k] = v
        missing = n - len([k for k in rows if k < n])
        if missing:
            data.notes.append(f'{bag_topic(name)}: {missing} of {n} samples missing')
    # Samples without a measurement cannot be scored; keep the complete prefix.
    ok = ~(np.isnan(data.t_s) | np.isnan(data.force_n) | np.isnan(data.reference_n))
    if not ok.all():
        last = int(np.argmin(ok))
        data = data.head(last)
        data.notes.append(f'scored the first {last} complete samples')
    return data
