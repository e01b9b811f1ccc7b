"""The in-process twin: the same core objects as the ROS graph, sample by sample, no DDS.

The sequence per sample k is exactly the graph's lockstep: the plant measures, the observer
turns the measurement into states, the controller evaluates the reference at t_k and the
law, and the plant holds the resulting voltage for one period.
"""
from __future__ import annotations

from ehs_controller.backstepping import BacksteppingController
from ehs_controller.reference import ReferenceSignal
from ehs_observer.measured import MeasuredStates
from ehs_plant_sim.model import ReducedModel
from ehs_plant_sim.parameters import PlantParameters, SimulationSettings
from ehs_plant_sim.simulator import PlantFault, PlantSimulator

from .episode import EpisodeData, EpisodeSpec


def run_twin(spec: EpisodeSpec, params: PlantParameters | None = None,
             base: SimulationSettings | None = None) -> EpisodeData:
    """Run one episode in-process and return its samples (a plant fault ends it early)."""
    params = params or PlantParameters()
    settings = spec.simulation(base)
    plant = PlantSimulator(params, settings)
    observer = MeasuredStates(params, spec.period_s, spec.derivative_cutoff_hz)
    controller = BacksteppingController(ReducedModel.from_parameters(params), spec.gains,
                                        settings.voltage_limit_v)
    reference = ReferenceSignal.parse(spec.reference)
    n = spec.samples
    data = EpisodeData.empty(n)
    f0 = reference.initial_force_n
    plant.reset(f0)
    observer.reset(f0)
    period = spec.period_s
    cols = (data.t_s, data.force_n, data.p1_pa, data.p2_pa, data.x1_n, data.x2_n_per_s,
            data.x3_n, data.reference_n, data.voltage_v, data.true_force_n)
    ks = params.spring_stiffness_n_per_m
    for k in range(n):
        t = k * period
        meas = plant.measure()
        true_force = ks * plant.x[0]
        st = observer.update(meas.force_n, meas.p1_pa, meas.p2_pa)
        ref = reference.at(t)
        out = controller.compute(st.x1_force_n, st.x2_force_rate_n_per_s, st.x3_net_force_n, ref)
        for col, v in zip(cols, (t, meas.force_n, meas.p1_pa, meas.p2_pa, st.x1_force_n,
                                 st.x2_force_rate_n_per_s, st.x3_net_force_n, ref.force_n,
                                 out.voltage_v, true_force)):
            col[k] = v
        if k == n - 1:
            break
        try:
            plant.advance(out.voltage_v)
        except PlantFault as exc:
            data.notes.append(str(exc))
            data.__init__(*(c[:k + 1] for c in cols), notes=data.notes)  # type: ignore[misc]
            break
    return data
