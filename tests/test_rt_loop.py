"""The realtime loop's compiled core (ehs_episodes.rt_loop): the twin's numbers, a fault's 0 V
within its period, the full ring, a parameter set landing whole, and no GIL.

The clock is injected (each sample's wake-up given), so what is judged is which sample did
what, never how fast the machine is.
"""
from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import errno
import os
import platform
import re
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from ehs_common.outcomes import EpisodeEnd
from ehs_common.parameters import replace_validated
from ehs_common.rt_os import FUTEX_WAIT, SYS_FUTEX
from ehs_controller.backstepping import Gains
from ehs_controller.reference import ReferenceSignal
from ehs_episodes import rt_loop
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.rt_loop import (
    N_ROW,
    RING_EXTRA,
    LoopParameters,
    LoopScheduling,
    RealtimeLoop,
    Word,
)
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_batch import BatchEpisode, End, reference_rows
from ehs_observer.eso import EsoStates
from ehs_observer.kalman import KalmanStates
from ehs_observer.sources import MODES, make_source
from ehs_observer.state_step import heard_command

pytestmark = pytest.mark.pure

ROOT = Path(__file__).resolve().parents[1]
PAPER = GraphRecords()
RIG = GraphRecords.for_graph(GraphOptions(plant='rig'))
PERIOD_NS = 1_000_000
SEQ, K1 = N_ROW + RING_EXTRA.index('param_seq'), N_ROW + RING_EXTRA.index('k1')
REF_D = N_ROW + RING_EXTRA.index('reference_rate_n_per_s')
OBS = N_ROW + RING_EXTRA.index('observer')


def _on_time(spec: EpisodeSpec) -> np.ndarray:
    """An injected clock: every sample wakes at its deadline."""
    return np.arange(spec.samples, dtype=np.int64) * PERIOD_NS + 5_000_000_000


def _run(episode: BatchEpisode, wake_ns: np.ndarray | None = None,
         ring_rows: int = 8192) -> RealtimeLoop:
    loop = RealtimeLoop(episode, ring_rows=ring_rows,
                        wake_ns=_on_time(episode.spec) if wake_ns is None else wake_ns)
    loop.start()
    loop.go()
    assert loop.join(60.0)
    return loop


@pytest.mark.parametrize('records', [PAPER, RIG], ids=['paper', 'rig'])
@pytest.mark.parametrize('mode', MODES)
def test_the_loop_gives_the_twins_numbers(records: GraphRecords, mode: str) -> None:
    """Sample by sample, every column equal to the per-sample twin's, to the last bit."""
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), mode=mode, duration_s=0.4, seed=3,
                       reference='square:200:1000:5')
    got = _run(BatchEpisode(spec, records)).result()
    want = run_twin(spec, records)
    for column in EpisodeData.COLUMNS:
        np.testing.assert_array_equal(getattr(got, column), getattr(want, column),
                                      err_msg=column)
    assert (got.end, got.notes) == (want.end, want.notes)


def _changed(**sections: dict) -> GraphRecords:
    return dataclasses.replace(RIG, **{name: replace_validated(getattr(RIG, name), **values)
                                       for name, values in sections.items()})


@pytest.mark.parametrize('records, gains, mode, end', [
    (_changed(safety={'force_limit_n': 1005.0}), Gains(12494.0, 500.0, 100.0), 'measured',
     EpisodeEnd.SAFETY_LIMIT),                         # the supervisor's reading check
    (_changed(safety={'command_limit_v': 2.0}), Gains(12494.0, 500.0, 100.0), 'measured',
     EpisodeEnd.SAFETY_LIMIT),                         # the supervisor's command check
    (RIG, Gains(8732.4, 47.1, 43.3), 'kalman', EpisodeEnd.SAFE_HOLD),  # the observer's
    (_changed(plant={'stroke_m': 0.004}, safety={'force_limit_n': 1e6,
                                                 'force_rate_limit_n_per_s': 1e9}),
     Gains(12494.0, 500.0, 100.0), 'measured', EpisodeEnd.STROKE),    # the plant's
], ids=['reading', 'command', 'observer', 'stroke'])
def test_a_fault_in_each_stage_puts_0_v_on_the_valve_in_its_period(
        records: GraphRecords, gains: Gains, mode: str, end: EpisodeEnd) -> None:
    """The twin's end and note, and the valve at 0 V at the sample it ended, at that
    sample's own wake-up (the injected clock: no time passes within a period)."""
    spec = EpisodeSpec(gains=gains, mode=mode, duration_s=1.0, seed=1)
    loop = _run(BatchEpisode(spec, records))
    got, want = loop.result(), run_twin(spec, records)
    assert (got.end, got.notes, len(got)) == (end, want.notes, len(want))
    k = int(loop.ctl[Word.ZERO_SAMPLE])  # its row made (a safe hold, the stroke) or not
    assert k == len(want) - (end is not EpisodeEnd.SAFETY_LIMIT) < spec.samples - 1
    assert loop.valve[0] == 0.0 and loop.ctl[Word.ZERO_NS] == _on_time(spec)[k]
    # The supervisor's fault as the per-sample one latched it (a node latches it by its kind).
    fault = loop.fault()
    if end is EpisodeEnd.SAFETY_LIMIT:
        assert fault is not None and fault.kind in ('force', 'command')
        assert want.notes == [f'safety: {fault.reason}']
    else:
        assert fault is None


def test_a_late_wake_up_trips_the_watchdog_and_0_v_at_once() -> None:
    """A wake-up 25 periods after the last (the watchdog allows 20): the episode ends at that
    sample, WATCHDOG, valve at 0 V at that wake-up; the samples before it are the twin's."""
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=0.2)
    wake = _on_time(spec)
    wake[120:] += 24 * PERIOD_NS
    loop = _run(BatchEpisode(spec, RIG), wake)
    got = loop.result()
    assert got.end is EpisodeEnd.WATCHDOG and len(got) == 120, got.notes
    assert 'no measurement' in got.notes[0]
    assert (loop.valve[0], loop.ctl[Word.ZERO_SAMPLE], loop.ctl[Word.ZERO_NS]) == \
        (0.0, 120, wake[120])
    np.testing.assert_array_equal(got.force_n, run_twin(spec, RIG).force_n[:120])
    wake[120:] -= 5 * PERIOD_NS  # 20 periods: allowed
    assert _run(BatchEpisode(spec, RIG), wake).result().end is EpisodeEnd.COMPLETED


def test_a_limit_changes_with_its_set_and_a_bad_set_is_refused_whole() -> None:
    """A set whose command limit the law's output exceeds: the supervisor ends the episode at
    the first sample of that set; a set with one value out of its range changes nothing."""
    spec = EpisodeSpec(gains=Gains(12494.0, 500.0, 100.0), duration_s=5.0)
    loop = RealtimeLoop(BatchEpisode(spec, PAPER))
    loop.start()
    start = loop.parameters()
    assert (start.voltage_limit_v, start.command_limit_v) == (10.0, 10.0)
    with pytest.raises(ValueError, match='k2.*command_limit_v'):
        loop.set_parameters(LoopParameters(Gains(1.0, -1.0, 1.0), 5.0, -1.0))
    assert loop.ctl[Word.PARAM_SEQ] == 0
    loop.go()
    while loop.ctl[Word.HEAD] < 20:
        loop.join(1e-3)
    seq = loop.set_parameters(dataclasses.replace(start, command_limit_v=1e-3))
    assert loop.join(60.0)
    got = loop.result()
    k = int(loop.ctl[Word.ZERO_SAMPLE])
    assert got.end is EpisodeEnd.SAFETY_LIMIT and 'valve command' in got.notes[0]
    assert 20 <= k == len(got) < spec.samples
    assert set(loop.taken()[:, SEQ]) == {0} and loop.ctl[Word.PARAM_ACK] == seq


@pytest.mark.parametrize('mode', MODES)
def test_the_loop_allocates_nothing_once_it_is_ready(mode: str) -> None:
    """numba's runtime counts every allocation it makes: none from the loop's READY (its
    state allocated before) to its end, over a whole episode."""
    from numba.core.runtime import _nrt_python, rtsys
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), mode=mode, duration_s=0.5)
    loop = RealtimeLoop(BatchEpisode(spec, RIG), wake_ns=_on_time(spec))
    _nrt_python.memsys_enable_stats()
    try:
        loop.start()
        before = rtsys.get_allocation_stats()
        loop.go()
        assert loop.join(60.0)
        after = rtsys.get_allocation_stats()
    finally:
        _nrt_python.memsys_disable_stats()
    assert loop.ctl[Word.COUNT] == spec.samples
    assert (after.alloc - before.alloc, after.mi_alloc - before.mi_alloc) == (0, 0)


def test_a_stop_ends_the_episode_at_a_sample_boundary_with_0_v() -> None:
    """Stopped from Python while it runs on its own clock: STOPPED, the valve at 0 V, the
    rows before the stop the twin's."""
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=5.0)
    loop = RealtimeLoop(BatchEpisode(spec, PAPER))
    loop.start()
    loop.go()
    while loop.ctl[Word.HEAD] < 50:
        loop.join(1e-3)
    loop.stop()
    assert loop.join(60.0)
    got = loop.result()
    k = int(loop.ctl[Word.ZERO_SAMPLE])
    assert 50 <= k == len(got) < spec.samples and loop.valve[0] == 0.0
    assert got.end is EpisodeEnd.COMPLETED and got.notes == [f'stopped at sample {k}: valve '
                                                              'at 0 V']
    np.testing.assert_array_equal(got.voltage_v, run_twin(spec, PAPER).voltage_v[:k])


def test_a_full_ring_counts_its_drops_and_the_loop_goes_on() -> None:
    """Nobody takes the rows: the first 64 stay, the rest are counted as dropped, and the
    episode runs to its end (its last sample the twin's)."""
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=0.3)
    loop = _run(BatchEpisode(spec, PAPER), ring_rows=64)
    assert (loop.ctl[Word.COUNT], loop.ctl[Word.HEAD], loop.ctl[Word.DROPS]) == \
        (spec.samples, 64, spec.samples - 64)
    rows = loop.take()
    want = run_twin(spec, PAPER)
    np.testing.assert_array_equal(rows[:, 1], want.force_n[:64])
    assert loop.out.last[0, 0] == want.force_n[-1]
    with pytest.raises(RuntimeError, match='dropped'):
        loop.result()


def test_a_gain_set_lands_whole_at_one_sample() -> None:
    """Sets handed over while the loop runs (on its own clock): every row ran the set its
    sequence number names, all three gains of it, and the numbers only grow."""
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=0.6)
    loop = RealtimeLoop(BatchEpisode(spec, PAPER))
    loop.start()
    loop.go()
    sets = {0: (2000.0, 500.0, 100.0)}
    start = loop.parameters()
    i = 0
    while not loop.done:
        i += 1
        g = Gains(2000.0 + i, 500.0 + 2 * i, 100.0 + 3 * i)
        try:
            sets[loop.set_parameters(dataclasses.replace(start, gains=g))] = (g.k1, g.k2, g.k3)
        except TimeoutError:
            break  # (the episode ended while the set waited)
    assert loop.join(60.0)
    rows = loop.take()
    seq = rows[:, SEQ].astype(int)
    assert len(set(seq)) > 2, 'the loop took no set'
    assert np.all(np.diff(seq) >= 0)
    for s, gains in zip(seq, rows[:, K1:K1 + 3], strict=True):
        assert tuple(gains) == sets[s]


def _serve(loop: RealtimeLoop, until_head: int | None = None) -> list[np.ndarray]:
    """Python's side of an episode as the compiled deployment's publisher thread does it: the
    rows taken, the tables topped up, until the loop ends (or has written ``until_head`` rows)."""
    rows = []
    while not loop.done and (until_head is None or loop.ctl[Word.HEAD] < until_head):
        rows.append(loop.take())
        loop.fill()
        loop.join(1e-4)  # (a poll interval: the loop's words decide)
    rows.append(loop.take())
    return rows


def _continuous(episode: BatchEpisode) -> RealtimeLoop:
    """A continuous episode on tables of 64 rows, started on the injected clock (it waits for
    the rows :func:`_serve` fills)."""
    loop = RealtimeLoop(episode, wake_ns=_on_time(episode.spec), continuous=True,
                        table_rows=64)
    loop.start()
    loop.go()
    return loop


def _set_midway(loop: RealtimeLoop, head: int, p: LoopParameters) -> tuple[np.ndarray, int, int]:
    """Serve ``loop`` until it has written ``head`` rows, hand it ``p``, serve it to its end:
    every row, the set's number and the last row filled when it was handed over (the loop
    waits there until this thread fills on, so the set lands by then)."""
    before = _serve(loop, until_head=head)
    assert not loop.done
    filled = int(loop.ctl[Word.FILLED])
    seq = loop.set_parameters(p)
    return np.concatenate(before + _serve(loop)), seq, filled


@pytest.mark.parametrize('records, mode', [(PAPER, 'measured'), (RIG, 'kalman')],
                         ids=['paper', 'rig'])
def test_a_continuous_episode_is_the_twins_for_as_long_as_it_runs(records: GraphRecords,
                                                                  mode: str) -> None:
    """Tables of 64 rows (rings) that Python tops up as the loop reads them: 300 samples,
    the tables wrapped four times, every column the twin's 300-sample episode's to the last
    bit, the reference's derivatives too; then the injected clock runs out: STOPPED, 0 V."""
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), mode=mode, duration_s=0.299, seed=3,
                       reference='sine:600:300:7')
    loop = _continuous(BatchEpisode(spec, records))
    rows = np.concatenate(_serve(loop))
    want = run_twin(spec, records)
    assert len(rows) == spec.samples == 300
    for i, column in enumerate(EpisodeData.COLUMNS):
        np.testing.assert_array_equal(rows[:, i], getattr(want, column), err_msg=column)
    derivatives = reference_rows(ReferenceSignal.parse(spec.reference), 0, 300, spec.period_s)
    np.testing.assert_array_equal(rows[:, REF_D:REF_D + 3], derivatives[:, 1:])
    got = loop.result()  # (its last rows alone)
    assert loop.end is End.STOPPED and loop.valve[0] == 0.0
    assert got.notes == ['stopped at sample 300: valve at 0 V'] and 64 <= len(got) < 300
    np.testing.assert_array_equal(got.force_n, want.force_n[-len(got):])


def test_a_continuous_episode_whose_tables_nobody_fills_ends_at_0_v() -> None:
    """On its own clock, nobody topping its 16-row tables up: the loop ends the episode at
    sample 16 (STARVED), valve at 0 V, instead of reading a row twice."""
    records = _changed(safety={'measurement_timeout_periods': 1_000_000})  # (the machine's)
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=1.0)
    loop = RealtimeLoop(BatchEpisode(spec, records), continuous=True, table_rows=16)
    loop.start()
    loop.go()
    assert loop.join(60.0)
    got = loop.result()
    assert loop.end is End.STARVED and got.end is EpisodeEnd.ABORTED
    assert (loop.ctl[Word.ZERO_SAMPLE], len(got), loop.valve[0]) == (16, 16, 0.0)
    assert 'tables ran out before sample 16' in got.notes[0]


def test_a_reference_and_gains_changed_mid_episode_land_whole_at_one_sample() -> None:
    """A continuous episode (tables of 64 rows) given new gains and a new reference as one
    set: every row before one sample has the old gains and the old reference at its time,
    every row from it the new ones (the new reference at the episode's time, as the
    controller evaluates it)."""
    old, new = ReferenceSignal.parse('step:1000'), ReferenceSignal.parse('sine:500:100:3')
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=0.599, seed=2,
                       reference=old.spec)
    loop = _continuous(BatchEpisode(spec, RIG))
    rows, seq, filled = _set_midway(loop, 150, dataclasses.replace(
        loop.parameters(), reference=new, gains=Gains(1800.0, 400.0, 90.0)))
    assert len(rows) == spec.samples and loop.parameters().reference == new
    switch = int(np.argmax(rows[:, SEQ] == seq))
    assert 150 <= switch <= filled and np.all(rows[switch:, SEQ] == seq)
    np.testing.assert_array_equal(rows[:switch, K1:K1 + 3], [[2000.0, 500.0, 100.0]] * switch)
    np.testing.assert_array_equal(rows[switch:, K1:K1 + 3], [[1800.0, 400.0, 90.0]] *
                                  (len(rows) - switch))
    for signal, part in ((old, slice(0, switch)), (new, slice(switch, len(rows)))):
        k = rows[part, N_ROW + RING_EXTRA.index('sample')].astype(int)
        want = reference_rows(signal, int(k[0]), int(k[-1]) + 1, spec.period_s)
        np.testing.assert_array_equal(rows[part, EpisodeData.COLUMNS.index('reference_n')],
                                      want[:, 0])
        np.testing.assert_array_equal(rows[part, REF_D:REF_D + 3], want[:, 1:])


@pytest.mark.parametrize('before, after', [('kalman', 'eso'), ('measured', 'kalman'),
                                           ('eso', 'measured')])
def test_a_mode_changed_mid_episode_switches_as_the_observer_node_does(before: str,
                                                                       after: str) -> None:
    """The observer's mode set mid-episode lands at one sample: the rows before it are the
    twin's in the old mode; from it on every state is the new estimator's as the observer
    node builds it on a switch (reset at the rest force, then a Kalman or an ESO started from
    the last valid state), replayed in Python on the recorded readings and commands, to the
    last bit."""
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), mode=before, duration_s=0.4, seed=4,
                       reference='square:200:1000:5')
    loop = _continuous(BatchEpisode(spec, RIG))
    rows, seq, filled = _set_midway(loop, 100, dataclasses.replace(loop.parameters(),
                                                                    mode=after))
    assert len(rows) == spec.samples and loop.parameters().mode == after
    switch = int(np.argmax(rows[:, SEQ] == seq))
    assert 100 <= switch <= filled and np.all(rows[switch:, SEQ] == seq)
    kinds = {mode: kind for kind, mode in loop.observer_modes.items()}
    assert set(rows[:switch, OBS]) == {kinds[before]} and set(rows[switch:, OBS]) == {kinds[after]}
    want = run_twin(spec, RIG)
    for i, column in enumerate(EpisodeData.COLUMNS):
        np.testing.assert_array_equal(rows[:switch, i], getattr(want, column)[:switch],
                                      err_msg=column)
    col = {c: i for i, c in enumerate(EpisodeData.COLUMNS)}
    states = rows[:, [col['x1_n'], col['x2_n_per_s'], col['x3_n']]]
    source = make_source(after, RIG.observer_plant, spec.period_s, spec.derivative_cutoff_hz,
                         RIG.kalman, RIG.eso)
    source.reset(0.0)  # (the rest the episode started from)
    assert rows[switch - 1, N_ROW + RING_EXTRA.index('valid')] == 1.0
    if isinstance(source, (KalmanStates, EsoStates)):
        source.start_from(*states[switch - 1])
    for k in range(switch, len(rows)):
        est = source.update(rows[k, col['force_n']], rows[k, col['p1_pa']],
                            rows[k, col['p2_pa']], heard_command(rows[k - 1, col['voltage_v']]))
        assert tuple(states[k]) == est[:3], k


def hold_the_gil_while_the_loop_runs() -> None:
    """Start the loop, then hold the GIL in one C call (FUTEX_WAIT on the loop's DONE word,
    through ctypes.PyDLL, which keeps the GIL) until the loop wakes this thread: exit 0 if
    the loop finished its episode meanwhile, 1 if not."""
    spec = EpisodeSpec(gains=Gains(2000.0, 500.0, 100.0), duration_s=0.5)
    loop = RealtimeLoop(BatchEpisode(spec, PAPER), wake_ns=_on_time(spec))
    loop.start()
    syscall = ctypes.PyDLL(None, use_errno=True).syscall
    syscall.argtypes = [ctypes.c_long, ctypes.c_void_p, ctypes.c_int, ctypes.c_int,
                        ctypes.c_void_p]
    timeout = (ctypes.c_long * 2)(30, 0)  # [s, ns]
    done = loop.ctl.ctypes.data + Word.DONE * 8
    loop.go()
    syscall(SYS_FUTEX, done, FUTEX_WAIT, 0, ctypes.addressof(timeout))
    finished_while_held = bool(loop.ctl[Word.DONE])
    assert loop.join(60.0) and loop.result().end is EpisodeEnd.COMPLETED
    sys.exit(0 if finished_while_held else 1)


def test_the_loop_runs_a_whole_episode_while_python_holds_the_gil() -> None:
    """No Python runs anywhere in the process while the loop does its episode. In a process
    of its own: a loop that needed the GIL would hang it for good (even pytest's timeout
    needs the GIL), so the test judges the exit status under a timeout from outside."""
    try:
        out = subprocess.run([sys.executable, '-c', 'import tests.test_rt_loop as t; '
                              't.hold_the_gil_while_the_loop_runs()'], cwd=ROOT,
                             capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail('the loop never ran while another thread held the GIL (hung 120 s)')
    assert out.returncode == 0, out.stderr[-2000:]


def _slice_ns(tid: int) -> int | None:
    """The fair scheduler's slice of thread ``tid`` of this process [ns] (None: not shown)."""
    for line in Path(f'/proc/self/task/{tid}/sched').read_text().splitlines():
        if line.startswith('se.slice'):
            return int(line.split(':')[1])
    return None


def _slack_ns(tid: int) -> int:
    """Thread ``tid``'s timer slack [ns] (procfs shows a thread's own under its id)."""
    return int(Path(f'/proc/{tid}/timerslack_ns').read_text())


@contextlib.contextmanager
def _waiting_loop_thread(scheduling: LoopScheduling | None = None,
                         warnings: int = 0) -> Iterator[int]:
    """The id of a loop thread (normal scheduling, or ``scheduling`` without mlockall) waiting
    in compiled code for go(); it warned ``warnings`` times."""
    spec = EpisodeSpec(duration_s=0.01)
    loop = RealtimeLoop(BatchEpisode(spec, PAPER), wake_ns=_on_time(spec))
    loop.start(scheduling and dataclasses.replace(scheduling, lock_memory=False))
    try:
        assert loop._thread is not None and loop._thread.native_id is not None
        yield loop._thread.native_id
        assert len(loop.warnings) == warnings, loop.warnings
    finally:
        loop.go()
        assert loop.join(60.0)


def test_under_normal_scheduling_the_loop_thread_asks_for_a_short_slice() -> None:
    """The loop thread's slice is LoopScheduling's (0.1 ms), the calling thread's the default:
    so that under normal scheduling its wake-up preempts a thread on a longer slice."""
    with _waiting_loop_thread() as tid:
        got = _slice_ns(tid)
        release = tuple(int(v) for v in re.findall(r'\d+', platform.release())[:2])
        if got is None or release < (6, 12):  # (a fair task's own slice came with 6.12)
            pytest.skip(f'kernel {platform.release()}: no slice of its own for a fair task')
        assert got == LoopScheduling().short_slice_ns != _slice_ns(threading.get_native_id())


def test_under_normal_scheduling_the_loop_thread_sleeps_without_timer_slack() -> None:
    """The loop thread's timer slack is LoopScheduling's (1 ns), not a normal thread's 50 us,
    which the kernel would add to every wake-up and so to every sample's latency."""
    with _waiting_loop_thread() as tid:
        assert _slack_ns(tid) == LoopScheduling().timer_slack_ns != \
            _slack_ns(threading.get_native_id())


def test_a_loop_refused_sched_fifo_sleeps_as_one_at_normal_scheduling(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A loop thread that the OS refuses SCHED_FIFO runs on at normal priority (with the
    refusal's warning), so it takes normal scheduling's timer slack too."""
    def refuse(priority: int) -> None:
        raise OSError(errno.EPERM, os.strerror(errno.EPERM))
    monkeypatch.setattr(rt_loop, 'fifo_this_thread', refuse)
    with _waiting_loop_thread(LoopScheduling(rt_priority=20), warnings=1) as tid:
        assert _slack_ns(tid) == LoopScheduling().timer_slack_ns
