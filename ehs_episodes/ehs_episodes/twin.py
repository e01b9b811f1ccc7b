"""The in-process twin: the nodes' own per-sample steps, sample by sample, no DDS.

The sequence per sample k is exactly the graph's lockstep: the plant measures (the rig's
supervisor checks it), the observer's step turns the measurement into a state
(:class:`~ehs_observer.state_step.ObserverStep`), the controller's step evaluates the
reference at the sample's stamp and the law or the safe hold
(:class:`~ehs_controller.command_step.ControllerStep`), the observer hears that command, and
the plant holds it for one period. The nodes call the same two steps.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ehs_common.model import ReducedModel
from ehs_common.outcomes import EpisodeEnd
from ehs_common.topics import sample_time_ns
from ehs_controller.backstepping import BacksteppingController
from ehs_controller.command_step import ControllerStep
from ehs_controller.reference import ReferenceSignal
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.node_parameters import GraphRecords
from ehs_observer.sources import make_source
from ehs_observer.state_step import ObserverStep, StateOutcome
from ehs_plant_sim.simulator import PlantFault, PlantSimulator
from ehs_rig.safety import Supervisor


def run_twin(spec: EpisodeSpec, records: GraphRecords | None = None) -> EpisodeData:
    """Run one episode in-process and return its samples.

    ``records`` are what each node would hold (its own copy of the plant parameters, the
    observer's and the controller's settings, the safety limits: the graph's parameter
    files, :meth:`GraphRecords.from_file`); the episode's options go on top, as in the graph.
    A plant fault, a safety fault (the plant's supervisor, on simulated time) or the
    controller's safe hold ends it early with its :class:`EpisodeEnd` and a note, as the
    graph's rig does.
    """
    r = records or GraphRecords()
    settings = spec.simulation(r.simulation)
    plant = PlantSimulator(r.plant, settings, r.effects)
    supervisor = Supervisor(r.safety, settings.period_s)
    observer = ObserverStep(make_source(spec.mode, r.observer_plant, spec.period_s,
                                        spec.derivative_cutoff_hz, r.kalman, r.eso))
    controller = ControllerStep(
        BacksteppingController(ReducedModel.from_parameters(r.controller_plant), spec.gains,
                               r.controller.voltage_limit_v),
        ReferenceSignal.parse(spec.reference), spec.compensate_disturbance)
    notes: list[str] = []
    end = EpisodeEnd.COMPLETED
    n = spec.samples
    f0 = controller.reference.initial_force_n
    plant.reset(f0)
    observer.reset(f0)
    controller.reset()
    period = spec.period_s
    rows = []
    for k in range(n):
        t_ns = sample_time_ns(k, period)  # the plant's stamp of sample k
        t = t_ns * 1e-9
        meas = plant.measure()
        if not supervisor.measurement(k, meas.force_n, meas.p1_pa, meas.p2_pa, t):
            end = safety_end(supervisor, notes)
            break
        true_x1, true_x2, true_x3 = plant.true_states()
        (state,) = observer.measurement(k, meas.force_n, meas.p1_pa, meas.p2_pa)
        st = state.estimate
        step = controller.step(k, t_ns, st.x1_force_n, st.x2_force_rate_n_per_s,
                               st.x3_net_force_n, state.valid, st.disturbance_n_per_s)
        out = step.output
        voltage = supervisor.command(out.voltage_v, t)
        if not supervisor.ok:
            end = safety_end(supervisor, notes)
            break
        rows.append((t, meas.force_n, meas.p1_pa, meas.p2_pa, st.x1_force_n,
                     st.x2_force_rate_n_per_s, st.x3_net_force_n, step.reference.force_n,
                     out.voltage_v, true_x1, true_x2, true_x3, plant.applied_v, k))
        if step.safe_hold:  # the rig ends the episode on the controller's safe hold
            notes.append(safe_hold_note(k, state.outcome, st.innovation_n, state.problem))
            end = EpisodeEnd.SAFE_HOLD
            break
        if k == n - 1:
            break
        observer.command(k, out.voltage_v)  # the observer hears the command (the graph's topic)
        try:
            plant.advance(voltage)
        except PlantFault as exc:
            notes.append(str(exc))
            end = EpisodeEnd.STROKE
            break
    columns = np.array(rows).reshape(-1, len(EpisodeData.COLUMNS)).T
    arrays: dict[str, Any] = dict(zip(EpisodeData.COLUMNS, columns, strict=True))
    return EpisodeData(**arrays, notes=notes, end=end)


def safe_hold_note(sample: int, outcome: StateOutcome, innovation_n: float,
                   problem: str) -> str:
    """Why the controller held 0 V at ``sample``: the observer's outcome, in words."""
    why = {StateOutcome.DIVERGED: f'the Kalman observer diverged (innovation '
                                  f'{innovation_n:.1f} N)',
           StateOutcome.REJECTED: f'the reading was rejected ({problem})'}.get(
               outcome, 'the state was not usable')
    return f'safe hold: the controller held 0 V at sample {sample}: {why}'


def safety_end(supervisor: Supervisor, notes: list[str]) -> EpisodeEnd:
    """The supervisor latched a fault: its note and its end code."""
    fault = supervisor.fault
    assert fault is not None
    notes.append(f'safety: {fault.reason}')
    return fault.kind.end
