"""What ``ros2 bag info`` tells about a bag, for any rosbag2/MCAP directory, cut short or not.

Read record by record (``bag_io.mcap_records``: a bag whose writer was killed, without summary
or metadata.yaml, is described up to its last complete chunk and said to be cut short). No
rclpy.
"""
from __future__ import annotations

import datetime
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ehs_episodes.bag_io import BagError, ReadNotes, mcap_records


@dataclass
class TopicInfo:
    """One topic of a bag."""

    name: str
    msgtype: str
    count: int = 0
    qos: str = ''          # the offered QoS profile, in words


@dataclass
class BagInfo:
    """A bag's files, size, time span, topics and what it was recorded with."""

    path: Path
    files: list[str]
    size_bytes: int
    start_ns: int
    end_ns: int
    topics: list[TopicInfo]
    cut_short: bool
    log_time_offset_ns: int = 0   # log time minus header stamp (simulated-time episodes)
    episode: dict[str, Any] | None = None   # the episode options it was recorded with
    notes: list[str] = field(default_factory=list)

    @property
    def messages(self) -> int:
        """Messages in all topics."""
        return sum(t.count for t in self.topics)

    @property
    def duration_s(self) -> float:
        """From the first message's log time to the last one's [s]."""
        return max(0, self.end_ns - self.start_ns) * 1e-9

    def format(self) -> str:
        """The report, in ``ros2 bag info``'s layout."""
        def when(ns: int) -> str:
            t = datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.timezone.utc)
            return f'{t:%b %d %Y %H:%M:%S}.{ns % 10**9 // 10**6:03d} UTC ({ns * 1e-9:.9f})'
        lines = [f'Files:             {", ".join(self.files)}',
                 f'Bag size:          {_size(self.size_bytes)}',
                 'Storage id:        mcap',
                 f'Duration:          {self.duration_s:.9f}s',
                 f'Start:             {when(self.start_ns)}',
                 f'End:               {when(self.end_ns)}',
                 f'Messages:          {self.messages}',
                 'Cut short:         ' + ('yes (read up to its last complete chunk)'
                                              if self.cut_short else 'no')]
        if self.log_time_offset_ns:
            lines.append(f'Log time offset:   {self.log_time_offset_ns} ns (log time = header '
                         'stamp + offset: the episode ran in simulated time)')
        for i, t in enumerate(self.topics):
            head = 'Topic information: ' if i == 0 else ' ' * 19
            lines.append(f'{head}Topic: {t.name} | Type: {t.msgtype} | Count: {t.count} | '
                         f'Serialization Format: cdr | QoS: {t.qos or "not recorded"}')
        if self.episode:
            e = self.episode
            lines.append(f'Episode:           {e.get("reference")}, gains '
                         f'{e.get("gains")}, mode {e.get("mode")}, {e.get("duration_s")} s at '
                         f'{e.get("period_s")} s, noise {e.get("noise")}, seed {e.get("seed")}')
        lines += [f'Note:              {n}' for n in self.notes]
        return '\n'.join(lines)


def _size(n: int) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if n < 1024 or unit == 'GiB':
            return f'{n:.1f} {unit}' if unit != 'B' else f'{n} B'
        n /= 1024  # type: ignore[assignment]
    return f'{n} B'


def _qos_words(text: str) -> str:
    """rosbag2's offered_qos_profiles YAML as 'reliable, transient_local, keep_last 1'."""
    try:
        p = (yaml.safe_load(text) or [])[0]
        words = [str(p['reliability']), str(p['durability']), str(p['history'])]
    except (yaml.YAMLError, IndexError, KeyError, TypeError):
        return ''
    return ', '.join(words) + (f' {p.get("depth")}' if words[2] == 'keep_last' else '')


def bag_info(path: str | Path) -> BagInfo:
    """Describe the bag at ``path`` (raises BagError if it is not one)."""
    from mcap.records import Channel, Message, Metadata, Schema
    path = Path(path)
    files = sorted(path.glob('*.mcap'))
    if not files:
        raise BagError(f'{path} is not a rosbag2 directory (no .mcap file)')
    schemas: dict[int, str] = {}
    channels: dict[int, TopicInfo] = {}
    start, end = 2**63 - 1, 0
    meta: dict[str, str] = {}
    notes = ReadNotes()
    for rec in mcap_records(path, notes):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec.name
        elif isinstance(rec, Channel) and rec.id not in channels:  # (the summary repeats them)
            qos = _qos_words(rec.metadata.get('offered_qos_profiles', ''))
            channels[rec.id] = TopicInfo(rec.topic, schemas.get(rec.schema_id, ''), 0, qos)
        elif isinstance(rec, Message) and rec.channel_id in channels:
            channels[rec.channel_id].count += 1
            start, end = min(start, rec.log_time), max(end, rec.log_time)
        elif isinstance(rec, Metadata):
            meta.update(rec.metadata)
    if not (path / 'metadata.yaml').is_file() and not notes.cut_short:
        notes.append('no metadata.yaml (the writer did not close the bag)')
    episode = json.loads(meta['ehs.episode']) if 'ehs.episode' in meta else None
    return BagInfo(path, [p.name for p in files], sum(p.stat().st_size for p in files),
                   start if start <= end else 0, end,
                   sorted(channels.values(), key=lambda t: t.name), notes.cut_short,
                   int(meta.get('log_time_offset_ns', 0) or 0), episode, list(notes))
