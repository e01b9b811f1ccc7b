"""The batched twin: many episodes (gain sets x scenarios) in one compiled kernel.

Each episode runs exactly the per-sample sequence of :func:`ehs_episodes.twin.run_twin` (the
graph's lockstep), through the very functions the nodes call per sample: the plant's RK4
(:func:`~ehs_plant_sim.dynamics.rk4_lanes`), its readings and converter
(:func:`~ehs_plant_sim.dynamics.sensor_outputs`, :func:`~ehs_plant_sim.simulator.adc_reading`),
the supervisor's checks (:mod:`ehs_rig.safety`), the observer's estimators
(:func:`~ehs_observer.differentiator.derivative_step`, :func:`~ehs_observer.kalman.kalman_step`)
and the law (:func:`~ehs_controller.backstepping.control_output`). What depends on time alone is
computed once in Python by the same objects the nodes use: the reference
(:class:`~ehs_controller.reference.ReferenceSignal`) and the sensor noise
(:class:`~ehs_plant_sim.simulator.SensorNoise`), so a batch equals the per-sample twin, and
the graph, to the last bit.

The kernel runs blocks of 8 episodes in lockstep, their plants advanced together by
:func:`~ehs_plant_sim.dynamics.rk4_lanes` (each lane's arithmetic that of the lane alone, so
the block never changes a result), and the blocks with numba's ``prange`` (one thread per
core; blocks are independent, so neither the thread count nor the batch's order changes a
result). An episode that ends early gets
its note from the supervisor's, the observer's or the plant's own words, re-derived from its
samples. No rclpy.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numba import njit, prange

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

# How a kernel episode ended (the kernel's codes; :func:`_finish` turns them into EpisodeEnd).
_COMPLETED, _SAFETY_MEASUREMENT, _SAFETY_COMMAND, _SAFE_HOLD, _STROKE = range(5)
# The kernel's word on the last sample: the reading, the law's voltage, the innovation, xp,
# the observer's outcome.
_LAST_F, _LAST_P1, _LAST_P2, _LAST_V, _LAST_NU, _LAST_XP, _LAST_OUTCOME = range(7)
_N_LAST = 7
_N_COLUMNS = len(EpisodeData.COLUMNS)
_KALMAN = 1
# Episodes a kernel thread runs in lockstep, their plants advanced together by rk4_lanes
# (8: the throughput of the paper plant's RK4 stops growing past it on this machine's cores).
_LANES = 8
# The columns of an episode's plant settings: the integrator's lanes' (LANE_*), then the
# sensor delay [samples] and the valve's voltage limit [V].
_DELAY = 4
_VOLTAGE_LIMIT = 2


@dataclass(frozen=True)
class BatchEpisode:
    """One episode of a batch: its options and what the graph's nodes would hold."""

    spec: EpisodeSpec
    records: GraphRecords = GraphRecords()


class _Packed:
    """The batch as the kernel's arrays, one row per episode (float64 unless said)."""

    def __init__(self, count: int) -> None:
        z = functools.partial(np.zeros, dtype=float)
        self.gains = z((count, 3))
        self.ctl_model = z((count, N_MODEL))
        self.ctl_limit = z(count)
        self.obs_kind = np.zeros(count, dtype=np.int64)
        self.obs_areas = z((count, 2))
        self.deriv = z((count, 4))
        self.kal_ad = z((count, 3, 3))
        self.kal_bd = z((count, 3))
        self.kal_gain = z((count, 3))
        self.kal_model = z((count, N_MODEL))
        self.kal_limit = z(count)
        self.kal_need = np.zeros(count, dtype=np.int64)
        self.coeffs = z((count, N_COEFFS))
        self.x0 = z((count, N_STATES))
        self.plant_int = np.zeros((count, 5), dtype=np.int64)  # the LANE_* columns, delay
        self.plant_f = z((count, 3))                           # LANE_DT, LANE_STROKE, limit
        self.adc = z((count, 5))                               # on, lsb F, lsb P, range F, P
        self.safety_f = z((count, 7))                          # bounds (5), rate, cmd limit
        self.window = np.zeros(count, dtype=np.int64)
        self.initial = z(count)
        self.noise_index = np.zeros(count, dtype=np.int64)
        self.ref_index = np.zeros(count, dtype=np.int64)

    def arrays(self) -> tuple[np.ndarray, ...]:
        """In the kernel's argument order."""
        return (self.gains, self.ctl_model, self.ctl_limit, self.obs_kind, self.obs_areas,
                self.deriv, self.kal_ad, self.kal_bd, self.kal_gain, self.kal_model,
                self.kal_limit, self.kal_need, self.coeffs, self.x0, self.plant_int,
                self.plant_f, self.adc, self.safety_f, self.window, self.initial,
                self.noise_index, self.ref_index)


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
    packed = _Packed(len(episodes))
    noises: dict[tuple[Any, ...], int] = {}
    refs: dict[str, int] = {}
    setups = []
    t_s = np.array([sample_time_ns(k, period_s) * 1e-9 for k in range(n)])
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
    noise = np.stack([_noise_rows(key, n) for key in noises])
    reference = np.stack([_reference_rows(spec, n, period_s) for spec in refs])
    rows = np.zeros((len(episodes), n, _N_COLUMNS))
    counts = np.zeros(len(episodes), dtype=np.int64)
    ends = np.zeros(len(episodes), dtype=np.int64)
    last = np.zeros((len(episodes), _N_LAST))
    args = (*packed.arrays(), noise, reference, t_s, rows, counts, ends, last)
    _kernel(np.array(bounds, dtype=np.int64), *args)
    out: list[EpisodeData | None] = [None] * len(order)
    for b, setup in enumerate(setups):
        out[order[b]] = _finish(setup, rows[b, :counts[b]], int(ends[b]), last[b])
    return [d for d in out if d is not None]


def _integrator(row: dict[str, Any]) -> tuple[int, ...]:
    """What lanes advanced together must share (rk4_lanes): lag, orifice, steps, flags."""
    return tuple(row['plant_int'][i] for i in (LANE_LAG, LANE_ORIFICE, LANE_STEPS, LANE_FX))


@dataclass(frozen=True)
class _Setup:
    """What :func:`_finish` needs to word an episode's end as the per-sample twin does."""

    episode: BatchEpisode
    reference: ReferenceSignal
    noise_key: tuple[Any, ...]
    stroke_m: float


def _template_of(e: BatchEpisode) -> tuple[dict[str, Any], _Setup]:
    """The episode's :func:`_template`: its row but for its gains and seed."""
    return _template(e.records, dataclasses.replace(e.spec, gains=Gains(), seed=0))


def _pack(p: _Packed, b: int, e: BatchEpisode,
          template: tuple[dict[str, Any], _Setup]) -> _Setup:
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
def _template(r: GraphRecords, spec: EpisodeSpec) -> tuple[dict[str, Any], _Setup]:
    """An episode's row but for its gains and seed, from the same objects :func:`run_twin`
    builds (kept: the scenarios of a session repeat for every candidate)."""
    settings = spec.simulation(r.simulation)
    plant = PlantSimulator(r.plant, settings, r.effects)
    supervisor = Supervisor(r.safety, settings.period_s)
    source = make_source(spec.mode, r.observer_plant, spec.period_s, spec.derivative_cutoff_hz,
                         r.kalman)
    reference = ReferenceSignal.parse(spec.reference)
    row: dict[str, Any] = {
        'ctl_model': ReducedModel.from_parameters(r.controller_plant).vector,
        'ctl_limit': r.controller.voltage_limit_v}
    if isinstance(source, KalmanStates):
        row.update(obs_kind=_KALMAN, kal_ad=source.ad, kal_bd=source.bd, kal_gain=source.gain,
                   kal_model=ReducedModel.from_parameters(r.observer_plant).vector,
                   kal_limit=source.miss_limit_n, kal_need=source.settings.divergence_samples)
    else:
        assert isinstance(source, MeasuredStates)
        row.update(obs_kind=0, obs_areas=(r.observer_plant.area_head_m2,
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
    return row, _Setup(BatchEpisode(spec, r), reference, noise_key, r.plant.stroke_m)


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
    ref = ReferenceSignal.parse(spec)
    return np.array([ref.at((sample_time_ns(k, period_s) - sample_time_ns(0, period_s))
                            * 1e-9) for k in range(n)])


def _finish(setup: _Setup, rows: np.ndarray, code: int, last: np.ndarray) -> EpisodeData:
    """The episode's data, its end and the note the per-sample twin would have written."""
    arrays: dict[str, Any] = dict(zip(EpisodeData.COLUMNS, rows.T.copy(), strict=True))
    notes: list[str] = []
    end = EpisodeEnd.COMPLETED
    spec, r = setup.episode.spec, setup.episode.records
    count = len(rows)
    if code in (_SAFETY_MEASUREMENT, _SAFETY_COMMAND):
        # The supervisor's own words: replay the readings it passed, then what it refused.
        sup = Supervisor(r.safety, spec.period_s)
        times = [sample_time_ns(k, spec.period_s) * 1e-9 for k in range(count + 1)]
        for k in range(count):
            sup.measurement(k, float(rows[k, 1]), float(rows[k, 2]), float(rows[k, 3]),
                            times[k])
        if sup.measurement(count, float(last[_LAST_F]), float(last[_LAST_P1]),
                           float(last[_LAST_P2]), times[count]):
            sup.command(float(last[_LAST_V]), times[count])
        end = safety_end(sup, notes)
    elif code == _SAFE_HOLD:
        k = count - 1
        outcome = StateOutcome(int(last[_LAST_OUTCOME]))
        problem = reading_problem(float(rows[k, 1]), float(rows[k, 2]),
                                  float(rows[k, 3])) or ''
        notes.append(safe_hold_note(k, outcome, float(last[_LAST_NU]), problem))
        end = EpisodeEnd.SAFE_HOLD
    elif code == _STROKE:
        notes.append(str(stroke_fault(count * spec.period_s, float(last[_LAST_XP]),
                                      setup.stroke_m)))
        end = EpisodeEnd.STROKE
    return EpisodeData(**arrays, notes=notes, end=end)


@njit(cache=True, parallel=True)
def _kernel(bounds: np.ndarray, gains: np.ndarray, ctl_model: np.ndarray, ctl_limit: np.ndarray,
            obs_kind: np.ndarray, obs_areas: np.ndarray, deriv: np.ndarray, kal_ad: np.ndarray,
            kal_bd: np.ndarray, kal_gain: np.ndarray, kal_model: np.ndarray,
            kal_limit: np.ndarray, kal_need: np.ndarray, coeffs: np.ndarray, x0: np.ndarray,
            plant_int: np.ndarray, plant_f: np.ndarray, adc: np.ndarray, safety_f: np.ndarray,
            window: np.ndarray, initial: np.ndarray, noise_index: np.ndarray,
            ref_index: np.ndarray, noise: np.ndarray, reference: np.ndarray, t_s: np.ndarray,
            rows: np.ndarray, counts: np.ndarray, ends: np.ndarray, last: np.ndarray) -> None:
    """Every episode, sample by sample in the order of ``run_twin``, block by block (block i
    the episodes from ``bounds[i]`` to ``bounds[i + 1]``, one kind of plant integrator)."""
    for block in prange(len(bounds) - 1):  # blocks of episodes, independent of each other
        b0 = bounds[block]
        _run_lanes(b0, bounds[block + 1] - b0, gains, ctl_model, ctl_limit, obs_kind,
                   obs_areas, deriv, kal_ad, kal_bd, kal_gain, kal_model, kal_limit, kal_need,
                   coeffs, x0, plant_int, plant_f, adc, safety_f, window, initial, noise_index,
                   ref_index, noise, reference, t_s, rows, counts, ends, last)


@njit(cache=True)
def _run_lanes(b0: int, m: int, gains: np.ndarray, ctl_model: np.ndarray,
               ctl_limit: np.ndarray, obs_kind: np.ndarray, obs_areas: np.ndarray,
               deriv: np.ndarray, kal_ad: np.ndarray, kal_bd: np.ndarray, kal_gain: np.ndarray,
               kal_model: np.ndarray, kal_limit: np.ndarray, kal_need: np.ndarray,
               coeffs: np.ndarray, x0: np.ndarray, plant_int: np.ndarray, plant_f: np.ndarray,
               adc: np.ndarray, safety_f: np.ndarray, window: np.ndarray, initial: np.ndarray,
               noise_index: np.ndarray, ref_index: np.ndarray, noise: np.ndarray,
               reference: np.ndarray, t_s: np.ndarray, rows: np.ndarray, counts: np.ndarray,
               ends: np.ndarray, last: np.ndarray) -> None:
    """Episodes b0 .. b0 + m - 1 in lockstep: each sample, every running episode measures,
    observes and commands as alone; then their plants advance together (:func:`rk4_lanes`).
    An episode that ends idles in its lane; the others go on as if it never ran."""
    n = len(t_s)
    # (contiguous copies: rk4_lanes is compiled once, for the types the nodes call it with)
    x = x0[b0:b0 + m].copy()
    c = coeffs[b0:b0 + m].copy()
    lane_int, lane_f = plant_int[b0:b0 + m, :4].copy(), plant_f[b0:b0 + m, :2].copy()
    ring_size = 1 + max(window[b0:b0 + m])
    ring_k = np.zeros((m, ring_size), dtype=np.int64)
    ring_f = np.zeros((m, ring_size))
    ring_n = np.zeros(m, dtype=np.int64)
    held = np.zeros((m, 1 + max(plant_int[b0:b0 + m, _DELAY]), 3))  # the delayed readings
    reading = np.zeros(3)
    dstate = np.zeros((m, 4))
    kx = np.zeros((m, 3))
    misses = np.zeros(m, dtype=np.int64)
    diverged = np.zeros(m, dtype=np.bool_)
    applied = np.zeros(m)
    heard = np.zeros(m)  # the command that answered the previous sample, as the observer heard
    code = np.full(m, _COMPLETED, dtype=np.int64)
    count = np.zeros(m, dtype=np.int64)
    running = np.ones(m, dtype=np.bool_)
    ok = np.ones(m, dtype=np.bool_)
    scratch = np.empty((5, m, N_STATES))
    for j in range(m):
        f0 = initial[b0 + j]
        dstate[j, 0], dstate[j, 1] = f0, f0
        kx[j, 0], kx[j, 2] = f0, f0
    for k in range(n):
        for j in range(m):
            if not running[j]:
                continue
            b = b0 + j
            fx, delay = plant_int[b, LANE_FX], plant_int[b, _DELAY]
            noise_b = noise[noise_index[b]]
            ref_b = reference[ref_index[b]]
            # The plant measures: sensors, noise, converter, delay.
            sensor_outputs(x[j], c[j], fx, reading)
            f = reading[0] + noise_b[k, 0]
            p1 = reading[1] + noise_b[k, 1]
            p2 = reading[2] + noise_b[k, 2]
            if adc[b, 0] != 0.0:
                f = adc_reading(f, adc[b, 1], -adc[b, 3], adc[b, 3])
                p1 = adc_reading(p1, adc[b, 2], 0.0, adc[b, 4])
                p2 = adc_reading(p2, adc[b, 2], 0.0, adc[b, 4])
            if delay > 0:
                slot = k % (delay + 1)
                held[j, slot, 0], held[j, slot, 1], held[j, slot, 2] = f, p1, p2
                oldest = max(0, k - delay) % (delay + 1)
                f, p1, p2 = held[j, oldest, 0], held[j, oldest, 1], held[j, oldest, 2]
            last[b, _LAST_F], last[b, _LAST_P1], last[b, _LAST_P2] = f, p1, p2
            # The supervisor checks it.
            if not within_limits(safety_f[b, :5], f, p1, p2):
                code[j], running[j] = _SAFETY_MEASUREMENT, False
                continue
            ring_n[j], moved = force_rate_push(ring_k[j, :window[b] + 1],
                                                ring_f[j, :window[b] + 1], ring_n[j], k, f,
                                                safety_f[b, 5])
            if moved >= 0:
                code[j], running[j] = _SAFETY_MEASUREMENT, False
                continue
            tx1, tx2, tx3 = true_forces(x[j], c[j])
            # The observer's step.
            valid = True
            outcome = 0
            nu = 0.0
            e1 = e2 = e3 = 0.0
            if not reading_usable(f, p1, p2):
                valid = False
                outcome = 1  # StateOutcome.REJECTED
            elif obs_kind[b] == _KALMAN:
                nu = kalman_step(kx[j], kal_ad[b], kal_bd[b], kal_gain[b], kal_model[b], f,
                                 heard[j] if k > 0 else 0.0)
                misses[j] = count_misses(misses[j], nu, kal_limit[b])
                if misses[j] >= kal_need[b]:
                    diverged[j] = True
                e1, e2, e3 = kx[j, 0], kx[j, 1], kx[j, 2]
                if diverged[j]:
                    valid = False
                    outcome = 2  # StateOutcome.DIVERGED
            else:
                e1 = f
                e2 = derivative_step(dstate[j], deriv[b], f)
                e3 = net_force(p1, p2, obs_areas[b, 0], obs_areas[b, 1])
            # The controller's step: the law, or the safe hold.
            safe_hold = not state_usable(valid, e1, e2, e3)
            v = 0.0
            if not safe_hold:
                v, _u, _sat = control_output(ctl_model[b], gains[b, 0], gains[b, 1],
                                             gains[b, 2], ctl_limit[b], e1, e2, e3,
                                             ref_b[k, 0], ref_b[k, 1], ref_b[k, 2], ref_b[k, 3])
            last[b, _LAST_V], last[b, _LAST_NU], last[b, _LAST_OUTCOME] = v, nu, outcome
            # The supervisor passes the command, or latches.
            if not command_ok(v, safety_f[b, 6]):
                code[j], running[j] = _SAFETY_COMMAND, False
                continue
            row = rows[b, k]
            row[0], row[1], row[2], row[3] = t_s[k], f, p1, p2
            row[4], row[5], row[6], row[7], row[8] = e1, e2, e3, ref_b[k, 0], v
            row[9], row[10], row[11], row[12], row[13] = tx1, tx2, tx3, applied[j], k
            count[j] = k + 1
            if safe_hold:
                code[j], running[j] = _SAFE_HOLD, False
                continue
            if k == n - 1:
                running[j] = False
                continue
            heard[j] = heard_command(v)
            applied[j] = saturate_command(v, plant_f[b, _VOLTAGE_LIMIT])
        if not running.any():
            break
        # The plants of the running episodes advance one period together.
        rk4_lanes(x, applied, c, lane_int, lane_f, ok, scratch)
        for j in range(m):
            if running[j] and not ok[j]:
                last[b0 + j, _LAST_XP] = x[j, 0]
                code[j], running[j] = _STROKE, False
            if not running[j]:
                # An ended episode's lane idles at its start, at 0 V: its arithmetic goes on
                # (the lanes' stages stay in step) but can never overflow.
                x[j, :] = x0[b0 + j]
                applied[j] = 0.0
    counts[b0:b0 + m] = count
    ends[b0:b0 + m] = code
