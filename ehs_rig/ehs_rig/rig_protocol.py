"""The UDP protocol between the hardware bridge and a rig's I/O box (DAQ or microcontroller).

One datagram is one packet of 120 bytes, little-endian, SI units::

    offset size field
     0     4   magic          b'EHS1'
     4     1   version        1
     5     1   kind           1 MEASUREMENT (device->bridge), 2 COMMAND (bridge->device),
                              3 HEARTBEAT (either way: link alive, 0 V),
                              4 RESET (bridge->device)
     6     2   flags          bit 0 SAFE_HOLD: 0 V by the bridge's supervisor
                              bit 1 DEVICE_WATCHDOG: the device holds 0 V, no command in time
                              bit 2 RESET_DONE: first measurement after a RESET
     8     8   sequence       u64, per sender, +1 for every packet sent
    16     8   timestamp_ns   u64, sender's monotonic clock [ns]
    24     8   ref            u64: MEASUREMENT the device's sample counter; COMMAND the
                              sample counter of the measurement it answers; RESET its
                              number (never 0, the same in every retry of it)
    32     8   a              f64: MEASUREMENT force [N]; COMMAND valve voltage [V];
                              RESET initial force [N]
    40     8   b              f64: MEASUREMENT P1 [Pa]
    48     8   c              f64: MEASUREMENT P2 [Pa]
    56     8   d              f64: MEASUREMENT voltage the valve holds [V]
    64     8   ack            u64: MEASUREMENT with RESET_DONE: the ref of the RESET it answers
    72    16   reserved       zero
    88    32   mac            HMAC-SHA256 of bytes 0..87 with the shared key

A receiver (:class:`PacketFilter`) drops and counts: packets from any address but the
configured peer, malformed ones, ones without a MAC (88-byte datagrams), forged ones (wrong
MAC), copies of a sequence number seen within the last 64 (duplicates), older ones (replays),
out-of-order ones (an older sequence arriving after a newer: stale, never passed on) and late
ones (older than ``max_age_s`` by the sender's clock, offset-corrected: :class:`ClockOffset`
follows a sender's clock that drifts from ours). Gaps count as lost.
Senders number from their wall clock in microseconds, so a restarted peer carries on above
its old numbers (a jump of more than 0.1 s of numbering counts as a restart, not as losses).
A device without a clock that restarts numbers lower: its packets count as replays until one
answers the RESET the receiver awaits (``expect_reset``: RESET_DONE, ``ack`` its number); the
receiver then takes that numbering as the device's, a restart (the numbers it left behind
stay replays).
Pure Python (hmac, struct), no rclpy.
"""
from __future__ import annotations

import hashlib
import hmac
import math
import socket
import struct
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

MAGIC = b'EHS1'
VERSION = 1
MEASUREMENT, COMMAND, HEARTBEAT, RESET = 1, 2, 3, 4
KINDS = (MEASUREMENT, COMMAND, HEARTBEAT, RESET)
SAFE_HOLD, DEVICE_WATCHDOG, RESET_DONE = 1, 2, 4

_BODY = struct.Struct('<4sBBHQQQddddQ16x')
BODY_SIZE = _BODY.size            # 88
MAC_SIZE = hashlib.sha256().digest_size
PACKET_SIZE = BODY_SIZE + MAC_SIZE  # 120
WINDOW = 64                       # sequence numbers remembered for duplicate detection
RESTART_GAP = 100_000            # a jump this large is a restarted peer (0.1 s of numbering)
MIN_KEY_BYTES = 16
# The sender's clock offset is the quickest delivery seen over this window: long enough to
# hold a quick packet at any load, short enough that a crystal 300 ppm off moves it by only
# 0.3 ms meanwhile (a max_age of one 1 ms period keeps 0.7 ms for the link's jitter).
OFFSET_WINDOW_S = 1.0

# The default addresses on loopback: the bridge and a simulated device on one machine.
DEVICE_ADDRESS = ('127.0.0.1', 47111)
BRIDGE_ADDRESS = ('127.0.0.1', 47110)


class ProtocolError(ValueError):
    """A key or an endpoint that cannot be used; the message says why."""


class Packet(NamedTuple):
    """One decoded packet (see the module docstring for the fields)."""

    kind: int
    flags: int
    sequence: int
    timestamp_ns: int
    ref: int
    a: float = 0.0
    b: float = 0.0
    c: float = 0.0
    d: float = 0.0
    ack: int = 0


def load_key(path: str | Path) -> bytes:
    """The shared HMAC key from a file (raw bytes, surrounding whitespace stripped).

    Refused when missing, shorter than 16 bytes, or readable by others than the owner.
    """
    p = Path(path)
    if not str(path) or not p.is_file():
        raise ProtocolError(f'key file {str(path)!r} does not exist: create one with '
                            f'`head -c 32 /dev/urandom | base64 > KEY && chmod 600 KEY`')
    if p.stat().st_mode & 0o077:
        raise ProtocolError(f'key file {p} is readable by group or others: chmod 600 {p}')
    key = p.read_bytes().strip()
    if len(key) < MIN_KEY_BYTES:
        raise ProtocolError(f'key file {p} holds {len(key)} bytes; need >= {MIN_KEY_BYTES}')
    return key


def encode(packet: Packet, key: bytes) -> bytes:
    """The datagram of ``packet``, authenticated with ``key``."""
    body = _BODY.pack(MAGIC, VERSION, packet.kind, packet.flags, packet.sequence,
                      packet.timestamp_ns, packet.ref, packet.a, packet.b, packet.c, packet.d,
                      packet.ack)
    return body + hmac.new(key, body, hashlib.sha256).digest()


@dataclass
class LinkCounters:
    """What one receiver saw, by outcome."""

    accepted: int = 0
    lost: int = 0
    duplicated: int = 0
    replayed: int = 0
    out_of_order: int = 0
    late: int = 0
    forged: int = 0
    unauthenticated: int = 0
    malformed: int = 0
    wrong_source: int = 0
    restarts: int = 0         # the peer came back with a new numbering (not a drop)

    def dropped(self) -> int:
        """Every packet received and not passed on."""
        return (self.duplicated + self.replayed + self.out_of_order + self.late + self.forged
                + self.unauthenticated + self.malformed + self.wrong_source)


class ClockOffset:
    """The offset of a sender's clock from ours: the smallest delay (arrival minus the
    sender's stamp) over the last :data:`OFFSET_WINDOW_S` of arrivals [ns].

    The all-time minimum would never move again once a quick packet set it, so a sender
    whose clock runs slow (a crystal 50 ppm off drifts 1 ms in 20 s) would soon have every
    packet taken for late; the windowed minimum follows the drift either way. A sliding-window
    minimum over a monotone deque (amortised O(1)): written here, as no kept library offers a
    streaming one.
    """

    def __init__(self, window_ns: int = round(OFFSET_WINDOW_S * 1e9)) -> None:
        self.window_ns = window_ns
        self._candidates: deque[tuple[int, int]] = deque()  # (arrival, delay), delays rising

    def add(self, arrival_ns: int, delay_ns: int) -> int:
        """Take one arrival; returns the offset now [ns]."""
        c = self._candidates
        while c and c[-1][1] >= delay_ns:
            c.pop()
        c.append((arrival_ns, delay_ns))
        while c[0][0] < arrival_ns - self.window_ns:
            c.popleft()
        return c[0][1]

    @property
    def ns(self) -> float:
        """The offset [ns] (inf before the first arrival)."""
        return self._candidates[0][1] if self._candidates else math.inf


@dataclass
class PacketFilter:
    """Authenticates and orders the packets from one peer; only fresh ones pass."""

    key: bytes
    peer: tuple[str, int]
    max_age_s: float = math.inf
    counters: LinkCounters = field(default_factory=LinkCounters)
    _highest: int = -1
    _seen: int = 0          # bit i set: sequence _highest - i was received
    _offset: ClockOffset = field(default_factory=ClockOffset)  # the sender clock's offset
    # The last packet dropped as late: its flags still tell the receiver something (a
    # device's reset acknowledgement must not be lost because the bridge read it late).
    last_late: Packet | None = None
    # The number of the RESET awaited (0: none): its authentic acknowledgement is taken even
    # from a device that restarted and numbers below what it sent before.
    expect_reset: int = 0
    _retired: int = -1      # the highest number of the numbering before such a restart

    def accept(self, data: bytes, source: tuple[str, int], now_ns: int) -> Packet | None:
        """The packet if it is authentic, new, in order and fresh; else None (counted)."""
        c = self.counters
        if (source[0], source[1]) != self.peer:
            c.wrong_source += 1
            return None
        if len(data) == BODY_SIZE and data[:4] == MAGIC:
            c.unauthenticated += 1
            return None
        if len(data) != PACKET_SIZE or data[:4] != MAGIC:
            c.malformed += 1
            return None
        body, mac = data[:BODY_SIZE], data[BODY_SIZE:]
        if not hmac.compare_digest(mac, hmac.new(self.key, body, hashlib.sha256).digest()):
            c.forged += 1
            return None
        _, version, kind, flags, seq, stamp, ref, a, b, cc, d, ack = _BODY.unpack(body)
        if version != VERSION or kind not in KINDS:
            c.malformed += 1
            return None
        if (self.expect_reset and kind == MEASUREMENT and flags & RESET_DONE
                and ack == self.expect_reset and seq <= self._highest):
            c.restarts += 1  # restarted below its old numbers: this is its numbering now
            self._retired = max(self._retired, self._highest)
            self._highest = -1
        if not self._in_order(seq):
            return None
        # The sender's clock is offset from ours by the quickest delivery seen lately.
        delay = now_ns - stamp
        offset = self._offset.add(now_ns, delay)
        packet = Packet(kind, flags, seq, stamp, ref, a, b, cc, d, ack)
        if (delay - offset) * 1e-9 > self.max_age_s:
            c.late += 1
            self.last_late = packet  # authentic and in order, only too old to act on
            return None
        c.accepted += 1
        return packet

    def numbering(self) -> tuple[int, int, int | None]:
        """(highest sequence passed (-1: none), bit i: highest - i was received, the sender
        clock's offset [ns] (None: nothing came yet)): what a loop that takes the link over
        goes on from (:meth:`go_on_from`)."""
        offset = self._offset.ns
        return self._highest, self._seen, int(offset) if math.isfinite(offset) else None

    def go_on_from(self, highest: int, seen: int, offset_ns: int | None, now_ns: int) -> None:
        """Take the numbering and clock offset another receiver of this link left (the
        offset as an arrival at ``now_ns``)."""
        self._highest, self._seen = highest, seen
        if offset_ns is not None:
            self._offset.add(now_ns, offset_ns)

    def age_s(self, packet: Packet, now_ns: int) -> float:
        """How long ``packet`` took beyond the quickest delivery seen from this peer [s]."""
        return max(0.0, (now_ns - packet.timestamp_ns - self._offset.ns) * 1e-9)

    def _in_order(self, seq: int) -> bool:
        c = self.counters
        if seq > self._highest:
            gap = seq - self._highest - 1 if self._highest >= 0 else 0
            if gap > RESTART_GAP and seq <= self._retired:
                c.replayed += 1  # a packet of the numbering the device left at its restart
                return False
            fresh = self._highest < 0 or gap > RESTART_GAP
            if gap > RESTART_GAP:
                c.restarts += 1  # the peer restarted (numbering from its clock): not losses
                gap = 0
            c.lost += gap
            # Before the first packet of a numbering nothing is expected: older numbers count
            # as already seen (none of them was counted lost).
            self._seen = (1 << WINDOW) - 1 if fresh else \
                ((self._seen << (seq - self._highest)) | 1) & ((1 << WINDOW) - 1)
            self._highest = seq
            return True
        back = self._highest - seq
        if back >= WINDOW:
            c.replayed += 1
        elif self._seen >> back & 1:
            c.duplicated += 1
        else:
            # It was counted lost when the gap appeared; it came, but after a newer one.
            self._seen |= 1 << back
            c.lost -= 1
            c.out_of_order += 1
        return False


def _first_sequence() -> int:
    """Wall-clock microseconds: a restarted sender numbers above anything it sent before."""
    return time.time_ns() // 1000


@dataclass
class Sender:
    """Numbers and authenticates the packets of one endpoint.

    Numbering starts at the wall clock in microseconds, so that a sender restarted with the
    same key is not taken for a replay of its old packets (it sends far fewer than one packet
    per microsecond), and an old packet stays a replay after the restart.
    """

    key: bytes
    sequence: int = field(default_factory=_first_sequence)

    def packet(self, kind: int, now_ns: int, ref: int = 0, a: float = 0.0, b: float = 0.0,
               c: float = 0.0, d: float = 0.0, flags: int = 0, ack: int = 0) -> bytes:
        """The next datagram."""
        self.sequence += 1
        return encode(Packet(kind, flags, self.sequence, now_ns, ref, a, b, c, d, ack),
                      self.key)


def check_endpoint(host: str, port: int, what: str) -> tuple[str, int]:
    """An explicit IPv4 address and port; the wildcard address is refused."""
    import ipaddress
    try:
        addr = ipaddress.IPv4Address(host)
    except ValueError:
        raise ProtocolError(f'{what} host must be an IPv4 address, got {host!r}') from None
    if addr.is_unspecified:
        raise ProtocolError(f'{what} host {host} is the wildcard address: bind to the one '
                            f'interface that faces the rig')
    if not 0 < port < 65536:
        raise ProtocolError(f'{what} port must be 1..65535, got {port}')
    return str(addr), port


def kernel_udp_port() -> int:
    """A UDP port on 127.0.0.1 the kernel picked (an ephemeral one), free a moment ago: for a
    socket of a test or a warm-up, never one of the ROS domain's slice that the graphs' ports
    come from (``ehs_episodes.processes.free_udp_port``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])
