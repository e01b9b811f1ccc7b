"""The bridge's realtime loop: a rig's I/O box on the UDP protocol, answered from the thread
that never takes the GIL.

:func:`run_bridge_loop` is :func:`~ehs_episodes.rt_loop.run_loop` with the device in place of
the simulated plant. The device sets the pace: each period the loop waits in ``poll(2)`` for
its datagram, receives it (``recv``, MSG_DONTWAIT), and passes it through the protocol's
receiver, :c:func:`ehs_filter_accept` of the C library an I/O box links (``ehs_device/``: the
HMAC, the numbering, the freshness; one implementation of the protocol's receiver, called
here through a numba intrinsic). A fresh MEASUREMENT is answered by
:func:`~ehs_episodes.twin_batch.lane_answer`, the batched twin's and the simulator loop's own
code (the supervisor's checks, the observer, the law, the command check), and the COMMAND
goes back at once, packed and authenticated by :c:func:`ehs_pack` and sent with ``send(2)``.
No fresh measurement within the supervisor's measurement timeout ends the episode
(End.WATCHDOG); any end sends 0 V from this thread in the period it is seen (SAFE_HOLD set
when a fault ended it). The rows, the parameter sets and the control words are the simulator
loop's (:class:`~ehs_episodes.rt_loop.RealtimeLoop`); a row's deadline is the device's reading
on this PC's clock (its arrival less its age beyond the quickest delivery), so a miss is a
command sent more than one period after the reading it answers.

Between episodes the bridge node's Python side keeps the link (heartbeats, RESET and its
acknowledgement); for an episode it hands the socket and the receiver's state to the loop
(:meth:`~ehs_rig.rig_driver.UdpDriver.hand_over`) and takes them back after
(:meth:`~ehs_rig.rig_driver.UdpDriver.take_back`), so the numbering and the clock offset
carry over both ways. The C receiver's counts are added to the driver's. No rclpy.
"""
from __future__ import annotations

import ctypes as C
import time
from enum import IntEnum
from typing import Any, NamedTuple

import numpy as np
from numba import njit, types

from ehs_common.rt_os import (
    ADDRESS,
    MSG_DONTWAIT,
    POLLIN,
    extern,
    now_ns,
    poll,
    recv,
    send,
    sleep_until,
)
from ehs_episodes.episode import EpisodeData
from ehs_episodes.rt_loop import (
    TABLE_ROWS,
    RealtimeLoop,
    Word,
    loop_ended,
    sample_out,
    table_row,
    take_parameters,
)
from ehs_episodes.twin_batch import (
    LANES_APPLIED,
    LANES_CODE,
    LANES_COUNT,
    BatchEpisode,
    End,
    lane_answer,
    lanes_at_rest,
)
from ehs_plant_sim import c_device as cd
from ehs_rig import rig_protocol as rp
from ehs_rig.rig_driver import LinkState, UdpDriver

# The protocol's receiver and packer in the C library (ehs_device.h).
ehs_filter_accept: Any = extern('ehs_filter_accept', types.int32, (
    ADDRESS, ADDRESS, types.uint64, ADDRESS, types.uint64, types.int32, types.uint64,
    types.uint64, types.uint64, ADDRESS))
ehs_pack: Any = extern('ehs_pack', types.void, (ADDRESS, ADDRESS, types.uint64, ADDRESS))
ACCEPTED = cd.OUTCOMES.index('accepted')


class LinkWord(IntEnum):
    """The words of the link shared by the loop and Python (int64 each)."""

    FD = 0           # the connected socket
    MAX_AGE_NS = 1   # a measurement older than this is late (-1: no limit)
    WINDOW_NS = 2    # the clock offset's window
    SEQUENCE = 3     # the number of the last packet sent
    ARRIVAL_NS = 4   # when the last fresh measurement arrived (CLOCK_MONOTONIC)
    AGE_NS = 5       # ... and how long it took beyond the quickest delivery
    DEVICE_SAMPLE = 6  # the device's counter of the last fresh measurement (its ref)
    SENT = 7         # packets sent
    SEND_FAILED = 8  # packets the socket refused (the device's watchdog then holds 0 V)
    DEVICE_WATCHDOG = 9  # measurements that said the device held 0 V (no command in time)
    EXPECT_RESET = 10  # the RESET whose acknowledgement is awaited (0: none; the loop
    #                    clears it when a measurement with RESET_DONE acknowledges it)


_N_LINK_WORDS = len(LinkWord)
# An ehs_packet as int64 words (its fields' offsets / 8; kind and flags share word 0).
_KIND, _SEQUENCE, _STAMP, _REF, _A, _B, _C, _D, _ACK = (
    getattr(cd.Packet, f).offset // 8 for f in ('kind', 'sequence', 'timestamp_ns', 'ref', 'a',
                                                 'b', 'c', 'd', 'ack'))
_FLAGS_SHIFT = 8 * cd.Packet.flags.offset
_PACKET_WORDS = C.sizeof(cd.Packet) // 8
_OFFSET_WORD = cd.Filter.offset_ns.offset // 8  # ehs_filter's offset_ns as an int64 word
_RIG_SAMPLE = EpisodeData.COLUMNS.index('rig_sample')
POLL_MS = 5  # the longest wait in poll [ms]: how soon a stop is seen without a datagram
RECEIVE_BYTES = 2048  # a datagram longer than a packet is received whole, then malformed


class Link(NamedTuple):
    """The link's memory as the loop uses it (numpy arrays: no allocation in the loop)."""

    words: np.ndarray      # int64[LinkWord]
    key: np.ndarray        # uint8: the shared key
    filter: np.ndarray     # int64 words of an ehs_filter (the receiver's state)
    rx: np.ndarray         # uint8[RECEIVE_BYTES]: the datagram received
    rx_packet: np.ndarray  # int64 words of the ehs_packet it decodes to
    rx_fields: np.ndarray  # the same words as float64 (its a, b, c, d)
    tx: np.ndarray         # uint8[PACKET_SIZE]: the datagram to send
    tx_packet: np.ndarray  # int64 words of the ehs_packet to pack
    tx_fields: np.ndarray  # the same as float64
    pollfd: np.ndarray     # int32[2]: struct pollfd (fd; events | revents << 16)

    @classmethod
    def of(cls, state: LinkState, now: int) -> Link:
        """The loop's link from a driver's (:meth:`UdpDriver.hand_over`) at ``now`` [ns]:
        the receiver goes on from its numbering and its clock offset."""
        words = np.zeros(_N_LINK_WORDS, dtype=np.int64)
        words[LinkWord.FD], words[LinkWord.MAX_AGE_NS] = state.fd, state.max_age_ns
        words[LinkWord.WINDOW_NS] = round(rp.OFFSET_WINDOW_S * 1e9)
        words[LinkWord.SEQUENCE] = state.sequence
        words[LinkWord.EXPECT_RESET] = state.expect_reset
        filt = np.zeros(C.sizeof(cd.Filter) // 8, dtype=np.int64)
        view = _filter_view(filt)
        cd.library().ehs_filter_init(view)
        if state.highest >= 0:
            view.highest, view.seen = state.highest, state.seen & (2**64 - 1)
        if state.offset_ns is not None:  # the offset so far as one bucket of the window's
            width = words[LinkWord.WINDOW_NS] // cd.OFFSET_BUCKETS
            index = now // width
            slot = index % cd.OFFSET_BUCKETS
            view.bucket_used[slot], view.bucket_index[slot] = 1, index
            view.bucket_min[slot] = view.offset_ns = state.offset_ns
        rx_packet = np.zeros(_PACKET_WORDS, dtype=np.int64)
        tx_packet = np.zeros(_PACKET_WORDS, dtype=np.int64)
        return cls(words, np.frombuffer(state.key, dtype=np.uint8).copy(), filt,
                   np.zeros(RECEIVE_BYTES, dtype=np.uint8), rx_packet,
                   rx_packet.view(np.float64), np.zeros(rp.PACKET_SIZE, dtype=np.uint8),
                   tx_packet, tx_packet.view(np.float64),
                   np.array([state.fd, POLLIN], dtype=np.int32))

    def state(self) -> LinkState:
        """The link as the loop left it (for :meth:`UdpDriver.take_back`)."""
        view, w = _filter_view(self.filter), self.words
        heard = any(view.bucket_used)  # (an offset only once a packet came, or was handed)
        return LinkState(int(w[LinkWord.FD]), self.key.tobytes(), int(w[LinkWord.MAX_AGE_NS]),
                         view.highest, view.seen, view.offset_ns if heard else None,
                         int(w[LinkWord.SEQUENCE]), int(w[LinkWord.EXPECT_RESET]))

    def counters(self) -> rp.LinkCounters:
        """What the loop's receiver saw."""
        return cd.counters_of(_filter_view(self.filter).counters)


def _filter_view(words: np.ndarray) -> Any:
    """The ehs_filter in ``words`` as its ctypes mirror (the same memory)."""
    return cd.Filter.from_buffer(words.data)


@njit(cache=True, inline='always')
def _send(link: Link, ts: np.ndarray, kind: int, flags: int, ref: int, a: float) -> None:
    """One packet to the device (numbered, stamped, authenticated); a refusal is counted."""
    w, p = link.words, link.tx_packet
    w[LinkWord.SEQUENCE] += 1
    p[:] = 0
    p[_KIND] = kind | (flags << _FLAGS_SHIFT)
    p[_SEQUENCE], p[_STAMP], p[_REF] = w[LinkWord.SEQUENCE], now_ns(ts), ref
    link.tx_fields[_A] = a
    ehs_pack(p, link.key, len(link.key), link.tx)
    if send(w[LinkWord.FD], link.tx, len(link.tx), MSG_DONTWAIT) == len(link.tx):
        w[LinkWord.SENT] += 1
    else:
        w[LinkWord.SEND_FAILED] += 1


@njit(cache=True, inline='always')
def _next_measurement(link: Link, ctl: np.ndarray, ts: np.ndarray, give_up_ns: int) -> int:
    """Wait for the device's next fresh MEASUREMENT until ``give_up_ns`` [ns]: 1 when it came
    (in ``link.rx_packet``; its arrival and age in the words), 0 when none came in time, -1
    when Python asked the episode to stop. Every other datagram is counted by the receiver
    and dropped."""
    w = link.words
    while True:
        if ctl[Word.STOP] != 0:
            return -1
        now = now_ns(ts)
        if now >= give_up_ns:
            return 0
        poll(link.pollfd, 1, min((give_up_ns - now + 999_999) // 1_000_000, POLL_MS))
        n = recv(w[LinkWord.FD], link.rx, len(link.rx), MSG_DONTWAIT)
        if n < 0:
            continue  # nothing yet (EAGAIN), or ICMP: nobody listens at the device's address
        arrival = now_ns(ts)
        p = link.rx_packet
        if ehs_filter_accept(link.filter, link.key, len(link.key), link.rx, n, 1, arrival,
                             w[LinkWord.MAX_AGE_NS], w[LinkWord.WINDOW_NS], p) != ACCEPTED:
            continue
        if p[_KIND] & 0xff != rp.MEASUREMENT:
            continue
        if w[LinkWord.EXPECT_RESET] != 0:  # (as the bridge node: nothing before the RESET's
            #                                 acknowledgement is a sample, or a sign of life)
            if not (p[_KIND] >> _FLAGS_SHIFT) & rp.RESET_DONE or \
                    p[_ACK] != w[LinkWord.EXPECT_RESET]:
                continue
            w[LinkWord.EXPECT_RESET] = 0
        w[LinkWord.ARRIVAL_NS] = arrival
        w[LinkWord.AGE_NS] = arrival - p[_STAMP] - link.filter[_OFFSET_WORD]
        return 1


@njit(cache=True, nogil=True)
def run_bridge_loop(inp: Any, out: Any, ctl: np.ndarray, params: np.ndarray, ring: np.ndarray,
                    valve: np.ndarray, link: Link, period_ns: int, watchdog_ns: int) -> None:
    """One realtime episode against the device (``inp``: a one-episode BatchInputs), a
    sample per fresh measurement, until its end; the words of ``ctl`` as
    :class:`~ehs_episodes.rt_loop.Word` says, the link's as :class:`LinkWord` does.
    ``valve[0]``: the command last sent [V] (0 V from the sample the episode ended at)."""
    ts = np.zeros(2, dtype=np.int64)
    lanes = lanes_at_rest(0, 1, inp)
    applied, code, count = lanes[LANES_APPLIED], lanes[LANES_CODE], lanes[LANES_COUNT]
    no_truth = np.full(5, np.nan)  # (a real rig's true states are unknown)
    gains = inp.gains.copy()
    w, fields = link.words, link.rx_fields
    ctl[Word.READY] = 1
    while ctl[Word.GO] == 0:
        sleep_until(ts, now_ns(ts) + 100_000)
    last_heard = now_ns(ts)
    origin = -1
    end, k = End.COMPLETED.value, 0
    while True:  # (a continuous episode has no last sample: its tables are rings)
        ctl[Word.SAMPLE] = k
        got = _next_measurement(link, ctl, ts, last_heard + watchdog_ns)
        if got <= 0:
            end = End.STOPPED.value if got < 0 else End.WATCHDOG.value
            break
        kt = table_row(ctl, ts, k, len(inp.t_s))
        if kt < 0:
            end = End.STARVED.value
            break
        wake = last_heard = w[LinkWord.ARRIVAL_NS]
        ref = link.rx_packet[_REF]
        if origin < 0:  # the force rate is judged on the device's numbering (gaps and all)
            origin = ref - k
        if (link.rx_packet[_KIND] >> _FLAGS_SHIFT) & rp.DEVICE_WATCHDOG:
            w[LinkWord.DEVICE_WATCHDOG] += 1
        w[LinkWord.DEVICE_SAMPLE] = ref
        seq = take_parameters(ctl, params, gains, inp, lanes, out, k, ts)
        applied[0] = fields[_D]  # what the valve held, as the device reports it
        commands = lane_answer(k, ref - origin, kt, 0, 0, inp, out.rows, out.last, gains, lanes,
                               (fields[_A], fields[_B], fields[_C]),
                               (no_truth[0], no_truth[1], no_truth[2]))
        if count[0] == k + 1:  # the row's rig sample: the device's own counter
            out.rows[0, 0, _RIG_SAMPLE] = ref
        if commands:
            _send(link, ts, rp.COMMAND, 0, ref, applied[0])
        valve[0] = applied[0] if commands else 0.0
        done = now_ns(ts)
        sample_out(ctl, ring, ts, out, no_truth, gains[0], inp, kt,
                   (wake - w[LinkWord.AGE_NS], wake, done, seq), period_ns, k,
                   count[0] == k + 1)
        if not commands:
            end = code[0]
            break
        k += 1
    # Whatever ended the episode: 0 V from here, in the period it was seen.
    fault = end != End.COMPLETED.value and end != End.STOPPED.value
    _send(link, ts, rp.COMMAND, rp.SAFE_HOLD if fault else 0, w[LinkWord.DEVICE_SAMPLE], 0.0)
    valve[0] = applied[0] = 0.0
    loop_ended(ctl, ts, end, k, count[0], now_ns(ts))


class BridgeLoop(RealtimeLoop):
    """One realtime episode against the device behind ``driver``, on a thread of its own
    (:func:`run_bridge_loop`); the driver's socket is the loop's until :meth:`give_back`."""

    def __init__(self, episode: BatchEpisode, driver: UdpDriver, ring_rows: int = 8192,
                 now: int | None = None, continuous: bool = False,
                 table_rows: int = TABLE_ROWS) -> None:
        super().__init__(episode, ring_rows, continuous=continuous, table_rows=table_rows)
        cd.load_symbols()
        self.driver = driver
        self.link = Link.of(driver.hand_over(), time.monotonic_ns() if now is None else now)
        self._given_back = False

    @property
    def given_back(self) -> bool:
        """The driver has its socket back (:meth:`give_back`)."""
        return self._given_back

    def _run(self) -> None:
        run_bridge_loop(self.inputs, self.out, self.ctl, self.params, self.ring, self.valve,
                        self.link, self.period_ns, self.watchdog_ns)

    def give_back(self) -> None:
        """The socket and the receiver's state back to the driver, with the loop's counts
        (once, after the loop ended)."""
        if self._given_back:
            return
        self._given_back = True
        w = self.link.words
        self.driver.take_back(self.link.state(), self.link.counters(),
                              int(w[LinkWord.SENT]))

    def link_words(self) -> dict[str, int]:
        """The link's counts this episode, for diagnostics."""
        w = self.link.words
        return {'loop_packets_sent': int(w[LinkWord.SENT]),
                'loop_send_failed': int(w[LinkWord.SEND_FAILED]),
                'loop_device_watchdog_reports': int(w[LinkWord.DEVICE_WATCHDOG])}


def warm_up_bridge_loop(episode: BatchEpisode) -> None:
    """Load :func:`run_bridge_loop`'s compiled code now, not at an episode's start: an
    episode stopped before its first sample, on no socket (its last 0 V goes nowhere)."""
    cd.load_symbols()
    loop = RealtimeLoop(episode, 4)
    link = Link.of(LinkState(-1, b'\0' * rp.MIN_KEY_BYTES, -1, -1, 0, None, 0),
                   time.monotonic_ns())
    loop.ctl[Word.GO] = loop.ctl[Word.STOP] = 1
    run_bridge_loop(loop.inputs, loop.out, loop.ctl, loop.params, loop.ring, loop.valve, link,
                    loop.period_ns, loop.watchdog_ns)
