"""Compile every numba function of the per-sample steps, the twins and identification's
kernels into numba's on-disk cache: ``./ehs setup`` runs this after the build, so that no node
process, episode or test pays the ~40 s of compilation (many processes at once, the first
time) and a realtime loop never starts on a cold cache. No rclpy.

Run: ``python -m ehs_app.compile_cache``.
"""
from __future__ import annotations

import time


def main() -> None:
    """Run one short episode of each kind (every mode, both plants, batched and not, and one
    in the realtime loop's core), and predict each with identification's segment simulator
    (it needs >= 100 samples), and load the bridge's loop and the compiled device's."""
    t0 = time.monotonic()
    from ehs_episodes.episode import EpisodeSpec
    from ehs_episodes.graph_options import GraphOptions
    from ehs_episodes.node_parameters import GraphRecords
    from ehs_episodes.twin import run_twin
    from ehs_episodes.twin_batch import BatchEpisode, run_twin_batch
    from ehs_observer.sources import MODES
    episodes = [BatchEpisode(EpisodeSpec(duration_s=0.15, mode=mode),
                             GraphRecords.for_graph(GraphOptions(plant=plant)))
                for mode in MODES for plant in ('paper', 'rig')]
    from ehs_identification import recordings
    from ehs_identification.fit import predict
    from ehs_plant_sim.plant_file import PlantRecords
    for e in episodes:
        data = run_twin(e.spec, e.records)
        # identification's segment simulator, on the episode it just ran
        r = e.records
        predict(recordings.from_episode(data, e.spec.period_s),
                PlantRecords(r.plant, r.simulation, r.effects))
    run_twin_batch(episodes)
    # the plant's right-hand side alone: the solve_ivp references' (the tests' check of it)
    import numpy as np

    from ehs_plant_sim import dynamics
    for e in episodes[:2]:
        r = e.records
        dynamics.plant_rhs(dynamics.rest_state(r.plant, r.simulation, 0.0), 0.0,
                           dynamics.pack_coefficients(r.plant, r.simulation, r.effects),
                           bool(r.simulation.valve_lag), bool(r.simulation.orifice_valve),
                           np.empty(dynamics.N_STATES), dynamics.effect_flags(r.effects))
    # the realtime loop's core, on an injected clock (no waiting)
    from ehs_episodes.rt_loop import RealtimeLoop
    spec = episodes[0].spec
    loop = RealtimeLoop(episodes[0], wake_ns=np.arange(spec.samples, dtype=np.int64) * 10**6)
    loop.start()
    loop.go()
    loop.join()
    # ... and the bridge's (on no socket): else the first compiled bridge episode of a fresh
    # set-up compiled it, some 20 s, 60 s with both cores busy (a test's window ran out on it)
    from ehs_episodes.rt_bridge import warm_up_bridge_loop
    warm_up_bridge_loop(episodes[0])
    # ... and the simulated device's paced by compiled code (sim_device --impl compiled)
    from ehs_plant_sim.paced_device import warm_up
    warm_up()
    print(f'numba cache ready ({time.monotonic() - t0:.1f} s)')


if __name__ == '__main__':
    main()
