"""Realtime episodes end to end, in each deployment that composes the loop, on the simulator
and on the bridge: the bag's metrics are close to those of the same episode in lockstep."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph import run_graph_episode
from ehs_episodes.twin import run_twin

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


@pytest.mark.parametrize('rig, deployment', [('sim', 'loop'), ('sim', 'rig_loop'),
                                             ('sim', 'fused'), ('bridge', 'loop'),
                                             ('bridge', 'rig_loop'), ('bridge', 'fused')])
def test_a_realtime_episode_records_what_lockstep_predicts(ros, tmp_path: Path,
                                                           relaxed_watchdogs: str, rig: str,
                                                           deployment: str) -> None:
    lockstep = run_twin(SPEC).metrics()
    res = run_graph_episode(SPEC, tmp_path / 'bag', namespace=f'/rt_{rig}_{deployment}',
                            rig=rig, deployment=deployment, clock_mode='realtime',
                            params_file=relaxed_watchdogs, rt_priority=RT_PRIORITY)
    m = res.data.metrics()
    assert res.samples == SPEC.samples == len(res.data)  # every sample in the bag
    assert res.data.end.ok and float(res.rig['periods']) == SPEC.samples
    # Late commands (a period held twice, the observer a sample behind) cost ITAE: measured
    # here 1.0-2x lockstep on an idle machine, up to 3.7x with a core busy under SCHED_FIFO.
    # A loop that does not control (0 V held, or chattering at the valve limits) costs 50x
    # and never settles.
    assert lockstep.itae_n_s2 * 0.8 <= m.itae_n_s2 <= lockstep.itae_n_s2 * 6.0
    assert m.rise_time_s == pytest.approx(lockstep.rise_time_s, rel=0.25)
    assert abs(m.steady_state_error_n) < 60.0  # of a 1000 N step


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
    from ehs_episodes.graph import EpisodeRunner, GraphProcesses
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
    from ehs_episodes.graph import EpisodeRunner, GraphProcesses, free_udp_port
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
