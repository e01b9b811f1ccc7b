"""The in-process twin: the same core objects as the ROS graph, sample by sample, no DDS.

The sequence per sample k is exactly the graph's lockstep: the plant measures, the observer
turns the measurement into states, the controller evaluates the reference at t_k and the
law, and the plant holds the resulting voltage for one period.
"""
from __future__ import annotations

import numpy as np

from ehs_common.model import ReducedModel
from ehs_common.outcomes import EpisodeEnd, end_of_fault
from ehs_common.topics import sample_time_ns
from ehs_controller.backstepping import BacksteppingController, ControlOutput
from ehs_controller.reference import ReferenceSignal
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.node_parameters import GraphRecords
from ehs_observer.sources import make_source
from ehs_plant_sim.simulator import PlantFault, PlantSimulator
from ehs_rig.safety import Supervisor

SAFE_HOLD = ControlOutput(0.0, 0.0, False)


def run_twin(spec: EpisodeSpec, records: GraphRecords | None = None) -> EpisodeData:
    """Run one episode in-process and return its samples.

    ``records`` are what each node would hold (its own copy of the plant parameters, the
    observer's and the controller's settings, the safety limits: the graph's parameter
    files, :meth:`GraphRecords.from_file`); the episode's options go on top, as in the graph.
    A plant fault or a safety fault (the plant's supervisor, on simulated time) ends it early
    with a note, where the graph's plant would end the episode as FAILED.
    """
    r = records or GraphRecords()
    settings = spec.simulation(r.simulation)
    plant = PlantSimulator(r.plant, settings)
    supervisor = Supervisor(r.safety, settings.period_s)
    observer = make_source(spec.mode, r.observer_plant, spec.period_s,
                           spec.derivative_cutoff_hz, r.kalman)
    controller = BacksteppingController(ReducedModel.from_parameters(r.controller_plant),
                                        spec.gains, r.controller.voltage_limit_v)
    reference = ReferenceSignal.parse(spec.reference)
    notes: list[str] = []
    end = EpisodeEnd.COMPLETED
    n = spec.samples
    f0 = reference.initial_force_n
    plant.reset(f0)
    observer.reset(f0)
    period = spec.period_s
    rows = []
    voltage = 0.0  # the command held before the episode
    for k in range(n):
        t = sample_time_ns(k, period) * 1e-9  # as the controller node computes it from stamps
        meas = plant.measure()
        if not supervisor.measurement(k, meas.force_n, meas.p1_pa, meas.p2_pa, t):
            notes.append(f'safety: {supervisor.fault.reason}')
            end = end_of_fault(supervisor.fault.kind)
            break
        true_x1, true_x2, true_x3 = plant.true_states()
        st = observer.update(meas.force_n, meas.p1_pa, meas.p2_pa, voltage)
        ref = reference.at(t)
        if getattr(observer, 'diverged', False):
            out = SAFE_HOLD  # as the controller does when the observer flags its state invalid
        else:
            out = controller.compute(st.x1_force_n, st.x2_force_rate_n_per_s,
                                     st.x3_net_force_n, ref)
        voltage = supervisor.command(out.voltage_v, t)
        if not supervisor.ok:
            notes.append(f'safety: {supervisor.fault.reason}')
            end = end_of_fault(supervisor.fault.kind)
            break
        rows.append((t, meas.force_n, meas.p1_pa, meas.p2_pa, st.x1_force_n,
                     st.x2_force_rate_n_per_s, st.x3_net_force_n, ref.force_n, out.voltage_v,
                     true_x1, true_x2, true_x3))
        if out is SAFE_HOLD:  # the rig ends the episode on the controller's safe hold
            notes.append(f'safe hold: the controller held 0 V at sample {k}: the Kalman '
                         f'observer diverged (innovation {st.innovation_n:.1f} N)')
            end = EpisodeEnd.SAFE_HOLD
            break
        if k == n - 1:
            break
        try:
            plant.advance(voltage)
        except PlantFault as exc:
            notes.append(str(exc))
            end = EpisodeEnd.STROKE
            break
    return EpisodeData(*np.array(rows).reshape(-1, 12).T, notes=notes, end=end)
