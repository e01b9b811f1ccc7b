"""The realtime loop's core: one thread that never takes the GIL, the batched twin's sample.

:func:`run_loop` is compiled with ``nogil=True``: once called, its thread runs without the
interpreter until the episode ends, so no Python thread of the process (the executor, a
publisher, the live view, a tuner) can make a period late. Each period it sleeps to the
deadline (``clock_nanosleep``, absolute, CLOCK_MONOTONIC, through :mod:`ehs_common.rt_os`),
checks the silence since the last wake-up (the supervisor's measurement watchdog), takes a
parameter set if one is waiting, then runs :func:`~ehs_episodes.twin_batch.lanes_sample` on a
one-lane block, the very code of the batched twin: the readings, the supervisor's checks, the
observer's step, the law, the command check, the valve, the plant's period. One
implementation of each step, so the loop's numbers are the twin's to the last bit when no
deadline is missed.

Python is on the far side of two lock-free structures, as ros2_control's RealtimeBuffer and
RealtimePublisher keep it:

- **samples out**: a single-producer single-consumer ring (:class:`SampleRing`); the loop
  writes a row, then advances the head; a full ring counts a drop and never waits.
- **parameters in**: a double buffer of parameter sets (:class:`LoopParameters`: the gains,
  the law's and the supervisor's voltage limits, the reference, the observer's mode;
  :meth:`RealtimeLoop.set_parameters`); Python
  writes the slot the loop is not reading, then publishes its sequence number; the loop takes
  the whole set at a sample boundary and acknowledges it; Python writes the next set only
  after the acknowledgement. A set lands whole at one sample, never half.

The ring's head and the sequence word are published after their data with an opaque call
between (a ctypes call the compiler cannot see into, so it cannot move the stores across it);
x86-64 keeps stores in order. (On a weakly ordered CPU, aarch64, a store fence would be
needed there.) No rclpy.
"""
from __future__ import annotations

import dataclasses
import os
import threading
import time
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
from numba import njit

from ehs_common.parameters import problems
from ehs_common.rt_os import (
    NS_PER_S,
    futex_wake,
    lock_memory,
    now_ns,
    request_short_slice,
    request_timer_slack,
    sleep_until,
)
from ehs_common.scheduling import fifo_this_thread
from ehs_controller.backstepping import Gains
from ehs_controller.options import ControllerOptions
from ehs_controller.reference import ReferenceSignal
from ehs_episodes.episode import EpisodeData
from ehs_episodes.twin_batch import (
    COMMAND_LIMIT,
    LANES_APPLIED,
    LANES_CODE,
    LANES_COUNT,
    LANES_DIVERGED,
    LANES_DSTATE,
    LANES_EX,
    LANES_KX,
    LANES_MISSES,
    LAST_D,
    LAST_NU,
    LAST_OUTCOME,
    LAST_SATURATED,
    LAST_U,
    LAST_VALID,
    BatchEpisode,
    BatchInputs,
    BatchOutputs,
    End,
    EpisodeSetup,
    finish,
    lanes_at_rest,
    lanes_sample,
    pack,
    reference_rows,
    replay_supervisor,
    sample_stamps,
)
from ehs_observer.sources import MODES
from ehs_plant_sim.simulator import SensorNoise
from ehs_rig.safety import Fault, SafetyLimits


class Word(IntEnum):
    """The words of the control block shared by the loop and Python (int64 each)."""

    GO = 0           # Python: 1 starts the loop (it waits for it without the GIL)
    STOP = 1         # Python: 1 ends the episode at the next sample boundary (STOPPED)
    DONE = 2         # loop: 1 once it has ended (END and COUNT are final then; a FUTEX_WAKE
    #                  on it follows)
    END = 3          # loop: how it ended (twin_batch.End)
    COUNT = 4        # loop: samples completed
    HEAD = 5         # loop: rows written to the ring so far
    TAIL = 6         # Python: rows taken from the ring so far
    DROPS = 7        # loop: rows the full ring could not take
    PARAM_SEQ = 8    # Python: the number of the parameter set waiting (slot SEQ % 2)
    PARAM_ACK = 9    # loop: the number of the set it took
    ZERO_SAMPLE = 10  # loop: the sample at which the episode ended and the valve went to 0 V
    ZERO_NS = 11     # loop: when [ns, CLOCK_MONOTONIC or the injected clock] it did
    MISSES = 12      # loop: periods whose valve write came later than one period after the
    #                  deadline
    LATE_NS = 13     # loop: the latest valve write after its deadline [ns]
    READY = 14       # loop: 1 once it is in compiled code, waiting for GO
    FILLED = 15      # Python: the samples whose rows of the tables (noise, reference, stamps)
    #                  are in (a continuous episode's tables are rings Python fills ahead)
    SAMPLE = 16      # loop: the sample it is at (the tables' rows before it are free)


N_WORDS = len(Word)
# The ring's columns: the episode's row (EpisodeData.COLUMNS), then the sample's deadline,
# its wake-up and its valve write [ns], the number of the parameter set in use and its gains;
# the plant's true piston position [m], velocity [m/s], pressures [Pa] and effective valve
# voltage [V] at the reading; the observer's innovation [N], outcome (StateOutcome) and
# validity; the law's u [V] and whether it saturated; the lumped error an ESO estimated [N/s]
# (what the nodes' messages carry); the sample's number in the episode (its rig_sample is the
# rig's own counter: a device's may start anywhere); the reference's derivatives; the
# observer that made the state (its kind, BatchInputs.obs_kind).
RING_EXTRA = ('deadline_ns', 'wake_ns', 'valve_ns', 'param_seq', 'k1', 'k2', 'k3',
              'xp_m', 'vp_m_per_s', 'true_p1_pa', 'true_p2_pa', 'true_valve_v',
              'innovation_n', 'outcome', 'valid', 'u_v', 'saturated', 'disturbance_n_per_s',
              'sample', 'reference_rate_n_per_s', 'reference_accel_n_per_s2',
              'reference_jerk_n_per_s3', 'observer')
N_ROW = len(EpisodeData.COLUMNS)
N_RING = N_ROW + len(RING_EXTRA)
RING = {name: i for i, name in enumerate((*EpisodeData.COLUMNS, *RING_EXTRA))}
_DEADLINE, _WAKE, _VALVE, _SEQ, _K1 = (RING[c] for c in ('deadline_ns', 'wake_ns', 'valve_ns',
                                                         'param_seq', 'k1'))
_TRUTH, _NU, _K = RING['xp_m'], RING['innovation_n'], RING['sample']
_REF_D, _OBS = RING['reference_rate_n_per_s'], RING['observer']
_X1 = RING['x1_n']  # (then x2, x3)
_N_TRUTH = 5  # the plant's first states: xp, vp, P1, P2, the valve's (dynamics.N_STATES)
# A parameter set's columns: k1, k2, k3, the law's voltage limit [V], the supervisor's, the
# reference's slot (the loop's reference table has two: Python fills the one not in use),
# the observer's kind, the innovation a miss exceeds [N] and the misses that declare a
# divergence (the estimators' own: BatchInputs.kal_limit, kal_need).
_P_GAINS, _P_VOLTAGE_LIMIT, _P_COMMAND_LIMIT, _P_REF_SLOT = 0, 3, 4, 5
_P_OBSERVER, _P_MISS_LIMIT, _P_MISS_NEED = 6, 7, 8
_N_PARAMS = 9
# A continuous episode's tables [rows]: 8.2 s at 1 kHz that Python fills ahead (the publisher
# thread tops them up every few ms); a Python side stalled that long ends it (End.STARVED).
TABLE_ROWS = 8192


@dataclass(frozen=True)
class LoopParameters:
    """What changes at runtime, as one set: the gains, the law's output limit [V], the
    supervisor's command limit [V] (a command beyond it latches a fault), the reference
    (None: the one in use), evaluated at the episode's time as the controller's is, and the
    observer's mode (None: the one in use), switched as the observer node switches it: the
    new estimator reset at the rest force, then started from the last valid state."""

    gains: Gains
    voltage_limit_v: float
    command_limit_v: float
    reference: ReferenceSignal | None = None
    mode: str | None = None

    def problems(self) -> list[str]:
        """Why the loop must refuse the set (empty: take it), by the ranges the nodes declare
        (the gains' record, ControllerOptions.voltage_limit_v, SafetyLimits.command_limit_v)."""
        return [*problems(self.gains),
                *_out_of_range(ControllerOptions, 'voltage_limit_v', self.voltage_limit_v),
                *_out_of_range(SafetyLimits, 'command_limit_v', self.command_limit_v)]

    def vector(self, ref_slot: int, observer: tuple[int, float, int]) -> tuple[float, ...]:
        """The set's columns (_P_*), its reference in table ``ref_slot``, its observer's
        (kind, miss limit [N], misses to diverge)."""
        g = self.gains
        kind, limit, need = observer
        return (g.k1, g.k2, g.k3, self.voltage_limit_v, self.command_limit_v, float(ref_slot),
                float(kind), limit, float(need))


@njit(cache=True, inline='always')
def _fill_row(r: np.ndarray, out: BatchOutputs, truth: np.ndarray, gains: np.ndarray,
              reference: np.ndarray, kind: int) -> None:
    """A ring row of the sample just run: its episode row, its gains, the plant's truth at
    the reading, the observer's and the law's words and the reference's derivatives (the
    sample's row of the reference table) (RING_EXTRA); the times are the caller's."""
    r[:N_ROW] = out.rows[0, 0]
    r[_REF_D], r[_REF_D + 1], r[_REF_D + 2] = reference[1], reference[2], reference[3]
    r[_OBS] = kind
    r[_K1:_K1 + 3] = gains
    r[_TRUTH:_TRUTH + _N_TRUTH] = truth
    last = out.last[0]
    r[_NU], r[_NU + 1], r[_NU + 2] = last[LAST_NU], last[LAST_OUTCOME], last[LAST_VALID]
    r[_NU + 3], r[_NU + 4], r[_NU + 5] = last[LAST_U], last[LAST_SATURATED], last[LAST_D]


@njit(cache=True, inline='always')
def take_parameters(ctl: np.ndarray, params: np.ndarray, gains: np.ndarray, inp: BatchInputs,
                    lanes: tuple[Any, ...], out: BatchOutputs, k: int, ts: np.ndarray) -> int:
    """The parameter set waiting at sample k, if one is, into the loop's gains, limits,
    reference and observer (``out``: sample k - 1's row and word), acknowledged; returns the
    number of the set in use."""
    seq = ctl[Word.PARAM_SEQ]
    if seq != ctl[Word.PARAM_ACK]:
        now_ns(ts)  # (the set's numbers are read after its sequence word)
        p = params[seq % 2]
        gains[0, :] = p[_P_GAINS:_P_GAINS + 3]
        inp.ctl_limit[0] = p[_P_VOLTAGE_LIMIT]
        inp.safety_f[0, COMMAND_LIMIT] = p[_P_COMMAND_LIMIT]
        inp.ref_index[0] = int(p[_P_REF_SLOT])
        if int(p[_P_OBSERVER]) != inp.obs_kind[0]:
            switch_observer(inp, lanes, int(p[_P_OBSERVER]), p[_P_MISS_LIMIT],
                            int(p[_P_MISS_NEED]), k, out)
        ctl[Word.PARAM_ACK] = seq
    return int(seq)


@njit(cache=True, inline='always')
def switch_observer(inp: BatchInputs, lanes: tuple[Any, ...], kind: int, miss_limit: float,
                    miss_need: int, k: int, out: BatchOutputs) -> None:
    """The observer of kind ``kind`` from sample k on, as the observer node switches its
    mode (``ObserverNode._rebuild_source``): the new estimator reset at the rest force, then,
    a Kalman or an ESO, started from the last state if it was valid (``out``: the previous
    sample's row and word); its misses forgotten."""
    inp.obs_kind[0], inp.kal_limit[0], inp.kal_need[0] = kind, miss_limit, miss_need
    f0 = inp.initial[0]
    dstate, kx, ex = lanes[LANES_DSTATE][0], lanes[LANES_KX][0], lanes[LANES_EX][0]
    lanes[LANES_MISSES][0], lanes[LANES_DIVERGED][0] = 0, False
    dstate[0], dstate[1], dstate[2], dstate[3] = f0, f0, 0.0, 0.0  # (FilteredDerivative.reset)
    x1, x2, x3 = f0, 0.0, f0  # (reset: at rest)
    row = out.rows[0, 0]
    if k > 0 and out.last[0, LAST_VALID] != 0.0:  # (start_from: the last state)
        x1, x2, x3 = row[_X1], row[_X1 + 1], row[_X1 + 2]
    kx[0], kx[1], kx[2] = x1, x2, x3
    ex[0], ex[1], ex[2], ex[3] = x1, x2, x3, 0.0


@njit(cache=True, nogil=True)
def run_loop(inp: BatchInputs, out: BatchOutputs, ctl: np.ndarray, params: np.ndarray,
             ring: np.ndarray, valve: np.ndarray, period_ns: int, watchdog_ns: int,
             wake_ns: np.ndarray) -> None:
    """One realtime episode (``inp``: a one-episode :class:`BatchInputs`), sample by sample
    at ``period_ns``, until its end; the words of ``ctl`` as :class:`Word` says.

    ``valve[0]`` is the valve's command [V] as written each period (0 V from the sample the
    episode ended at). A wake-up more than ``watchdog_ns`` after the previous one ends the
    episode (End.WATCHDOG); so does a sample whose rows of the tables Python has not filled
    (End.STARVED: a continuous episode's, ``inp.last_sample`` -1). ``wake_ns``: the injected
    clock (each sample's wake-up [ns]) of a test, which ends the episode (End.STOPPED) when
    it runs out and waits for the tables instead of starving; empty, the loop sleeps on
    CLOCK_MONOTONIC.
    """
    ts = np.zeros(2, dtype=np.int64)
    lanes = lanes_at_rest(0, 1, inp)
    applied, code, count = lanes[LANES_APPLIED], lanes[LANES_CODE], lanes[LANES_COUNT]
    plant = lanes[0][0]  # the lane's plant states (the true ones, for the ground truth)
    truth = np.zeros(_N_TRUTH)
    # The set in use, replaced whole at a sample boundary: the gains here, the limits in the
    # loop's own copy of the inputs (RealtimeLoop packs them for this episode alone).
    gains = inp.gains.copy()
    injected = len(wake_ns) > 0
    ctl[Word.READY] = 1
    while ctl[Word.GO] == 0:
        sleep_until(ts, now_ns(ts) + 100_000)
    t0 = wake_ns[0] if injected else now_ns(ts)
    last_wake = t0
    end = End.COMPLETED.value
    k = 0
    while True:  # (a continuous episode has no last sample: its tables are rings)
        ctl[Word.SAMPLE] = k
        deadline = t0 + k * period_ns
        if injected:
            if k == len(wake_ns):
                end = End.STOPPED.value
                break
            wake = wake_ns[k]
            while k >= ctl[Word.FILLED] and ctl[Word.STOP] == 0:  # (a test's clock only)
                sleep_until(ts, now_ns(ts) + 100_000)
        else:
            if k > 0:
                sleep_until(ts, deadline)
            wake = now_ns(ts)
        if ctl[Word.STOP] != 0:
            end = End.STOPPED.value
            break
        if wake - last_wake > watchdog_ns:
            end = End.WATCHDOG.value
            break
        last_wake = wake
        kt = table_row(ctl, ts, k, len(inp.t_s))
        if kt < 0:
            end = End.STARVED.value
            break
        seq = take_parameters(ctl, params, gains, inp, lanes, out, k, ts)
        truth[:] = plant[:_N_TRUTH]  # (the sample advances the plant to the next one)
        going = lanes_sample(k, kt, 0, inp, out.rows, out.last, gains, lanes)
        valve[0] = applied[0]  # the valve write (an end's 0 V follows the loop at once)
        done = wake if injected else now_ns(ts)
        sample_out(ctl, ring, ts, out, truth, gains[0], inp, kt, (deadline, wake, done, seq),
                   period_ns, k, count[0] == k + 1)
        if not going:
            end = code[0]
            break
        k += 1
    valve[0] = 0.0  # whatever ended the episode: in the period it was seen
    applied[0] = 0.0
    loop_ended(ctl, ts, end, k, count[0],
               wake_ns[min(k, len(wake_ns) - 1)] if injected else now_ns(ts))


@njit(cache=True, inline='always')
def table_row(ctl: np.ndarray, ts: np.ndarray, k: int, n: int) -> int:
    """Sample k's row of the loop's tables (``n`` rows: rings in a continuous episode), or
    -1 when Python has not filled it yet."""
    if k >= ctl[Word.FILLED]:
        return -1
    now_ns(ts)  # (the rows are read after FILLED, which Python stores after them)
    return k % n


@njit(cache=True, inline='always')
def sample_out(ctl: np.ndarray, ring: np.ndarray, ts: np.ndarray, out: BatchOutputs,
               truth: np.ndarray, gains: np.ndarray, inp: BatchInputs, kt: int,
               times: tuple[int, int, int, int], period_ns: int, k: int,
               made_row: bool) -> None:
    """Sample k's lateness counted and, if it ``made_row``, its row out to the ring unless
    the ring is full (then a drop is counted); ``kt``: its row of the tables; ``times``: its
    deadline, wake-up and valve write [ns], and the number of the parameter set it used."""
    deadline, wake, done, seq = times
    late = done - deadline
    if late > period_ns:
        ctl[Word.MISSES] += 1
    ctl[Word.LATE_NS] = max(ctl[Word.LATE_NS], late)
    if not made_row:
        return
    head, size = ctl[Word.HEAD], len(ring)
    if head - ctl[Word.TAIL] < size:
        r = ring[head % size]
        _fill_row(r, out, truth, gains, inp.reference[inp.ref_index[0], kt], inp.obs_kind[0])
        r[_DEADLINE], r[_WAKE], r[_VALVE], r[_SEQ], r[_K] = deadline, wake, done, seq, k
        now_ns(ts)  # (the row is written before the head says so)
        ctl[Word.HEAD] = head + 1
    else:
        ctl[Word.DROPS] += 1


@njit(cache=True, inline='always')
def loop_ended(ctl: np.ndarray, ts: np.ndarray, end: int, k_end: int, count: int,
               zero_ns: int) -> None:
    """The episode's end in the control words (the valve is at 0 V already: at ``zero_ns``,
    sample ``k_end``), DONE last, and a waiter on it woken."""
    ctl[Word.ZERO_SAMPLE] = k_end
    ctl[Word.ZERO_NS] = zero_ns
    ctl[Word.END] = end
    ctl[Word.COUNT] = count
    now_ns(ts)  # (the words above before DONE)
    ctl[Word.DONE] = 1
    futex_wake(ctl, Word.DONE)  # (a thread may wait on DONE in FUTEX_WAIT)


def _out_of_range(record: type, name: str, value: float) -> list[str]:
    """The field's own bound on ``value`` (its declared range), as a reason, if it fails."""
    bound = {f.name: f for f in dataclasses.fields(record)}[name].metadata['bound']
    reason = bound.check(name, value)
    return [reason] if reason else []


@dataclass(frozen=True)
class LoopScheduling:
    """How the loop thread runs: SCHED_FIFO priority (0: normal), CPU (-1: any), mlockall."""

    rt_priority: int = 0
    cpu: int = -1
    lock_memory: bool = True
    # Under normal scheduling: the fair scheduler's slice asked for [ns] (0: the default), so
    # that the loop's wake-up preempts a thread with a longer one (rt_os.request_short_slice).
    short_slice_ns: int = 100_000
    # Under normal scheduling: the timer slack asked for [ns] (0: the default, 50 us, which
    # every wake-up would add to its sample's latency; rt_os.request_timer_slack).
    timer_slack_ns: int = 1


class RealtimeLoop:
    """One realtime episode on a thread of its own (:func:`run_loop`); Python's side.

    ``ring_rows``: the sample ring's size (a full ring drops rows, counted, never waits).
    The silence that ends the episode is the records' ``safety.measurement_timeout_periods``
    (the supervisor's measurement watchdog). ``wake_ns``: an injected clock for tests (see
    :func:`run_loop`). ``continuous``: the episode runs until it is stopped (its spec's
    duration unused), its tables rings of ``table_rows`` that :meth:`fill` tops up; only its
    last ``table_rows`` rows are kept for :meth:`result` and :meth:`fault`.
    """

    def __init__(self, episode: BatchEpisode, ring_rows: int = 8192,
                 wake_ns: np.ndarray | None = None, continuous: bool = False,
                 table_rows: int = TABLE_ROWS) -> None:
        spec = episode.spec
        n = table_rows if continuous else spec.samples
        inputs, setups, _order, _bounds = pack([episode], n, spec.period_s)
        self.setup: EpisodeSetup = setups[0]
        # Two reference tables: a reference changed mid-episode goes into the one not in use.
        self.inputs = inputs._replace(reference=np.concatenate([inputs.reference] * 2))
        self.continuous = continuous
        if continuous:
            self.inputs.last_sample[0] = -1
        self._signals = [self.setup.reference] * 2  # each table's reference
        # Every mode's estimator in the inputs, for a switch mid-episode (each has columns of
        # its own but for the observer's plant, the same for all, and the miss limits, which
        # the parameter set carries).
        self._observers, self._unavailable = _pack_observers(self.inputs, episode)
        self._noise = SensorNoise(*self.setup.noise_key)
        self._noise.rows(n)  # (the draws pack put in the table)
        self._lock = threading.Lock()  # (Python's writers of the tables: fill, set_parameters)
        self.period_ns = round(spec.period_s * NS_PER_S)
        safety = episode.records.safety
        self.watchdog_ns = safety.measurement_timeout_periods * self.period_ns
        self.out = BatchOutputs.zeros(1, 1)  # one row: the loop keeps the current sample's
        self.ctl = np.zeros(N_WORDS, dtype=np.int64)
        self.ctl[Word.FILLED] = n
        self.params = np.zeros((2, _N_PARAMS))
        self.ring = np.zeros((ring_rows, N_RING))
        self.valve = np.zeros(1)
        self._wake = np.zeros(0, dtype=np.int64) if wake_ns is None else wake_ns
        self._rows: list[np.ndarray] = []
        self._kept = 0  # the rows in _rows
        r = episode.records
        self._sets = {0: LoopParameters(spec.gains, r.controller.voltage_limit_v,
                                        r.safety.command_limit_v, self.setup.reference,
                                        spec.mode)}  # by number, from the last taken on
        self._thread: threading.Thread | None = None
        self.warnings: list[str] = []

    def start(self, scheduling: LoopScheduling | None = None) -> None:
        """Start the loop thread: it sets its scheduling, enters the compiled loop and waits
        there for :meth:`go` (returns once it does: from then on it needs no GIL). Without a
        scheduling: normal priority and no ``mlockall`` (its MCL_FUTURE would lock every later
        page of the calling process: a test's, the compile cache's)."""
        chosen = scheduling or LoopScheduling(lock_memory=False)

        def body() -> None:
            self.warnings = _schedule_this_thread(chosen)
            self._run()

        self._thread = threading.Thread(target=body, name='rt-loop', daemon=True)
        self._thread.start()
        while not self.ctl[Word.READY] and self._thread.is_alive():
            time.sleep(1e-4)
        if not self.ctl[Word.READY]:
            raise RuntimeError('the realtime loop thread ended before it was ready')

    def _run(self) -> None:
        """The loop itself, on its thread (the simulator's; the bridge's overrides it)."""
        run_loop(self.inputs, self.out, self.ctl, self.params, self.ring, self.valve,
                 self.period_ns, self.watchdog_ns, self._wake)

    def go(self) -> None:
        """The episode's first sample now."""
        self.ctl[Word.GO] = 1

    def stop(self) -> None:
        """End the episode at the next sample boundary (End.STOPPED), valve at 0 V."""
        self.ctl[Word.STOP] = 1

    def join(self, timeout_s: float | None = None) -> bool:
        """Wait for the loop's end; True if it ended."""
        assert self._thread is not None
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    @property
    def done(self) -> bool:
        """The loop has ended (its words are final)."""
        return bool(self.ctl[Word.DONE])

    def set_parameters(self, p: LoopParameters, timeout_s: float = 5.0) -> int:
        """Hand the loop a parameter set, taken whole at its next sample boundary; returns the
        set's number (``param_seq`` in the rows that use it). Refused whole (ValueError, every
        reason) when a value is out of range. Waits for the previous set's acknowledgement
        first (the slot it would write may still be read before that). A new reference goes
        into the reference table not in use, from the loop's sample on, before the set."""
        why = p.problems()
        if p.mode is not None and p.mode in self._unavailable:
            why.append(f'mode {p.mode}: {self._unavailable[p.mode]}')
        elif p.mode is not None and p.mode not in self._observers:
            why.append(f'mode must be one of {", ".join(self._observers)}, got {p.mode!r}')
        if why:
            raise ValueError('parameter set refused: ' + '; '.join(why))
        ctl = self.ctl
        seq = int(ctl[Word.PARAM_SEQ])
        give_up = time.monotonic() + timeout_s
        while ctl[Word.PARAM_ACK] != seq and not self.done:
            if time.monotonic() > give_up:
                raise TimeoutError(f'the realtime loop took no parameter set in {timeout_s:g} s')
            time.sleep(1e-4)
        with self._lock:
            slot = int(self.inputs.ref_index[0])  # (the last set's: it was taken)
            if p.reference is not None and p.reference != self._signals[slot]:
                slot = 1 - slot
                self._signals[slot] = p.reference
                k0, k1 = int(ctl[Word.SAMPLE]), int(ctl[Word.FILLED])
                self._write_references(slot, k0, k1)
            current = self._sets[seq]
            p = dataclasses.replace(p, reference=self._signals[slot],
                                    mode=current.mode if p.mode is None else p.mode)
            assert p.mode is not None
            self.params[(seq + 1) % 2] = p.vector(slot, self._observers[p.mode])
            # (the sets the loop may still be using: from the last it took on)
            ack = int(ctl[Word.PARAM_ACK])
            self._sets = {k: v for k, v in self._sets.items() if k >= ack} | {seq + 1: p}
            ctl[Word.PARAM_SEQ] = seq + 1  # (after the slot: one aligned int64 store)
        return seq + 1

    def parameters(self) -> LoopParameters:
        """The set in use: the episode's first, or the last the loop took."""
        ack = int(self.ctl[Word.PARAM_ACK])
        return self._sets[ack]

    @property
    def observer_modes(self) -> dict[int, str]:
        """The observers' modes by their kind (the ring's ``observer`` column)."""
        return {kind: mode for mode, (kind, _limit, _need) in self._observers.items()}

    def fill(self) -> int:
        """A continuous episode's tables topped up: the rows of the samples from the last
        filled to the loop's sample plus the tables' length (what the loop has read is
        free); returns the rows written (0 for an episode of known length: its tables are
        whole)."""
        if not self.continuous:
            return 0
        with self._lock:
            ctl, n = self.ctl, len(self.inputs.t_s)
            k0, k1 = int(ctl[Word.FILLED]), int(ctl[Word.SAMPLE]) + n
            if k1 <= k0:
                return 0
            index = np.arange(k0, k1) % n
            self.inputs.t_s[index] = sample_stamps(k0, k1, self.setup.episode.spec.period_s)
            self.inputs.noise[0, index] = self._noise.rows(k1 - k0)
            for slot in self._live_slots():
                self._write_references(slot, k0, k1)
            ctl[Word.FILLED] = k1  # (after the rows: one aligned int64 store)
            return k1 - k0

    def _live_slots(self) -> set[int]:
        """The reference tables the loop reads or may read next: the one in use, and the
        one of a set handed over and not taken yet (the other is written whole, from the
        loop's sample on, when a set next names it). Called under the lock, so no set is
        handed over meanwhile."""
        ctl, live = self.ctl, set()
        # (pending first: a set the loop takes after this read is in use by the next one)
        if ctl[Word.PARAM_SEQ] != ctl[Word.PARAM_ACK]:
            live.add(int(self.params[ctl[Word.PARAM_SEQ] % 2, _P_REF_SLOT]))
        live.add(int(self.inputs.ref_index[0]))
        return live

    def _write_references(self, slot: int, k0: int, k1: int) -> None:
        """Table ``slot``'s rows of samples k0 to k1 (exclusive), from its reference."""
        n = len(self.inputs.t_s)
        self.inputs.reference[slot, np.arange(k0, k1) % n] = reference_rows(
            self._signals[slot], k0, k1, self.setup.episode.spec.period_s)

    def take(self) -> np.ndarray:
        """The rows the loop wrote since the last call (copies; the ring's slots freed)."""
        ctl, size = self.ctl, len(self.ring)
        head, tail = int(ctl[Word.HEAD]), int(ctl[Word.TAIL])
        index = np.arange(tail, head) % size
        rows = self.ring[index].copy()
        ctl[Word.TAIL] = head  # (after the copy)
        self._rows.append(rows)
        self._kept += len(rows)
        # A continuous episode keeps its tail alone (the supervisor's replay looks back over
        # its force-rate window, much shorter).
        while self.continuous and self._kept - len(self._rows[0]) >= len(self.inputs.t_s):
            self._kept -= len(self._rows.pop(0))
        return rows

    def taken(self) -> np.ndarray:
        """Every row taken so far (a continuous episode's: its last ones), and what is left in
        the ring (the ring's columns)."""
        self.take()
        return np.concatenate(self._rows)

    def result(self) -> EpisodeData:
        """The episode as the twin reports it (its rows from every :meth:`take`, its end and
        note; a continuous episode's last rows); call after the loop ended, with no row
        dropped."""
        rows = self.taken()
        if self.ctl[Word.DROPS]:
            raise RuntimeError(f'{int(self.ctl[Word.DROPS])} rows dropped by the full ring')
        return finish(self._final_setup(), rows[:, :N_ROW], self.end, self.out.last[0],
                      _first(rows))

    @property
    def end(self) -> End:
        """How the loop ended (once :attr:`done`)."""
        return End(int(self.ctl[Word.END]))

    def fault(self) -> Fault | None:
        """After an end on a safety fault (End.SAFETY_*), the supervisor's fault as it would
        have latched it (replayed from the rows taken); None after any other end."""
        if self.end not in (End.SAFETY_MEASUREMENT, End.SAFETY_COMMAND):
            return None
        rows = self.taken()
        return replay_supervisor(self._final_setup(), rows[:, :N_ROW], self.out.last[0],
                                 _first(rows)).fault

    def _final_setup(self) -> EpisodeSetup:
        """The episode as it ended: with the command limit of the last set taken (the
        supervisor's words are replayed with it)."""
        e = self.setup.episode
        limit = float(self.inputs.safety_f[0, COMMAND_LIMIT])
        records = dataclasses.replace(e.records, safety=dataclasses.replace(
            e.records.safety, command_limit_v=limit))
        return dataclasses.replace(self.setup, episode=BatchEpisode(e.spec, records))


def _pack_observers(inputs: BatchInputs, episode: BatchEpisode
                    ) -> tuple[dict[str, tuple[int, float, int]], dict[str, str]]:
    """Every mode's estimator packed into ``inputs`` (one episode's) beside the episode's
    own, by the batch's own packing: each mode's (kind, miss limit [N], misses to diverge),
    and why a mode cannot run (its design fails on these records)."""
    observers, unavailable = {}, {}
    own = episode.spec.mode
    for mode in MODES:
        try:
            m = inputs if mode == own else pack(
                [BatchEpisode(dataclasses.replace(episode.spec, mode=mode), episode.records)],
                2, episode.spec.period_s)[0]
        except (ValueError, np.linalg.LinAlgError) as exc:  # (ParameterError is a ValueError)
            unavailable[mode] = str(exc)
            continue
        observers[mode] = (int(m.obs_kind[0]), float(m.kal_limit[0]), int(m.kal_need[0]))
        if mode == own:
            continue
        for name in _OBSERVER_COLUMNS[mode]:
            getattr(inputs, name)[0] = getattr(m, name)[0]
    return observers, unavailable


# The inputs' columns of each mode's estimator alone (BatchInputs; the miss limits, which a
# Kalman and an ESO share, are the parameter set's).
_OBSERVER_COLUMNS = {'measured': ('deriv', 'obs_areas'),
                     'kalman': ('kal_ad', 'kal_bd', 'kal_gain', 'kal_model'),
                     'eso': ('eso_ad', 'eso_bu', 'eso_gain', 'kal_model', 'obs_areas')}


def _first(rows: np.ndarray) -> int:
    """The sample number of the first of ring rows (0 for none)."""
    return int(rows[0, _K]) if len(rows) else 0


def _schedule_this_thread(s: LoopScheduling) -> list[str]:
    """The calling thread's scheduling (Linux: pid 0 is the calling thread); one line per
    refusal (the loop runs on, unprivileged)."""
    warnings = []
    fifo = s.rt_priority > 0
    if fifo:
        try:
            fifo_this_thread(s.rt_priority)
        except OSError as exc:
            fifo = False
            warnings.append(f'SCHED_FIFO {s.rt_priority} refused ({exc.strerror}): the loop '
                            'runs at normal priority (see docs/live.md: rtprio limits)')
    if not fifo:  # (SCHED_FIFO needs neither: it preempts, and has no slack)
        for asked, request in ((s.short_slice_ns, request_short_slice),
                               (s.timer_slack_ns, request_timer_slack)):
            if asked and (why := request(asked)):
                warnings.append(why)
    if s.cpu >= 0:
        try:
            os.sched_setaffinity(0, {s.cpu})
        except OSError as exc:
            warnings.append(f'pinning to CPU {s.cpu} refused ({exc.strerror})')
    if s.lock_memory and (why := lock_memory()):
        warnings.append(why)
    return warnings
