"""The batched twin: many episodes (gain sets x scenarios) in one compiled kernel.

Each episode runs exactly the per-sample sequence of :func:`ehs_episodes.twin.run_twin` (the
graph's lockstep), through the very functions the nodes call per sample: the plant's RK4
(:func:`~ehs_plant_sim.dynamics.rk4_lanes`), its readings and converter
(:func:`~ehs_plant_sim.dynamics.sensor_outputs`, :func:`~ehs_plant_sim.simulator.adc_reading`),
the supervisor's checks (:mod:`ehs_rig.safety`), the observer's estimators
(:func:`~ehs_observer.differentiator.derivative_step`, :func:`~ehs_observer.kalman.kalman_step`,
:func:`~ehs_observer.eso.eso_step`)
and the law (:func:`~ehs_controller.backstepping.control_output`). What depends on time alone is
computed once in Python by the same objects the nodes use: the reference
(:class:`~ehs_controller.reference.ReferenceSignal`) and the sensor noise
(:class:`~ehs_plant_sim.simulator.SensorNoise`), so a batch equals the per-sample twin, and
the graph, to the last bit.

The kernel runs blocks of 8 episodes in lockstep, their plants advanced together by
:func:`~ehs_plant_sim.dynamics.rk4_lanes` (each lane's arithmetic that of the lane alone, so
the block never changes a result), and the blocks with numba's ``prange`` (one thread per
core; blocks are independent, so neither the thread count nor the batch's order changes a
result). The realtime loop (:mod:`ehs_episodes.rt_loop`) runs the same sample,
:func:`lanes_sample`, on a one-lane block at each deadline. An episode that ends early gets
its note from the supervisor's, the observer's or the plant's own words, re-derived from its
samples. No rclpy.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, NamedTuple

import numba
import numpy as np
from numba import njit, prange

from ehs_common.compiled import njit_no_runtime
from ehs_common.model import N_MODEL, ReducedModel
from ehs_common.outcomes import EpisodeEnd
from ehs_common.topics import sample_time_ns
from ehs_controller.backstepping import Gains, control_output
from ehs_controller.command_step import state_usable
from ehs_controller.reference import ReferenceSignal
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import safe_hold_note, safety_end
from ehs_observer.differentiator import derivative_step
from ehs_observer.eso import EsoStates, eso_step
from ehs_observer.kalman import KalmanStates, count_misses, kalman_step
from ehs_observer.measured import MeasuredStates, net_force, reading_problem, reading_usable
from ehs_observer.sources import make_source
from ehs_observer.state_step import StateOutcome, heard_command
from ehs_plant_sim.dynamics import (
    LANE_DT,
    LANE_FX,
    LANE_LAG,
    LANE_ORIFICE,
    LANE_STEPS,
    LANE_STROKE,
    N_COEFFS,
    N_STATES,
    lanes_scratch,
    rk4_lanes,
    sensor_outputs,
    true_forces,
)
from ehs_plant_sim.simulator import (
    PlantSimulator,
    SensorNoise,
    adc_reading,
    saturate_command,
    stroke_fault,
)
from ehs_rig.safety import Supervisor, command_ok, force_rate_push, within_limits


class End(IntEnum):
    """How a kernel episode ended (:func:`finish` turns it into an EpisodeEnd and a note).
    The realtime loop (:mod:`ehs_episodes.rt_loop`) ends two ways more of its own."""

    COMPLETED = 0
    SAFETY_MEASUREMENT = 1
    SAFETY_COMMAND = 2
    SAFE_HOLD = 3
    STROKE = 4
    STOPPED = 5   # the realtime loop: stopped from outside (an operator, the episode runner)
    WATCHDOG = 6  # the realtime loop: woke later than the measurement watchdog allows
    STARVED = 7   # the realtime loop, continuous: the tables Python fills ahead ran out


class _Observer(IntEnum):
    """Which state source an episode's observer runs."""

    MEASURED = 0
    KALMAN = 1
    ESO = 2


# The kernel's word on the last sample (columns of ``last``): the reading, the law's voltage,
# the innovation, xp, the observer's outcome, its state's validity, the law's u, whether it
# saturated and the lumped error the observer estimated [N/s] (the realtime loop publishes
# the last five with each sample).
(LAST_F, LAST_P1, LAST_P2, LAST_V, LAST_NU, LAST_XP, LAST_OUTCOME, LAST_VALID, LAST_U,
 LAST_SATURATED, LAST_D) = range(11)
N_LAST = 11
# The columns of an episode's rows: EpisodeData.COLUMNS, named here for the kernel.
_ROW = ('t_s', 'force_n', 'p1_pa', 'p2_pa', 'x1_n', 'x2_n_per_s', 'x3_n', 'reference_n',
        'voltage_v', 'true_force_n', 'true_x2_n_per_s', 'true_x3_n', 'applied_v', 'rig_sample')
(_T, _FORCE, _P1, _P2, _X1, _X2, _X3, _REFERENCE, _VOLTAGE, _TRUE_F, _TRUE_X2, _TRUE_X3,
 _APPLIED, _SAMPLE) = range(len(_ROW))
if _ROW != EpisodeData.COLUMNS:  # (numba compiles the names above in as constants)
    raise ImportError(f'twin_batch: the row columns {_ROW} are not EpisodeData.COLUMNS')
_N_COLUMNS = len(_ROW)
# The columns of the reference rows (ReferenceSignal.at): the force and its derivatives, in
# the order of a Reference (control_output takes a row as one).
_R, _R_D1, _R_D2, _R_D3 = range(4)
# Episodes a kernel thread runs in lockstep, their plants advanced together by rk4_lanes
# (8: the throughput of the paper plant's RK4 stops growing past it on this machine's cores).
_LANES = 8
# The columns of an episode's plant settings: the integrator's lanes' (LANE_*), then the
# sensor delay [samples] and the valve's voltage limit [V].
_DELAY = 4
_VOLTAGE_LIMIT = 2
# The converter's columns: on (1.0) or off, the force and pressure LSBs, their ranges.
_ADC_ON, _ADC_LSB_F, _ADC_LSB_P, _ADC_RANGE_F, _ADC_RANGE_P = range(5)
# The supervisor's columns: the reading bounds (within_limits: 5), the force rate [N per
# sample], the command limit [V].
_N_BOUNDS, _RATE, COMMAND_LIMIT = 5, 5, 6


@dataclass(frozen=True)
class BatchEpisode:
    """One episode of a batch: its options and what the graph's nodes would hold."""

    spec: EpisodeSpec
    records: GraphRecords = GraphRecords()


class BatchInputs(NamedTuple):
    """The kernel's inputs: one row per episode (float64 unless said), then the tables the
    episodes index (noise and reference rows) and the samples' stamps."""

    gains: np.ndarray        # (B, 3) k1, k2, k3
    ctl_model: np.ndarray    # (B, N_MODEL) the controller's reduced model
    ctl_limit: np.ndarray    # (B,) the law's voltage limit [V]
    ctl_comp: np.ndarray     # (B,) 1.0: the law cancels the observer's lumped error, 0.0 not
    obs_kind: np.ndarray     # (B,) int: _Observer
    obs_areas: np.ndarray    # (B, 2) measured states and ESO: A1, A2 [m^2]
    deriv: np.ndarray        # (B, 4) measured states: the differentiator's coefficients
    kal_ad: np.ndarray       # (B, 3, 3) Kalman: the discrete model
    kal_bd: np.ndarray       # (B, 3)
    kal_gain: np.ndarray     # (B, 3)
    kal_model: np.ndarray    # (B, N_MODEL) the observer's reduced model (Kalman and ESO)
    kal_limit: np.ndarray    # (B,) the innovation a miss exceeds [N] (Kalman and ESO)
    kal_need: np.ndarray     # (B,) int: misses in a row that declare a divergence (both)
    eso_ad: np.ndarray       # (B, 4, 4) ESO: the discrete model
    eso_bu: np.ndarray       # (B, 4)
    eso_gain: np.ndarray     # (B, 4, 2) its gain (padded_gain)
    coeffs: np.ndarray       # (B, N_COEFFS) the plant's packed coefficients
    x0: np.ndarray           # (B, N_STATES) the plant at rest
    plant_int: np.ndarray    # (B, 5) int: the LANE_* columns, then _DELAY
    plant_f: np.ndarray      # (B, 3) LANE_DT, LANE_STROKE, _VOLTAGE_LIMIT
    adc: np.ndarray          # (B, 5) the _ADC_* columns
    safety_f: np.ndarray     # (B, 7) the supervisor's columns (bounds, _RATE, COMMAND_LIMIT)
    window: np.ndarray       # (B,) int: the force-rate window [samples]
    initial: np.ndarray      # (B,) the force the rig rests at [N]
    noise_index: np.ndarray  # (B,) int: the episode's row of ``noise``
    ref_index: np.ndarray    # (B,) int: the episode's row of ``reference``
    last_sample: np.ndarray  # (B,) int: the episode's last sample (-1: none, the realtime
    #                          loop's continuous episode, whose tables are rings)
    noise: np.ndarray        # (noises, N, 3) sensor noise per sample [N, Pa, Pa]
    reference: np.ndarray    # (references, N, 4) the _R* columns per sample
    t_s: np.ndarray          # (N,) each sample's stamp [s]

    @classmethod
    def zeros(cls, count: int) -> BatchInputs:
        """Rows of zeros for ``count`` episodes (the tables empty: ``_replace`` them)."""
        z = functools.partial(np.zeros, dtype=float)
        i = functools.partial(np.zeros, dtype=np.int64)
        return cls(gains=z((count, 3)), ctl_model=z((count, N_MODEL)), ctl_limit=z(count),
                   ctl_comp=z(count), obs_kind=i(count), obs_areas=z((count, 2)),
                   deriv=z((count, 4)), kal_ad=z((count, 3, 3)), kal_bd=z((count, 3)),
                   kal_gain=z((count, 3)), kal_model=z((count, N_MODEL)), kal_limit=z(count),
                   kal_need=i(count), eso_ad=z((count, 4, 4)), eso_bu=z((count, 4)),
                   eso_gain=z((count, 4, 2)),
                   coeffs=z((count, N_COEFFS)), x0=z((count, N_STATES)),
                   plant_int=i((count, 5)), plant_f=z((count, 3)), adc=z((count, 5)),
                   safety_f=z((count, 7)), window=i(count), initial=z(count),
                   noise_index=i(count), ref_index=i(count), last_sample=i(count),
                   noise=z((0, 0, 3)),
                   reference=z((0, 0, 4)), t_s=z(0))


class BatchOutputs(NamedTuple):
    """What the kernel writes: each episode's rows, their count, its End, its last word."""

    rows: np.ndarray    # (B, N, _N_COLUMNS)
    counts: np.ndarray  # (B,) int
    ends: np.ndarray    # (B,) int: End
    last: np.ndarray    # (B, N_LAST)

    @classmethod
    def zeros(cls, count: int, n: int) -> BatchOutputs:
        """For ``count`` episodes of ``n`` samples."""
        return cls(np.zeros((count, n, _N_COLUMNS)), np.zeros(count, dtype=np.int64),
                   np.zeros(count, dtype=np.int64), np.zeros((count, N_LAST)))


def run_twin_batch(episodes: list[BatchEpisode]) -> list[EpisodeData]:
    """Run the episodes in one compiled batch; each result equals ``run_twin(spec, records)``.

    Episodes of different lengths or periods run as separate batches.
    """
    out: list[EpisodeData | None] = [None] * len(episodes)
    groups: dict[tuple[int, float], list[int]] = {}
    for i, e in enumerate(episodes):
        groups.setdefault((e.spec.samples, e.spec.period_s), []).append(i)
    for (n, period), index in groups.items():
        for i, data in zip(index, _run_group([episodes[i] for i in index], n, period),
                           strict=True):
            out[i] = data
    return [d for d in out if d is not None]


def _run_group(episodes: list[BatchEpisode], n: int, period_s: float) -> list[EpisodeData]:
    inputs, setups, order, bounds = pack(episodes, n, period_s)
    res = BatchOutputs.zeros(len(episodes), n)
    _kernel(np.array(bounds, dtype=np.int64), inputs, res)
    out: list[EpisodeData | None] = [None] * len(order)
    for b, setup in enumerate(setups):
        out[order[b]] = finish(setup, res.rows[b, :res.counts[b]], End(int(res.ends[b])),
                               res.last[b])
    return [d for d in out if d is not None]


def pack(episodes: list[BatchEpisode], n: int,
         period_s: float) -> tuple[BatchInputs, list[EpisodeSetup], list[int], list[int]]:
    """The kernel's inputs for episodes of ``n`` samples at ``period_s`` [s]: the inputs (row
    b: episode ``order[b]``), what :func:`finish` needs of each row, the order, and the
    blocks' bounds (block i: rows ``bounds[i]`` to ``bounds[i + 1]``)."""
    packed = BatchInputs.zeros(len(episodes))
    noises: dict[tuple[Any, ...], int] = {}
    refs: dict[str, int] = {}
    setups = []
    t_s = sample_stamps(0, n, period_s)
    # Episodes whose plants integrate alike sit next to each other, so that they share lanes.
    templates = [_template_of(e) for e in episodes]
    keys = [_integrator(row) for row, _ in templates]
    order = sorted(range(len(episodes)), key=lambda i: keys[i])
    # Each block of lanes: up to _LANES episodes of one kind, from bounds[i] to bounds[i + 1];
    # narrower when there are fewer episodes than threads x _LANES, so every thread has some.
    width = max(1, min(_LANES, -(-len(order) // numba.get_num_threads())))
    bounds = [0]
    for b in range(1, len(order) + 1):
        if (b == len(order) or b - bounds[-1] == width
                or keys[order[b]] != keys[order[b - 1]]):
            bounds.append(b)
    for b, i in enumerate(order):
        setup = _pack(packed, b, episodes[i], templates[i])
        setups.append(setup)
        packed.noise_index[b] = noises.setdefault(setup.noise_key, len(noises))
        packed.ref_index[b] = refs.setdefault(setup.reference.spec, len(refs))
    packed.last_sample[:] = n - 1
    inputs = packed._replace(
        noise=np.stack([_noise_rows(key, n) for key in noises]),
        reference=np.stack([_reference_rows(spec, n, period_s) for spec in refs]), t_s=t_s)
    return inputs, setups, order, bounds


def _integrator(row: dict[str, Any]) -> tuple[int, ...]:
    """What lanes advanced together must share (rk4_lanes): lag, orifice, steps, flags."""
    return tuple(row['plant_int'][i] for i in (LANE_LAG, LANE_ORIFICE, LANE_STEPS, LANE_FX))


@dataclass(frozen=True)
class EpisodeSetup:
    """What :func:`finish` needs to word an episode's end as the per-sample twin does."""

    episode: BatchEpisode
    reference: ReferenceSignal
    noise_key: tuple[Any, ...]
    stroke_m: float


def _template_of(e: BatchEpisode) -> tuple[dict[str, Any], EpisodeSetup]:
    """The episode's :func:`_template`: its row but for its gains and seed."""
    return _template(e.records, dataclasses.replace(e.spec, gains=Gains(), seed=0))


def _pack(p: BatchInputs, b: int, e: BatchEpisode,
          template: tuple[dict[str, Any], EpisodeSetup]) -> EpisodeSetup:
    """Fill row ``b``: the gains, the seed, and the rest from the episode's template."""
    spec = e.spec
    row, setup = template
    for name, value in row.items():
        getattr(p, name)[b] = value
    g = spec.gains
    p.gains[b] = (g.k1, g.k2, g.k3)
    return dataclasses.replace(setup, episode=e,
                               noise_key=(spec.seed, *setup.noise_key[1:]))


@functools.lru_cache(maxsize=256)
def _template(r: GraphRecords, spec: EpisodeSpec) -> tuple[dict[str, Any], EpisodeSetup]:
    """An episode's row but for its gains and seed, from the same objects :func:`run_twin`
    builds (kept: the scenarios of a session repeat for every candidate)."""
    settings = spec.simulation(r.simulation)
    plant = PlantSimulator(r.plant, settings, r.effects)
    supervisor = Supervisor(r.safety, settings.period_s)
    source = make_source(spec.mode, r.observer_plant, spec.period_s, spec.derivative_cutoff_hz,
                         r.kalman, r.eso)
    reference = ReferenceSignal.parse(spec.reference)
    row: dict[str, Any] = {
        'ctl_model': ReducedModel.from_parameters(r.controller_plant).vector,
        'ctl_limit': r.controller.voltage_limit_v,
        'ctl_comp': float(spec.compensate_disturbance)}
    if isinstance(source, EsoStates):
        row.update(obs_kind=_Observer.ESO, eso_ad=source.ad, eso_bu=source.bu,
                   eso_gain=source.gain,
                   kal_model=ReducedModel.from_parameters(r.observer_plant).vector,
                   kal_limit=source.miss_limit_n, kal_need=source.settings.divergence_samples,
                   obs_areas=(r.observer_plant.area_head_m2, r.observer_plant.area_rod_m2))
    elif isinstance(source, KalmanStates):
        row.update(obs_kind=_Observer.KALMAN, kal_ad=source.ad, kal_bd=source.bd,
                   kal_gain=source.gain,
                   kal_model=ReducedModel.from_parameters(r.observer_plant).vector,
                   kal_limit=source.miss_limit_n, kal_need=source.settings.divergence_samples)
    else:
        assert isinstance(source, MeasuredStates)
        row.update(obs_kind=_Observer.MEASURED, obs_areas=(r.observer_plant.area_head_m2,
                                          r.observer_plant.area_rod_m2),
                   deriv=source.derivative.coeffs)
    f0 = reference.initial_force_n
    plant.reset(f0)
    fx = plant.effects
    steps = settings.substeps()
    row.update(
        coeffs=plant.coefficients, x0=plant.x.copy(), initial=f0,
        plant_int=_columns({LANE_LAG: settings.valve_lag, LANE_ORIFICE: settings.orifice_valve,
                            LANE_STEPS: steps, LANE_FX: plant.effect_flags,
                            _DELAY: fx.sensor_delay_samples}),
        plant_f=_columns({LANE_DT: settings.period_s / steps, LANE_STROKE: r.plant.stroke_m,
                          _VOLTAGE_LIMIT: settings.voltage_limit_v}),
        adc=(float(fx.adc), fx.adc_force_lsb_n, fx.adc_pressure_lsb_pa, fx.force_range_n,
             fx.pressure_range_pa),
        safety_f=(*supervisor.bounds, supervisor.rate_per_sample_n, r.safety.command_limit_v),
        window=supervisor.window_samples)
    noise_key = (settings.seed, settings.force_noise_std_n, settings.pressure_noise_std_pa,
                 settings.noise, plant.noise_pole)
    return row, EpisodeSetup(BatchEpisode(spec, r), reference, noise_key, r.plant.stroke_m)


def _columns(values: dict[int, Any]) -> tuple[Any, ...]:
    """A row of packed settings from {column: value} (every column 0 .. n - 1 given once)."""
    assert sorted(values) == list(range(len(values))), values
    return tuple(values[i] for i in range(len(values)))


@functools.lru_cache(maxsize=64)
def _noise_rows(key: tuple[Any, ...], n: int) -> np.ndarray:
    """The sensor noise of ``n`` samples, drawn by the simulator's own noise source."""
    seed, force_std, pressure_std, enabled, pole = key
    return SensorNoise(seed, force_std, pressure_std, enabled, pole).rows(n)


@functools.lru_cache(maxsize=64)
def _reference_rows(spec: str, n: int, period_s: float) -> np.ndarray:
    """The reference and its derivatives at each sample's stamp, as the controller takes it."""
    return reference_rows(ReferenceSignal.parse(spec), 0, n, period_s)


def reference_rows(ref: ReferenceSignal, k0: int, k1: int, period_s: float) -> np.ndarray:
    """The reference's rows (the _R* columns) of samples k0 to k1 (exclusive), at their stamps
    from sample 0's, as the controller takes it."""
    t0 = sample_time_ns(0, period_s)
    return np.array([ref.at((sample_time_ns(k, period_s) - t0) * 1e-9)
                     for k in range(k0, k1)]).reshape(k1 - k0, 4)


def sample_stamps(k0: int, k1: int, period_s: float) -> np.ndarray:
    """The stamps [s] of samples k0 to k1 (exclusive), as the plant stamps them."""
    return np.array([sample_time_ns(k, period_s) * 1e-9 for k in range(k0, k1)])


def replay_supervisor(setup: EpisodeSetup, rows: np.ndarray, last: np.ndarray,
                      first: int = 0) -> Supervisor:
    """The supervisor of an episode that ended on a safety fault (End.SAFETY_*), in its own
    words: the readings it passed replayed, then what it refused; its fault is latched.
    ``rows``: the episode's, or its last ones from sample ``first`` on (a continuous
    episode's tail: the supervisor's checks look back over its force-rate window alone)."""
    spec, r = setup.episode.spec, setup.episode.records
    sup = Supervisor(r.safety, spec.period_s)
    for i, row in enumerate(rows):
        k = first + i
        sup.measurement(k, float(row[_FORCE]), float(row[_P1]), float(row[_P2]),
                        sample_time_ns(k, spec.period_s) * 1e-9)
    count = first + len(rows)
    t = sample_time_ns(count, spec.period_s) * 1e-9
    if sup.measurement(count, float(last[LAST_F]), float(last[LAST_P1]), float(last[LAST_P2]),
                       t):
        sup.command(float(last[LAST_V]), t)
    return sup


def finish(setup: EpisodeSetup, rows: np.ndarray, code: End, last: np.ndarray,
           first: int = 0) -> EpisodeData:
    """The episode's data, its end and the note the per-sample twin would have written
    (``rows``: the episode's, or a continuous episode's tail from sample ``first`` on)."""
    arrays: dict[str, Any] = dict(zip(EpisodeData.COLUMNS, rows.T.copy(), strict=True))
    notes: list[str] = []
    end = EpisodeEnd.COMPLETED
    spec, r = setup.episode.spec, setup.episode.records
    count = first + len(rows)
    if code in (End.SAFETY_MEASUREMENT, End.SAFETY_COMMAND):
        end = safety_end(replay_supervisor(setup, rows, last, first), notes)
    elif code == End.SAFE_HOLD:
        outcome = StateOutcome(int(last[LAST_OUTCOME]))
        problem = reading_problem(float(rows[-1, _FORCE]), float(rows[-1, _P1]),
                                  float(rows[-1, _P2])) or ''
        notes.append(safe_hold_note(count - 1, outcome, float(last[LAST_NU]), problem))
        end = EpisodeEnd.SAFE_HOLD
    elif code == End.STROKE:
        notes.append(str(stroke_fault(count * spec.period_s, float(last[LAST_XP]),
                                      setup.stroke_m)))
        end = EpisodeEnd.STROKE
    elif code == End.WATCHDOG:  # (the realtime loop: no row at the sample it woke late for)
        limit_ms = r.safety.measurement_timeout_periods * spec.period_s * 1e3
        notes.append(f'safety: no measurement for more than {limit_ms:.1f} ms before sample '
                     f'{count} (the loop woke late): valve held at 0 V')
        end = EpisodeEnd.WATCHDOG
    elif code == End.STOPPED:
        notes.append(f'stopped at sample {count}: valve at 0 V')
    elif code == End.STARVED:
        notes.append(f'the realtime loop\'s tables ran out before sample {count}: the process '
                     'filled none for their whole length (its Python side stalled): valve at 0 V')
        end = EpisodeEnd.ABORTED
    return EpisodeData(**arrays, notes=notes, end=end)


@njit(cache=True, parallel=True)
def _kernel(bounds: np.ndarray, inp: BatchInputs, out: BatchOutputs) -> None:
    """Every episode, sample by sample in the order of ``run_twin``, block by block (block i
    the episodes from ``bounds[i]`` to ``bounds[i + 1]``, one kind of plant integrator)."""
    for block in prange(len(bounds) - 1):  # blocks of episodes, independent of each other
        b0 = bounds[block]
        _run_lanes(b0, bounds[block + 1] - b0, inp, out)


@njit(cache=True)
def _run_lanes(b0: int, m: int, inp: BatchInputs, out: BatchOutputs) -> None:
    """Episodes b0 .. b0 + m - 1 in lockstep: each sample, every running episode measures,
    observes and commands as alone; then their plants advance together (:func:`rk4_lanes`).
    An episode that ends idles in its lane; the others go on as if it never ran."""
    lanes = lanes_at_rest(b0, m, inp)
    _samples(b0, inp, out, lanes)
    count, code = lanes[LANES_COUNT], lanes[LANES_CODE]
    out.counts[b0:b0 + m] = count
    out.ends[b0:b0 + m] = code


# Compiled without numba's runtime (NRT): the samples allocate nothing, and with NRT each
# array the inlined steps bind (a row, a field of the records or of the lanes' tuple) costs an
# atomic incref and decref that numba's refcount pruning leaves in branchy code. perf put 40% of
# the rig batch's time in NRT_incref/NRT_decref; without them an episode of 2 s took 1.6 ms of
# the kernel, against 3.0 ms (one thread; docs/tuning.md, "Without numba's reference counts").
@njit_no_runtime(cache=True)
def _samples(b0: int, inp: BatchInputs, out: BatchOutputs, lanes: tuple[Any, ...]) -> None:
    """The block's samples (:func:`lanes_sample`), until no episode runs on."""
    for k in range(len(inp.t_s)):
        if not lanes_sample(k, k, b0, inp, out.rows, out.last, inp.gains, lanes):
            break


# (The sample unpacks the records and the lanes' tuple each time it is inlined: free in
# :func:`_samples`, without NRT; the realtime loop, compiled with NRT, pays its counts.)
@njit(cache=True, inline='always')
def lanes_sample(k: int, kt: int, b0: int, inp: BatchInputs, rows: np.ndarray,
                 last: np.ndarray, gains: np.ndarray, lanes: tuple[Any, ...]) -> bool:
    """Sample k of the block's episodes (lane j: episode b0 + j; ``lanes`` from
    :func:`lanes_at_rest`): each running one measures, its supervisor checks, its observer
    and its law answer, its supervisor passes the command; then the plants advance one period
    together. ``kt``: the sample's row of the noise, reference and stamp tables (k, but in
    the realtime loop's continuous episode, whose tables are rings). Row k of an episode goes
    to ``rows[b, k % len(rows[b])]`` (the realtime loop keeps one), its gains are
    ``gains[b]``. False when no episode runs on."""
    (_gains, _ctl_model, _ctl_limit, _ctl_comp, _obs_kind, _obs_areas, _deriv, _kal_ad,
     _kal_bd, _kal_gain, _kal_model, _kal_limit, _kal_need, _eso_ad, _eso_bu, _eso_gain,
     _coeffs, x0, plant_int, _plant_f, adc, _safety_f, _window, _initial, noise_index,
     _ref_index, _last_sample, noise, _reference, _t_s) = inp
    (x, c, lane_int, lane_f, _ring_k, _ring_f, _ring_n, held, reading, _dstate, _kx, _misses,
     _diverged, applied, _heard, code, _count, running, ok, scratch, _ex) = lanes
    m = len(running)
    for j in range(m):
        if not running[j]:
            continue
        b = b0 + j
        readings = _measure(x[j], c[j], plant_int[b], noise[noise_index[b], kt], adc[b],
                            held[j], reading, k)
        lane_answer(k, k, kt, b, j, inp, rows, last, gains, lanes, readings,
                    true_forces(x[j], c[j]))
    if not running.any():
        return False
    # The plants of the running episodes advance one period together.
    rk4_lanes(x, applied, c, lane_int, lane_f, ok, scratch)
    _end_strokes(x, x0[b0:b0 + m], applied, ok, running, code, last[b0:b0 + m])
    return bool(running.any())


@njit(cache=True, inline='always')
def lane_answer(k: int, k_rate: int, kt: int, b: int, j: int, inp: BatchInputs,
                rows: np.ndarray, last: np.ndarray, gains: np.ndarray, lanes: tuple[Any, ...],
                readings: tuple[float, float, float],
                truth: tuple[float, float, float]) -> bool:
    """Sample k's answer of episode b (lane j) to its readings (force [N], P1, P2 [Pa]): the
    supervisor's checks (the force rate over ``k_rate``, the sample's number on the rig's
    own count; ``kt``: its row of the tables, as :func:`lanes_sample` says), the observer,
    the law, the command check, the row (``truth``: the plant's true x1, x2, x3, NaN on a
    real rig; its applied column is ``applied[j]`` as it stands: what the valve held over the
    period that ends here). True when the lane commands: then
    ``applied[j]`` is the valve's drive for the coming period [V]; False when its episode
    ended at this sample (``code[j]`` says how, ``count[j]`` whether the row was made).
    The simulator's sample (:func:`lanes_sample`) and the bridge's loop
    (:mod:`ehs_episodes.rt_bridge`) both answer through here."""
    (_gains, ctl_model, ctl_limit, ctl_comp, _obs_kind, _obs_areas, _deriv, _kal_ad, _kal_bd,
     _kal_gain, _kal_model, _kal_limit, _kal_need, _eso_ad, _eso_bu, _eso_gain, _coeffs, _x0,
     _plant_int, plant_f, _adc, safety_f, window, _initial, _noise_index, ref_index,
     last_sample, _noise, reference, t_s) = inp
    (_x, _c, _lane_int, _lane_f, ring_k, ring_f, ring_n, _held, _reading, _dstate, _kx,
     _misses, _diverged, applied, heard, code, count, running, _ok, _scratch, _ex) = lanes
    f, p1, p2 = readings
    last[b, LAST_F], last[b, LAST_P1], last[b, LAST_P2] = f, p1, p2
    # The supervisor checks it.
    if not _reading_passes(safety_f[b], ring_k[j, :window[b] + 1],
                           ring_f[j, :window[b] + 1], ring_n, j, k_rate, f, p1, p2):
        code[j], running[j] = End.SAFETY_MEASUREMENT, False
        return False
    tx1, tx2, tx3 = truth
    # The observer's step (d: the lumped error an ESO estimated, that the law cancels).
    valid, outcome, nu, x1, x2, x3, d = _observe(inp, lanes, b, j, k, f, p1, p2)
    # The controller's step: the law, or the safe hold.
    safe_hold = not state_usable(valid, x1, x2, x3)
    v, u, sat = 0.0, 0.0, False
    ref_b = reference[ref_index[b]]
    if not safe_hold:
        v, u, sat = control_output(ctl_model[b], gains[b, 0], gains[b, 1],
                                   gains[b, 2], ctl_limit[b], x1, x2, x3, ref_b[kt],
                                   d if ctl_comp[b] != 0.0 else 0.0)
    last[b, LAST_V], last[b, LAST_NU], last[b, LAST_OUTCOME] = v, nu, outcome
    last[b, LAST_VALID], last[b, LAST_U], last[b, LAST_SATURATED] = valid, u, sat
    last[b, LAST_D] = d
    # The supervisor passes the command, or latches.
    if not command_ok(v, safety_f[b, COMMAND_LIMIT]):
        code[j], running[j] = End.SAFETY_COMMAND, False
        return False
    row = rows[b, k % rows.shape[1]]
    row[_T], row[_FORCE], row[_P1], row[_P2] = t_s[kt], f, p1, p2
    row[_X1], row[_X2], row[_X3], row[_REFERENCE], row[_VOLTAGE] = \
        x1, x2, x3, ref_b[kt, _R], v
    row[_TRUE_F], row[_TRUE_X2], row[_TRUE_X3] = tx1, tx2, tx3
    row[_APPLIED], row[_SAMPLE] = applied[j], k
    count[j] = k + 1
    if safe_hold:
        code[j], running[j] = End.SAFE_HOLD, False
        return False
    if k == last_sample[b]:
        running[j] = False
        return False
    heard[j] = heard_command(v)
    applied[j] = saturate_command(v, plant_f[b, _VOLTAGE_LIMIT])
    return True


# Where lanes_at_rest's tuple keeps the lanes' valve drive [V], End and samples completed
# (anything added goes at its end: these stay), and the observers' states.
LANES_APPLIED, LANES_CODE, LANES_COUNT = 13, 15, 16
LANES_DSTATE, LANES_KX, LANES_MISSES, LANES_DIVERGED, LANES_HEARD, LANES_EX = 9, 10, 11, 12, \
    14, 20


@njit(cache=True, inline='always')
def lanes_at_rest(b0: int, m: int, inp: BatchInputs) -> tuple[Any, ...]:
    """The block's state at its episodes' start (lane j: episode b0 + j): the plants at rest
    (contiguous copies: rk4_lanes is compiled once, for the types the nodes call it with)
    and their integrator's columns, the supervisor's force-rate rings, the delayed readings,
    the estimators at the rest force, and the lanes' command, end and progress."""
    x = inp.x0[b0:b0 + m].copy()
    c = inp.coeffs[b0:b0 + m].copy()
    lane_int, lane_f = inp.plant_int[b0:b0 + m, :4].copy(), inp.plant_f[b0:b0 + m, :2].copy()
    ring_size = 1 + max(inp.window[b0:b0 + m])
    ring_k = np.zeros((m, ring_size), dtype=np.int64)
    ring_f = np.zeros((m, ring_size))
    ring_n = np.zeros(m, dtype=np.int64)
    held = np.zeros((m, 1 + max(inp.plant_int[b0:b0 + m, _DELAY]), 3))
    reading = np.zeros(3)
    dstate = np.zeros((m, 4))
    kx = np.zeros((m, 3))
    ex = np.zeros((m, 4))  # the ESO's x1, x2, x3, d
    for j in range(m):
        f0 = inp.initial[b0 + j]
        dstate[j, 0], dstate[j, 1] = f0, f0
        kx[j, 0], kx[j, 2] = f0, f0
        ex[j, 0], ex[j, 2] = f0, f0
    misses = np.zeros(m, dtype=np.int64)
    diverged = np.zeros(m, dtype=np.bool_)
    applied = np.zeros(m)  # the valve's drive over the coming period [V]
    heard = np.zeros(m)  # the command that answered the previous sample, as the observer heard
    code = np.full(m, End.COMPLETED.value, dtype=np.int64)
    count = np.zeros(m, dtype=np.int64)
    running = np.ones(m, dtype=np.bool_)
    ok = np.ones(m, dtype=np.bool_)
    scratch = lanes_scratch()
    return (x, c, lane_int, lane_f, ring_k, ring_f, ring_n, held, reading, dstate, kx, misses,
            diverged, applied, heard, code, count, running, ok, scratch, ex)


@njit(cache=True, inline='always')
def _measure(x: np.ndarray, c: np.ndarray, plant_int: np.ndarray, noise: np.ndarray,
             adc: np.ndarray, held: np.ndarray, reading: np.ndarray,
             k: int) -> tuple[float, float, float]:
    """One plant's readings of sample k: sensors, ``noise`` (the sample's row), converter,
    delay [N, Pa, Pa]."""
    sensor_outputs(x, c, plant_int[LANE_FX], reading)
    f = reading[0] + noise[0]
    p1 = reading[1] + noise[1]
    p2 = reading[2] + noise[2]
    if adc[_ADC_ON] != 0.0:
        f = adc_reading(f, adc[_ADC_LSB_F], -adc[_ADC_RANGE_F], adc[_ADC_RANGE_F])
        p1 = adc_reading(p1, adc[_ADC_LSB_P], 0.0, adc[_ADC_RANGE_P])
        p2 = adc_reading(p2, adc[_ADC_LSB_P], 0.0, adc[_ADC_RANGE_P])
    delay = plant_int[_DELAY]
    if delay > 0:
        slot = k % (delay + 1)
        held[slot, 0], held[slot, 1], held[slot, 2] = f, p1, p2
        oldest = max(0, k - delay) % (delay + 1)
        f, p1, p2 = held[oldest, 0], held[oldest, 1], held[oldest, 2]
    return f, p1, p2


@njit(cache=True, inline='always')
def _reading_passes(safety: np.ndarray, ring_k: np.ndarray, ring_f: np.ndarray,
                    ring_n: np.ndarray, j: int, k: int, f: float, p1: float, p2: float) -> bool:
    """The supervisor's checks of a reading: its bounds, then the force rate."""
    if not within_limits(safety[:_N_BOUNDS], f, p1, p2):
        return False
    ring_n[j], moved = force_rate_push(ring_k, ring_f, ring_n[j], k, f, safety[_RATE])
    return moved < 0


@njit(cache=True, inline='always')
def _observe(inp: BatchInputs, lanes: tuple[Any, ...], b: int, j: int, k: int, f: float,
             p1: float, p2: float) -> tuple[bool, int, float, float, float, float, float]:
    """Episode b's observer (lane j) on sample k's readings [N, Pa, Pa], as
    :class:`~ehs_observer.state_step.ObserverStep`: (valid, StateOutcome, innovation [N],
    x1 [N], x2 [N/s], x3 [N], the lumped error d an ESO estimated [N/s], else 0)."""
    kind = inp.obs_kind[b]
    dstate, kx, ex = lanes[LANES_DSTATE], lanes[LANES_KX], lanes[LANES_EX]
    misses, diverged, heard = lanes[LANES_MISSES], lanes[LANES_DIVERGED], lanes[LANES_HEARD]
    u = heard[j] if k > 0 else 0.0  # the command held since sample k - 1 [V]
    if not reading_usable(f, p1, p2):
        return False, StateOutcome.REJECTED.value, 0.0, 0.0, 0.0, 0.0, 0.0
    if kind == _Observer.KALMAN:
        valid, outcome, nu, x1, x2, x3 = _kalman(
            kx[j], inp.kal_ad[b], inp.kal_bd[b], inp.kal_gain[b], inp.kal_model[b],
            inp.kal_limit[b], inp.kal_need[b], misses, diverged, j, f, u)
        return valid, outcome, nu, x1, x2, x3, 0.0
    if kind == _Observer.ESO:
        areas = inp.obs_areas[b]
        valid, outcome, nu, x1, x2, x3 = _eso(inp, b, ex[j], misses, diverged, j, f,
                                              net_force(p1, p2, areas[0], areas[1]), u)
        return valid, outcome, nu, x1, x2, x3, ex[j, 3]
    x1, x2, x3 = _measured(dstate[j], inp.deriv[b], inp.obs_areas[b], f, p1, p2)
    return True, StateOutcome.OK.value, 0.0, x1, x2, x3, 0.0


@njit(cache=True, inline='always')
def _kalman(kx: np.ndarray, ad: np.ndarray, bd: np.ndarray, gain: np.ndarray,
            model: np.ndarray, limit: float, need: int, misses: np.ndarray,
            diverged: np.ndarray, j: int, f: float,
            u: float) -> tuple[bool, int, float, float, float, float]:
    """The Kalman observer's step on the force ``f`` [N] under the command ``u`` [V]:
    (valid, StateOutcome, innovation [N], x1 [N], x2 [N/s], x3 [N])."""
    nu = kalman_step(kx, ad, bd, gain, model, f, u)
    misses[j] = count_misses(misses[j], nu, limit)
    if misses[j] >= need:
        diverged[j] = True
    if diverged[j]:
        return False, StateOutcome.DIVERGED.value, nu, kx[0], kx[1], kx[2]
    return True, StateOutcome.OK.value, nu, kx[0], kx[1], kx[2]


@njit(cache=True, inline='always')
def _eso(inp: BatchInputs, b: int, ex: np.ndarray, misses: np.ndarray, diverged: np.ndarray,
         j: int, f: float, net_f: float, u: float) -> tuple[bool, int, float, float, float,
                                                            float]:
    """Episode b's extended-state observer (its state ``ex``, lane j) on the force ``f`` [N]
    and the pressures' net force ``net_f`` [N] under the command ``u`` [V], as
    :meth:`EsoStates.update`: (valid, StateOutcome, innovation [N], x1 [N], x2 [N/s],
    x3 [N]); its d stays in ``ex[3]``."""
    nu = eso_step(ex, inp.eso_ad[b], inp.eso_bu[b], inp.eso_gain[b], inp.kal_model[b], f,
                  net_f, u)
    misses[j] = count_misses(misses[j], nu, inp.kal_limit[b])
    if misses[j] >= inp.kal_need[b]:
        diverged[j] = True
    if diverged[j]:
        return False, StateOutcome.DIVERGED.value, nu, ex[0], ex[1], ex[2]
    return True, StateOutcome.OK.value, nu, ex[0], ex[1], ex[2]


@njit(cache=True, inline='always')
def _measured(dstate: np.ndarray, deriv: np.ndarray, areas: np.ndarray, f: float, p1: float,
              p2: float) -> tuple[float, float, float]:
    """Measured states: the force, its filtered derivative, the net force of the pressures."""
    return f, derivative_step(dstate, deriv, f), net_force(p1, p2, areas[0], areas[1])


@njit(cache=True, inline='always')
def _end_strokes(x: np.ndarray, x0: np.ndarray, applied: np.ndarray, ok: np.ndarray,
                 running: np.ndarray, code: np.ndarray, last: np.ndarray) -> None:
    """After the plants advanced: an episode whose piston left its stroke ends; an ended
    episode's lane idles at its start, at 0 V (its arithmetic goes on, the lanes' stages
    stay in step, but can never overflow)."""
    for j in range(len(running)):
        if running[j] and not ok[j]:
            last[j, LAST_XP] = x[j, 0]
            code[j], running[j] = End.STROKE, False
        if not running[j]:
            for i in range(x.shape[1]):  # (a loop: a slice copy may allocate, which needs NRT)
                x[j, i] = x0[j, i]
            applied[j] = 0.0
