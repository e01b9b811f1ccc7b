"""Realtime episodes end to end, in each deployment that composes the loop, on the simulator
and on the bridge: every sample in the bag is what the loop's steps make of the samples before
it, whatever the machine's timing did to the loop (which period got which command)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import run_graph_episode

# 500 Hz, watchdogs of 100 periods, and the loop's processes under SCHED_FIFO: as a rig runs
# it. Under normal scheduling, with another process keeping a core busy, the same loop misses
# half its deadlines and overshoots by 45 % (ITAE 10x lockstep): what this test would then
# measure is the machine, not the graph (bench/realtime_latency.py has the numbers).
SPEC = EpisodeSpec(gains=Gains(2681.0, 500.0, 100.0), duration_s=1.0, period_s=2e-3,
                   mode='kalman', reference='step:1000', noise=True)
RT_PRIORITY = 20


@pytest.fixture(scope='module')
def relaxed_watchdogs(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp('rt') / 'watchdogs.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'safety': {
        'command_timeout_periods': 100, 'measurement_timeout_periods': 100}}}}))
    return str(path)


def _held_commands(applied_v: np.ndarray, sent_v: np.ndarray) -> list[int]:
    """For each sample k >= 1, the sample whose command the valve held over the period that
    ended at k (-1: 0 V, no command yet or a stale one); raises if the valve got a voltage the
    controller never sent, or went back to an older command than one it already held."""
    held, j = [], 0
    for k in range(1, len(applied_v)):
        if applied_v[k] == 0.0 and 0.0 not in sent_v[j:k]:
            held.append(-1)
            continue
        while j < k and sent_v[j] != applied_v[k]:
            j += 1
        assert j < k, f'sample {k}: the valve got {applied_v[k]} V, sent by no sample before it'
        held.append(j)
    return held


@pytest.mark.parametrize('rig, deployment', [('sim', 'loop'), ('sim', 'rig_loop'),
                                             ('sim', 'fused'), ('bridge', 'loop'),
                                             ('bridge', 'rig_loop'), ('bridge', 'fused')])
def test_a_realtime_episode_records_what_its_steps_make_of_each_sample(
        ros, tmp_path: Path, relaxed_watchdogs: str, rig: str, deployment: str) -> None:
    """Nothing here depends on the machine's speed: a late command (the valve holding the one
    before for a period or several; a stall of 100 ms is 50 periods) changes the trajectory,
    not these relations. Every sample is in the bag; each command is the law's for the
    recorded state and reference; the valve held only the controller's commands, in order;
    and on the simulator the recorded truth is the plant's own response to what the valve
    held, to the last bit."""
    from ehs_common.model import ReducedModel
    from ehs_controller.backstepping import BacksteppingController, Reference
    from ehs_controller.reference import ReferenceSignal
    from ehs_episodes.node_parameters import GraphRecords
    from ehs_observer.sources import make_source
    from ehs_observer.state_step import ObserverStep
    from ehs_plant_sim.simulator import PlantSimulator
    res = run_graph_episode(SPEC, tmp_path / 'bag', namespace=f'/rt_{rig}_{deployment}',
                            rig=rig, deployment=deployment, clock_mode='realtime',
                            params_file=relaxed_watchdogs, rt_priority=RT_PRIORITY)
    d = res.data
    assert res.samples == SPEC.samples == len(d)  # every sample in the bag
    assert d.end.ok and float(res.rig['periods']) == SPEC.samples
    r = GraphRecords()
    law = BacksteppingController(ReducedModel.from_parameters(r.controller_plant), SPEC.gains,
                                 r.controller.voltage_limit_v)
    want = [law.compute(x1, x2, x3, Reference(ref)).voltage_v for x1, x2, x3, ref in
            zip(d.x1_n, d.x2_n_per_s, d.x3_n, d.reference_n, strict=True)]
    np.testing.assert_array_equal(d.voltage_v, want)
    held = _held_commands(d.applied_v, d.voltage_v)
    late = sum(1 for k, j in enumerate(held, 1) if j != k - 1)
    # The observer took what the valve held, as the rig reported it (never the latest command
    # heard, which a late command makes wrong), predicting over readings that never came.
    step = ObserverStep(make_source(SPEC.mode, r.observer_plant, SPEC.period_s,
                                    kalman=r.kalman), 'applied')
    step.reset(ReferenceSignal.parse(SPEC.reference).initial_force_n)
    states = [step.measurement(k, f, p1, p2, applied_v=v, rig_sample=int(n))[0].estimate[:3]
              for k, (f, p1, p2, v, n) in enumerate(zip(d.force_n, d.p1_pa, d.p2_pa,
                                                        d.applied_v, d.rig_sample,
                                                        strict=True))]
    np.testing.assert_array_equal(np.column_stack([d.x1_n, d.x2_n_per_s, d.x3_n]), states,
                                  err_msg=f'{late} periods held an older command')
    if rig == 'sim':
        plant = PlantSimulator(r.plant, SPEC.simulation(r.simulation), r.effects)
        plant.reset(0.0)
        truth = []
        for k in range(len(d)):
            if k:
                plant.advance(d.applied_v[k])
            truth.append(plant.true_states()[0])
        np.testing.assert_array_equal(d.true_force_n, truth,
                                      err_msg=f'{late} periods held an older command')
    # And the loop controls (a loop holding 0 V stays at rest; one chattering at the valve
    # limits would have tripped the force-rate watchdog).
    assert d.force_n.max() > 0.5 * d.reference_n.max(), late


@pytest.mark.parametrize('rig', ['sim'])
def test_the_fused_loop_takes_its_gains_from_the_controllers_parameters(
        ros, tmp_path: Path, relaxed_watchdogs: str, rig: str) -> None:
    """Fused: the rig's thread runs the observer's and the controller's steps, yet the gains
    are still the controller node's parameters: two episodes with different gains on one
    graph, each recorded command equal to the law's for the recorded state with that
    episode's gains, and the rig's diagnostics report each stage of the loop. (The simulator
    only: the bridge's fused loop is the same object, and its episodes are checked above.)"""
    from ehs_common.model import ReducedModel
    from ehs_common.parameters import PlantParameters
    from ehs_controller.backstepping import BacksteppingController, Reference
    from ehs_episodes.graph import EpisodeRunner
    from ehs_episodes.processes import GraphProcesses
    ns = f'/fused_{rig}'
    procs = GraphProcesses(namespace=ns, rig=rig, clock_mode='realtime', deployment='fused',
                           params_file=relaxed_watchdogs, rt_priority=RT_PRIORITY)
    procs.start(SPEC)
    runner = EpisodeRunner(procs, ns)
    model = ReducedModel.from_parameters(PlantParameters())
    try:
        runner.wait_ready(120.0)
        for i, gains in enumerate((Gains(2681.0, 500.0, 100.0), Gains(1500.0, 300.0, 60.0))):
            spec = EpisodeSpec(gains=gains, duration_s=0.5, period_s=SPEC.period_s,
                               mode='kalman', reference='step:1000')
            res = runner.run_episode(spec, tmp_path / f'e{i}')
            d = res.data
            assert d.end.ok and len(d) == spec.samples
            law = BacksteppingController(model, gains)
            want = [law.compute(x1, x2, x3, Reference(r)).voltage_v for x1, x2, x3, r in
                    zip(d.x1_n, d.x2_n_per_s, d.x3_n, d.reference_n, strict=True)]
            assert list(d.voltage_v) == want
            assert res.rig['deployment'] == 'fused'
            stages = ('wake-up', 'plant') if rig == 'sim' else ('link', 'bridge')
            for stage in (*stages, 'observer', 'controller', 'valve', 'publish'):
                assert float(res.rig[f'stage_{stage}_max_ms']) > 0.0, stage
            assert float(res.rig['deadline_periods']) == spec.samples
    finally:
        runner.close()
        procs.stop()
    assert not procs.log_dir.exists()  # a graph that ended well leaves no logs behind


def test_ten_bridge_episodes_complete_under_a_flood_at_the_bridge_port(
        ros, tmp_path: Path) -> None:
    """Hostile traffic at 3000 datagrams/s (60 KB ones among them) at the bridge's port: ten
    episodes in a row complete, no watchdog trips, and the kernel's count of datagrams no
    socket took shows the flood. The fused deployment (what a rig runs to keep its deadlines).

    The Kalman observer's divergence check is off here: on a loaded machine (CI, or two busy
    processes beside this test: 2 of 3 runs) the loop stalls once for ~100 ms (50 device
    periods; rig_sample jumps by 50), the force moves ~100 N meanwhile, and the observer,
    which trusts its model (q = 0.01 V), keeps that offset for the rest of the episode: 200
    innovations in a row past 5 sigma declare it diverged. That is the machine's load and the
    observer's tuning, not the flood (docs/live.md)."""
    from ehs_app.fault_drills import Flood, udp_no_ports
    from ehs_episodes.graph import EpisodeRunner
    from ehs_episodes.processes import GraphProcesses, free_udp_port
    spec = EpisodeSpec(gains=SPEC.gains, duration_s=0.5, period_s=2e-3, mode='kalman',
                       reference='sine:1000:300:2', noise=True)
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'safety': {'command_timeout_periods': 100, 'measurement_timeout_periods': 100},
        'divergence_samples': 10_000_000}}}))
    port = free_udp_port()
    procs = GraphProcesses(namespace='/flood', rig='bridge', deployment='fused',
                           bridge_port=port, params_file=str(params),
                           rt_priority=RT_PRIORITY)
    flood = None
    try:
        procs.start(spec)
        runner = EpisodeRunner(procs, '/flood')
        try:
            runner.wait_ready(120.0)
            dropped0 = udp_no_ports()
            flood = Flood(port)
            for i in range(10):
                res = runner.run_episode(spec, tmp_path / f'e{i}')
                assert res.data.end.ok and len(res.data) == spec.samples
                assert res.rig['watchdog_trips'] == '0' and res.rig['faults'] == '0'
            sent = flood.stop()
            assert sent > 1000 and udp_no_ports() - dropped0 >= sent * 0.9
        finally:
            runner.close()
    finally:
        if flood is not None:
            flood.stop()
        procs.stop()


def test_a_bridge_episode_runs_on_a_device_clock_that_drifts(ros, tmp_path: Path,
                                                             relaxed_watchdogs: str) -> None:
    """The simulated device's clock 1000 ppm slow (a crystal far worse than a rig's): the
    bridge follows the drift and the 3 s episode runs to its end. With the all-time minimum
    delay as the clock offset, every packet from 2 s on was late (2 ms of drift: the bridge's
    max age of one period) and the measurement watchdog ended the episode. How many came late
    is the machine's jitter (1836 with a core busy, counted from the bridge's start), so it
    is not judged here; test_safety's hour on an injected clock holds the drift to none."""
    spec = EpisodeSpec(gains=SPEC.gains, duration_s=3.0, period_s=2e-3, mode='measured',
                       derivative_cutoff_hz=50.0, reference='step:1000')
    res = run_graph_episode(spec, tmp_path / 'bag', namespace='/drift', rig='bridge',
                            deployment='fused', clock_mode='realtime',
                            params_file=relaxed_watchdogs, rt_priority=RT_PRIORITY,
                            device_clock_ppm=-1000.0)
    assert res.data.end.ok and len(res.data) == spec.samples, res.data.notes
