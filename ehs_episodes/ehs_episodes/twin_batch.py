"""The batched twin: many episodes (gain sets x scenarios) in one compiled kernel.

Each episode runs exactly the per-sample sequence of :func:`ehs_episodes.twin.run_twin` (the
graph's lockstep), through the very functions the nodes call per sample: the plant's RK4
(:func:`~ehs_plant_sim.dynamics.rk4_advance`), its readings and converter
(:func:`~ehs_plant_sim.dynamics.sensor_outputs`, :func:`~ehs_plant_sim.simulator.adc_reading`),
the supervisor's checks (:mod:`ehs_rig.safety`), the observer's estimators
(:func:`~ehs_observer.differentiator.derivative_step`, :func:`~ehs_observer.kalman.kalman_step`)
and the law (:func:`~ehs_controller.backstepping.control_output`). What depends on time alone is
computed once in Python by the same objects the nodes use: the reference
(:class:`~ehs_controller.reference.ReferenceSignal`) and the sensor noise
(:class:`~ehs_plant_sim.simulator.SensorNoise`), so a batch equals the per-sample twin, and
the graph, to the last bit.

The kernel loops over episodes with numba's ``prange`` (one thread per core; episodes are
independent, so the thread count never changes a result). An episode that ends early gets
its note from the supervisor's, the observer's or the plant's own words, re-derived from its
samples. No rclpy.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any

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
from ehs_plant_sim.dynamics import N_COEFFS, N_STATES, rk4_advance, sensor_outputs, true_forces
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
        self.plant_int = np.zeros((count, 5), dtype=np.int64)  # lag, orifice, steps, fx, delay
        self.plant_f = z((count, 3))                           # dt, stroke, voltage limit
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
    for b, e in enumerate(episodes):
        setup = _pack(packed, b, e)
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
    _kernel(*args)
    return [_finish(setup, rows[b, :counts[b]], int(ends[b]), last[b])
            for b, setup in enumerate(setups)]


@dataclass(frozen=True)
class _Setup:
    """What :func:`_finish` needs to word an episode's end as the per-sample twin does."""

    episode: BatchEpisode
    reference: ReferenceSignal
    noise_key: tuple[Any, ...]
    stroke_m: float


def _pack(p: _Packed, b: int, e: BatchEpisode) -> _Setup:
    """Fill row ``b``: the gains, the seed, and the rest from :func:`_template`."""
    spec = e.spec
    row, setup = _template(e.records, dataclasses.replace(spec, gains=Gains(), seed=0))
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
        plant_int=(settings.valve_lag, settings.orifice_valve, steps, plant.effect_flags,
                   fx.sensor_delay_samples),
        plant_f=(settings.period_s / steps, r.plant.stroke_m, settings.voltage_limit_v),
        adc=(float(fx.adc), fx.adc_force_lsb_n, fx.adc_pressure_lsb_pa, fx.force_range_n,
             fx.pressure_range_pa),
        safety_f=(*supervisor.bounds, supervisor.rate_per_sample_n, r.safety.command_limit_v),
        window=supervisor.window_samples)
    noise_key = (settings.seed, settings.force_noise_std_n, settings.pressure_noise_std_pa,
                 settings.noise, plant.noise_pole)
    return row, _Setup(BatchEpisode(spec, r), reference, noise_key, r.plant.stroke_m)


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
def _kernel(gains: np.ndarray, ctl_model: np.ndarray, ctl_limit: np.ndarray,
            obs_kind: np.ndarray, obs_areas: np.ndarray, deriv: np.ndarray, kal_ad: np.ndarray,
            kal_bd: np.ndarray, kal_gain: np.ndarray, kal_model: np.ndarray,
            kal_limit: np.ndarray, kal_need: np.ndarray, coeffs: np.ndarray, x0: np.ndarray,
            plant_int: np.ndarray, plant_f: np.ndarray, adc: np.ndarray, safety_f: np.ndarray,
            window: np.ndarray, initial: np.ndarray, noise_index: np.ndarray,
            ref_index: np.ndarray, noise: np.ndarray, reference: np.ndarray, t_s: np.ndarray,
            rows: np.ndarray, counts: np.ndarray, ends: np.ndarray, last: np.ndarray) -> None:
    """Every episode b, sample by sample, in the order of ``run_twin``."""
    n = len(t_s)
    for b in prange(len(gains)):  # one episode per iteration, independent of the others
        x = x0[b].copy()
        c = coeffs[b]
        lag, orifice = plant_int[b, 0] != 0, plant_int[b, 1] != 0
        steps, fx, delay = plant_int[b, 2], plant_int[b, 3], plant_int[b, 4]
        dt, stroke, vlimit = plant_f[b, 0], plant_f[b, 1], plant_f[b, 2]
        bounds = safety_f[b, :5]
        ring_k = np.zeros(window[b] + 1, dtype=np.int64)
        ring_f = np.zeros(window[b] + 1)
        ring_n = 0
        held = np.zeros((delay + 1, 3))  # the sensor chain's delayed readings
        reading = np.zeros(3)
        f0 = initial[b]
        dstate = np.array([f0, f0, 0.0, 0.0])
        kx = np.array([f0, 0.0, f0])
        misses = 0
        diverged = False
        kalman = obs_kind[b] == _KALMAN
        k1, k2, k3 = gains[b, 0], gains[b, 1], gains[b, 2]
        applied = 0.0
        heard = 0.0  # the command that answered the previous sample, as the observer heard it
        noise_b = noise[noise_index[b]]
        ref_b = reference[ref_index[b]]
        code = _COMPLETED
        count = 0
        for k in range(n):
            # The plant measures: sensors, noise, converter, delay.
            sensor_outputs(x, c, fx, reading)
            f = reading[0] + noise_b[k, 0]
            p1 = reading[1] + noise_b[k, 1]
            p2 = reading[2] + noise_b[k, 2]
            if adc[b, 0] != 0.0:
                f = adc_reading(f, adc[b, 1], -adc[b, 3], adc[b, 3])
                p1 = adc_reading(p1, adc[b, 2], 0.0, adc[b, 4])
                p2 = adc_reading(p2, adc[b, 2], 0.0, adc[b, 4])
            if delay > 0:
                slot = k % (delay + 1)
                held[slot, 0], held[slot, 1], held[slot, 2] = f, p1, p2
                oldest = max(0, k - delay) % (delay + 1)
                f, p1, p2 = held[oldest, 0], held[oldest, 1], held[oldest, 2]
            last[b, _LAST_F], last[b, _LAST_P1], last[b, _LAST_P2] = f, p1, p2
            # The supervisor checks it.
            if not within_limits(bounds, f, p1, p2):
                code = _SAFETY_MEASUREMENT
                break
            ring_n, j = force_rate_push(ring_k, ring_f, ring_n, k, f, safety_f[b, 5])
            if j >= 0:
                code = _SAFETY_MEASUREMENT
                break
            tx1, tx2, tx3 = true_forces(x, c)
            # The observer's step.
            valid = True
            outcome = 0
            nu = 0.0
            e1 = e2 = e3 = 0.0
            if not reading_usable(f, p1, p2):
                valid = False
                outcome = 1  # StateOutcome.REJECTED
            elif kalman:
                nu = kalman_step(kx, kal_ad[b], kal_bd[b], kal_gain[b], kal_model[b], f,
                                 heard if k > 0 else 0.0)
                misses = count_misses(misses, nu, kal_limit[b])
                if misses >= kal_need[b]:
                    diverged = True
                e1, e2, e3 = kx[0], kx[1], kx[2]
                if diverged:
                    valid = False
                    outcome = 2  # StateOutcome.DIVERGED
            else:
                e1 = f
                e2 = derivative_step(dstate, deriv[b], f)
                e3 = net_force(p1, p2, obs_areas[b, 0], obs_areas[b, 1])
            # The controller's step: the law, or the safe hold.
            safe_hold = not state_usable(valid, e1, e2, e3)
            v = 0.0
            if not safe_hold:
                v, _u, _sat = control_output(ctl_model[b], k1, k2, k3, ctl_limit[b], e1, e2, e3,
                                             ref_b[k, 0], ref_b[k, 1], ref_b[k, 2], ref_b[k, 3])
            last[b, _LAST_V], last[b, _LAST_NU], last[b, _LAST_OUTCOME] = v, nu, outcome
            # The supervisor passes the command, or latches.
            if not command_ok(v, safety_f[b, 6]):
                code = _SAFETY_COMMAND
                break
            row = rows[b, k]
            row[0], row[1], row[2], row[3] = t_s[k], f, p1, p2
            row[4], row[5], row[6], row[7], row[8] = e1, e2, e3, ref_b[k, 0], v
            row[9], row[10], row[11], row[12], row[13] = tx1, tx2, tx3, applied, k
            count = k + 1
            if safe_hold:
                code = _SAFE_HOLD
                break
            if k == n - 1:
                break
            heard = heard_command(v)
            applied = saturate_command(v, vlimit)
            if not rk4_advance(x, applied, c, lag, orifice, dt, steps, stroke, fx):
                last[b, _LAST_XP] = x[0]
                code = _STROKE
                break
        counts[b] = count
        ends[b] = code
