"""The bridge's view of a rig's I/O: a small driver interface, and its UDP implementation.

A driver delivers fresh measurements and takes valve commands; everything about the wire
(addresses, authentication, ordering, staleness) stays behind it. The bridge node needs only
:class:`RigDriver`; :class:`UdpDriver` speaks :mod:`.rig_protocol`. No rclpy.
"""
from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable
from typing import NamedTuple, Protocol

from ehs_rig import rig_protocol as rp


class RigSample(NamedTuple):
    """One fresh measurement from the rig (SI units)."""

    device_sample: int   # the device's own sample counter (echoed in the command)
    force_n: float
    p1_pa: float
    p2_pa: float
    valve_v: float       # what the valve holds, as the device reports it [V]
    device_watchdog: bool  # the device holds 0 V: no command came in time
    reset_done: bool     # the acknowledgement of the reset request awaited
    fresh: bool = True   # False: authentic and in order but too old to forward (late)
    age_s: float = 0.0   # how long it took to arrive, beyond the quickest delivery seen [s]


class LinkState(NamedTuple):
    """Where a driver's link stands, for a loop that takes the socket over for an episode
    (:meth:`UdpDriver.hand_over`) and gives it back (:meth:`UdpDriver.take_back`)."""

    fd: int              # the connected socket's descriptor
    key: bytes
    max_age_ns: int      # -1: no limit
    highest: int         # the receiver's highest sequence number passed (-1: none yet)
    seen: int            # bit i: sequence highest - i was received
    offset_ns: int | None  # the device clock's offset from ours (the quickest delivery) [ns]
    #                        (None: nothing came yet)
    sequence: int        # the number of the last packet sent
    expect_reset: int = 0  # the number of the RESET whose acknowledgement is awaited (0: none)


class RigDriver(Protocol):
    """What the bridge needs from a rig's I/O."""

    def receive(self, timeout_s: float) -> RigSample | None:
        """The next authentic in-order measurement (``fresh`` False when too old to forward),
        or None after ``timeout_s`` or a dropped packet."""

    def command(self, voltage_v: float, device_sample: int, safe_hold: bool = False) -> None:
        """Send a valve command answering ``device_sample`` (0 V with safe_hold: a fault)."""

    def reset(self, initial_force_n: float) -> None:
        """Ask the rig to come to rest at a force (a simulated one does; a real one may home)."""

    def retry_reset(self) -> None:
        """Ask again, as the same request (a rig that obeyed it acknowledges, and stays)."""

    def counters(self) -> dict[str, int]:
        """Link statistics for diagnostics."""

    def close(self) -> None:
        """Release the I/O (the device's watchdog then holds the valve)."""


class UdpDriver:
    """:class:`RigDriver` over the authenticated UDP protocol of :mod:`.rig_protocol`.

    Binds to exactly ``bind`` (the wildcard address is refused) and is connected to
    ``device``: the kernel delivers packets from that address only. Measurements older than
    ``max_age_s`` are dropped as stale. ``clock_ns`` stamps what is sent and dates what
    arrives (monotonic [ns]; tests inject their own).
    """

    RECEIVE_BUFFER_BYTES = 1 << 20  # ~1 s of the device's packets at 1 kHz, with overhead

    def __init__(self, key: bytes, bind: tuple[str, int], device: tuple[str, int],
                 max_age_s: float, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self._clock_ns = clock_ns
        self.device = rp.check_endpoint(*device, 'device')
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.RECEIVE_BUFFER_BYTES)
            self._sock.bind(rp.check_endpoint(*bind, 'bind'))
            # Connected to the device: the kernel drops datagrams from any other address
            # before they take buffer space or a moment of this process (a flood of 60 KB
            # datagrams at the port filled the default buffer and starved the loop).
            self._sock.connect(self.device)
        except OSError:
            self._sock.close()
            raise
        self._filter = rp.PacketFilter(key, self.device, max_age_s=max_age_s)
        self._sender = rp.Sender(key)
        self.sent = 0
        self._reset: tuple[int, float] | None = None  # the RESET awaited: (its number, force)
        # (the receiving thread ends the wait, a service starts a new one)
        self._reset_lock = threading.Lock()

    @property
    def link(self) -> rp.LinkCounters:
        """What the receiver saw from the device."""
        return self._filter.counters

    def receive(self, timeout_s: float) -> RigSample | None:
        """See :class:`RigDriver`; raises OSError once closed."""
        self._sock.settimeout(timeout_s)
        try:
            data, source = self._sock.recvfrom(2048)
        except (TimeoutError, socket.timeout):
            return None
        except ConnectionRefusedError:
            return None  # ICMP: nobody listens at the device's address yet (or any more)
        self._filter.last_late = None
        now_ns = self._clock_ns()
        p = self._filter.accept(data, source, now_ns)
        fresh = p is not None
        p = p or self._filter.last_late
        if p is None or p.kind != rp.MEASUREMENT:
            return None
        # Only the awaited RESET's acknowledgement counts (a retry's, of an older one, is late).
        with self._reset_lock:
            acknowledged = bool(p.flags & rp.RESET_DONE) and self._reset is not None and \
                p.ack == self._reset[0]
            if acknowledged:
                self._reset = None
                self._filter.expect_reset = 0
        return RigSample(p.ref, p.a, p.b, p.c, p.d, bool(p.flags & rp.DEVICE_WATCHDOG),
                         acknowledged, fresh, self._filter.age_s(p, now_ns))

    def _send(self, kind: int, ref: int, a: float, flags: int = 0) -> None:
        try:
            self._sock.send(self._sender.packet(kind, self._clock_ns(), ref, a, flags=flags))
            self.sent += 1
        except OSError:
            pass  # closed, or nobody listens: the device's watchdog holds the valve

    def command(self, voltage_v: float, device_sample: int, safe_hold: bool = False) -> None:
        """See :class:`RigDriver`."""
        self._send(rp.COMMAND, device_sample, voltage_v, rp.SAFE_HOLD if safe_hold else 0)

    def reset(self, initial_force_n: float) -> None:
        """See :class:`RigDriver`: the RESET's number is its own sequence number (never 0,
        never used before), and its acknowledgement is taken from a restarted device too."""
        with self._reset_lock:
            self._reset = reset = (self._sender.sequence + 1, initial_force_n)
            self._filter.expect_reset = reset[0]
        self._send(rp.RESET, *reset)

    def retry_reset(self) -> None:
        """See :class:`RigDriver`."""
        if (reset := self._reset) is not None:
            self._send(rp.RESET, *reset)

    def counters(self) -> dict[str, int]:
        """See :class:`RigDriver`."""
        return {**self.link.__dict__, 'packets_sent': self.sent}

    def hand_over(self) -> LinkState:
        """The link as it stands, for a loop that receives and sends on the socket itself
        until :meth:`take_back` (meanwhile nothing here may touch the socket)."""
        f = self._filter
        highest, seen, offset = f.numbering()
        with self._reset_lock:
            awaited = self._reset[0] if self._reset is not None else 0
        return LinkState(self._sock.fileno(), f.key, -1 if math.isinf(f.max_age_s) else
                         round(f.max_age_s * 1e9), highest, seen, offset, self._sender.sequence,
                         awaited)

    def take_back(self, state: LinkState, seen_by_loop: rp.LinkCounters, sent: int) -> None:
        """The link as the loop left it: its receiver's numbering and clock offset, its last
        sequence number sent, the RESET still awaited (or none); what it received and sent
        is added to this driver's counts."""
        f = self._filter
        f.go_on_from(state.highest, state.seen, state.offset_ns, self._clock_ns())
        self._sender.sequence = state.sequence
        if not state.expect_reset:  # the loop took the acknowledgement
            with self._reset_lock:
                self._reset, f.expect_reset = None, 0
        for name, value in seen_by_loop.__dict__.items():
            setattr(f.counters, name, getattr(f.counters, name) + value)
        self.sent += sent

    def close(self) -> None:
        """See :class:`RigDriver`."""
        self._sock.close()
