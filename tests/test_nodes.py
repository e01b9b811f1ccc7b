"""Nodes in this process with a private context: parameters and hostile input."""
from __future__ import annotations

import time

import numpy as np
import pytest
import rclpy
from ehs_interfaces.msg import Measurement, State, ValveCommand
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rig_probe import rig_probe
from rig_probe import spin_until as _spin_until

from ehs_common import topics
from ehs_common.parameters import ParameterError
from ehs_common.ros_shell import LOOP_QOS
from ehs_controller.controller_node import ControllerNode
from ehs_observer.observer_node import ObserverNode
from ehs_plant_sim.plant_node import PlantNode


def test_plant_refuses_bad_parameters_at_start(context) -> None:
    with pytest.raises(ParameterError, match='piston_mass_kg out of range'):
        PlantNode(context=context, namespace='/bad',
                  parameter_overrides=[Parameter('piston_mass_kg', value=-5.0)])
    with pytest.raises(ParameterError, match='volume_rod_m3 must be > 0'):
        PlantNode(context=context, namespace='/bad',
                  parameter_overrides=[Parameter('volume_rod_m3', value=0.0)])
    with pytest.raises(ParameterError, match='period_s must be > 0'):
        PlantNode(context=context, namespace='/bad',
                  parameter_overrides=[Parameter('period_s', value=0.0)])


def test_runtime_parameter_changes_are_validated(context) -> None:
    node = ControllerNode(context=context, namespace='/params')
    try:
        res = node.set_parameters_atomically([Parameter('k1', value=3000.0),
                                              Parameter('k2', value=0.0)])
        assert not res.successful and 'k2 must be > 0' in res.reason
        assert node.step.law.gains.k1 == 2000.0  # nothing of the refused set applied
        assert node.set_parameters_atomically([Parameter('k1', value=3000.0),
                                               Parameter('k2', value=10.0)]).successful
        assert (node.step.law.gains.k1, node.step.law.gains.k2) == (3000.0, 10.0)
        bad = node.set_parameters([Parameter('reference', value='pulse:3')])[0]
        assert not bad.successful and 'reference kind' in bad.reason
        ro = node.set_parameters([Parameter('piston_mass_kg', value=6.0)])[0]
        assert not ro.successful  # physical parameters are read-only at runtime
        # Integers, as `ros2 param set /controller k1 3000` sends them, are taken as doubles;
        # a bad integer is refused for its value (range, sign), not for its type.
        assert node.set_parameters([Parameter('k1', value=2500)])[0].successful
        assert node.step.law.gains.k1 == 2500.0 and type(node.step.law.gains.k1) is float
        assert node.get_parameter('k1').type_ == Parameter.Type.DOUBLE
        neg = node.set_parameters([Parameter('k1', value=-5)])[0]
        assert not neg.successful and 'DOUBLE' not in neg.reason, neg.reason
        assert 'k1' in neg.reason and ('range' in neg.reason or '> 0' in neg.reason)
        assert not node.set_parameters([Parameter('k1', value='3000')])[0].successful
    finally:
        node.destroy_node()


def test_integer_overrides_of_double_parameters_are_taken_at_start(context) -> None:
    """`-p k1:=3000` and `piston_mass_kg: 5` in a YAML file reach the node as integers."""
    node = ControllerNode(context=context, namespace='/ints', parameter_overrides=[
        Parameter('k1', value=3000), Parameter('piston_mass_kg', value=5)])
    try:
        assert node.step.law.gains.k1 == 3000.0
        assert node.get_parameter('piston_mass_kg').value == 5.0
        assert node.get_parameter('piston_mass_kg').type_ == Parameter.Type.DOUBLE
    finally:
        node.destroy_node()
    with pytest.raises(ParameterError, match='k1') as info:
        ControllerNode(context=context, namespace='/ints2',
                       parameter_overrides=[Parameter('k1', value=-5)])
    assert 'DOUBLE' not in str(info.value)


def _observer_and_controller(context, ns: str, observer_overrides: list | None = None):
    """Observer and controller nodes with a probe node that feeds and watches them."""
    obs = ObserverNode(context=context, namespace=ns,
                       parameter_overrides=observer_overrides or [])
    ctl = ControllerNode(context=context, namespace=ns)
    probe = rclpy.create_node('probe', namespace=ns, context=context)
    ex = SingleThreadedExecutor(context=context)
    for n in (obs, ctl, probe):
        ex.add_node(n)
    states: list[State] = []
    cmds: list[ValveCommand] = []
    pub = probe.create_publisher(Measurement, topics.MEASUREMENT, LOOP_QOS)
    probe.create_subscription(State, topics.STATE, states.append, LOOP_QOS)
    probe.create_subscription(ValveCommand, topics.VALVE_COMMAND, cmds.append, LOOP_QOS)
    return obs, ctl, probe, ex, pub, states, cmds


def test_a_second_publisher_of_valve_commands_is_refused_and_fails_the_episode(context) -> None:
    """Two publishers on the valve command: the reset names both; mid-episode a second,
    different command for a sample fails the episode, while a copy is only counted."""
    from ehs_interfaces.msg import EpisodeStatus
    from ehs_interfaces.srv import Reset, StartEpisode

    plant = PlantNode(context=context, namespace='/dup',
                      parameter_overrides=[Parameter('noise', value=False)])
    probe, ex, got, status, pub = rig_probe(context, plant, '/dup')
    intruder = rclpy.create_node('intruder', namespace='/dup', context=context)
    try:
        extra = intruder.create_publisher(ValveCommand, topics.VALVE_COMMAND, LOOP_QOS)
        _spin_until(ex, lambda: plant._sub_cmd.get_publisher_count() == 2)
        res = plant._on_reset(Reset.Request(initial_force_n=0.0), Reset.Response())
        assert not res.success and not res.not_ready
        assert '2 publishers (/dup/intruder, /dup/probe)' in res.message
        intruder.destroy_publisher(extra)
        _spin_until(ex, lambda: plant._sub_cmd.get_publisher_count() == 1)
        assert plant._on_reset(Reset.Request(initial_force_n=0.0), Reset.Response()).success
        assert plant._on_start(StartEpisode.Request(duration_s=0.01),
                               StartEpisode.Response()).success
        _spin_until(ex, lambda: len(got) == 1)
        pub.publish(ValveCommand(sample=0, voltage_v=1.0))
        _spin_until(ex, lambda: len(got) == 2)
        pub.publish(ValveCommand(sample=0, voltage_v=1.0))   # a copy (a retransmission's)
        pub.publish(ValveCommand(sample=1, voltage_v=1.5))
        _spin_until(ex, lambda: len(got) == 3)
        assert plant.counts['commands_repeated'] == 1 and plant._running
        pub.publish(ValveCommand(sample=1, voltage_v=-2.0))  # someone else's answer
        _spin_until(ex, lambda: any(s.status == EpisodeStatus.FAILED for s in status))
        assert 'conflicting valve commands: -2 V for sample 1 after 1.5 V' in status[-1].reason
        assert plant._held_v == 0.0 and plant.counts['commands_unexpected'] == 1
    finally:
        plant.destroy_node()
        probe.destroy_node()
        intruder.destroy_node()


@pytest.mark.parametrize('bad', [float('nan'), float('inf'), 1e12])
def test_bad_measurements_are_not_passed_on(context, bad: float) -> None:
    obs, ctl, probe, ex, pub, states, cmds = _observer_and_controller(context, '/hostile')
    try:
        _spin_until(ex, lambda: pub.get_subscription_count() >= 1)
        _spin_until(ex, lambda: ctl._pub_cmd.get_subscription_count() >= 1
                    and obs._pub.get_subscription_count() >= 2)
        pub.publish(Measurement(sample=0, force_n=0.0, p1_pa=1e6, p2_pa=1e6))
        _spin_until(ex, lambda: len(cmds) >= 1)
        pub.publish(Measurement(sample=1, force_n=bad, p1_pa=1e6, p2_pa=1e6))
        _spin_until(ex, lambda: len(cmds) >= 2)
        assert states[1].valid is False
        assert states[1].x1_force_n == 0.0
        assert cmds[1].voltage_v == 0.0 and cmds[1].safe_hold
        assert obs.step.counts['rejected'] == 1 and ctl.step.counts['safe_holds'] == 1
        pub.publish(Measurement(sample=2, force_n=10.0, p1_pa=1e6, p2_pa=1e6))
        _spin_until(ex, lambda: len(cmds) >= 3)
        assert states[2].valid and not cmds[2].safe_hold  # still running
    finally:
        for n in (obs, ctl, probe):
            n.destroy_node()


def test_a_bad_command_latches_a_fault_until_cleared(context) -> None:
    from ehs_interfaces.msg import EpisodeStatus
    from ehs_interfaces.srv import Reset, StartEpisode
    from std_srvs.srv import Trigger

    plant = PlantNode(context=context, namespace='/badcmd',
                      parameter_overrides=[Parameter('noise', value=False)])
    probe, ex, got, status, pub = rig_probe(context, plant, '/badcmd')
    try:
        assert plant._on_start(StartEpisode.Request(duration_s=0.003),
                               StartEpisode.Response()).success
        _spin_until(ex, lambda: len(got) >= 1)
        pub.publish(ValveCommand(sample=0, voltage_v=float('nan')))
        _spin_until(ex, lambda: any(s.status == EpisodeStatus.FAILED for s in status))
        assert 'safety' in status[-1].reason and 'nan' in status[-1].reason
        assert plant.counts['commands_rejected'] == 1 and plant.sim.sample == 0
        assert plant.supervisor.fault.kind == 'command'
        # Latched: neither a reset nor a start is accepted until the fault is cleared.
        res = plant._on_reset(Reset.Request(initial_force_n=0.0), Reset.Response())
        assert not res.success and not res.not_ready and 'clear_fault' in res.message
        assert not plant._on_start(StartEpisode.Request(duration_s=0.003),
                                   StartEpisode.Response()).success
        cleared = plant._on_clear_fault(Trigger.Request(), Trigger.Response())
        assert cleared.success and 'nan' in cleared.message
        assert plant._on_reset(Reset.Request(initial_force_n=0.0), Reset.Response()).success
    finally:
        plant.destroy_node()
        probe.destroy_node()


def test_kalman_divergence_is_reported_and_the_valve_held_at_zero(context) -> None:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    obs, ctl, probe, ex, pub, states, cmds = _observer_and_controller(context, '/diverge', [
        Parameter('mode', value='kalman'), Parameter('divergence_samples', value=20)])
    diags: list[DiagnosticArray] = []
    probe.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, diags.append, 10)
    try:
        _spin_until(ex, lambda: pub.get_subscription_count() >= 1
                    and ctl._pub_cmd.get_subscription_count() >= 2
                    and obs._pub.get_subscription_count() >= 2)
        for k in range(40):
            # The load cell jumps to 3 kN at sample 10 with nothing driving it: a broken sensor.
            pub.publish(Measurement(sample=k, force_n=0.0 if k < 10 else 3000.0))
            _spin_until(ex, lambda k=k: len(cmds) >= k + 1)
        # (Before the jump the model already drifts from the unmoved load cell: the law asks
        # for 10 V that nothing delivers, so misses may start a little before sample 10.)
        first_bad = next(s.sample for s in states if not s.valid)
        assert all(s.estimated for s in states)
        assert 10 <= first_bad <= 10 + 20 - 1
        assert not any(s.valid for s in states if s.sample >= first_bad)
        assert cmds[-1].voltage_v == 0.0 and cmds[-1].safe_hold
        _spin_until(ex, lambda: any(st.level == DiagnosticStatus.ERROR and 'diverged' in st.message
                                    for d in diags for st in d.status))
    finally:
        for n in (obs, ctl, probe):
            n.destroy_node()


def test_impossible_observer_design_is_refused_and_the_old_one_kept(context) -> None:
    obs = ObserverNode(context=context, namespace='/design',
                       parameter_overrides=[Parameter('mode', value='kalman')])
    try:
        before = obs.source
        res = obs.set_parameters([Parameter('measurement_noise_n', value=0.0)])[0]
        assert not res.successful and 'positive definite' in res.reason
        res = obs.set_parameters([Parameter('operating_force_n', value=1e5)])[0]
        assert not res.successful and 'outside the stroke' in res.reason
        assert obs.source is before
        assert obs.set_parameters([Parameter('process_noise_v', value=0.1)])[0].successful
        assert obs.source is not before and obs.source.settings.process_noise_v == 0.1
        assert obs.set_parameters([Parameter('mode', value='measured')])[0].successful
        assert not obs.set_parameters([Parameter('mode', value='magic')])[0].successful
    finally:
        obs.destroy_node()


def test_the_eso_design_is_its_own_parameters_checked_whole(context) -> None:
    """mode eso builds the extended-state observer from eso.*; an impossible eso design is
    refused (even while another mode runs) and the running one kept; the Kalman's own
    parameters of the same names do not touch it."""
    from ehs_observer.eso import EsoStates
    obs = ObserverNode(context=context, namespace='/eso')
    try:
        res = obs.set_parameters([Parameter('eso.measurement_noise_n', value=0.0)])[0]
        assert not res.successful and 'measurement_noise_n' in res.reason
        assert obs.set_parameters([Parameter('mode', value='eso')])[0].successful
        before = obs.source
        assert isinstance(before, EsoStates) and not before.gain[:, 1].any()
        res = obs.set_parameters([Parameter('eso.operating_force_n', value=1e5)])[0]
        assert not res.successful and 'outside the stroke' in res.reason and obs.source is before
        assert obs.set_parameters([Parameter('measurement_noise_n', value=20.0)])[0].successful
        assert obs.source.settings.measurement_noise_n == 10.0
        assert obs.set_parameters([Parameter('eso.pressure_noise_n', value=100.0)])[0].successful
        assert isinstance(obs.source, EsoStates) and obs.source.gain[:, 1].any()
    finally:
        obs.destroy_node()


class SampleClock:
    """The supervisor's clock of a realtime plant read off its sample counter [s]: watchdog
    trips counted in periods, whatever the machine's load does to the wall clock."""

    plant: PlantNode | None = None

    def __call__(self) -> float:
        return 0.0 if self.plant is None else self.plant.sim.sample * 1e-3


def _realtime_rig(context, ns: str, answer: bool, clock=time.monotonic, **params):
    """A realtime plant and a probe that answers each sample with 0.5 V (if ``answer``)."""
    plant = PlantNode(context=context, namespace=ns, clock=clock, parameter_overrides=[
        Parameter('clock_mode', value='realtime'), Parameter('noise', value=False),
        *(Parameter(k, value=v) for k, v in params.items())])
    probe, ex, got, status, _ = rig_probe(context, plant, ns, 0.5 if answer else None)
    return plant, probe, ex, got, status


def test_realtime_clock_steps_on_the_wall_clock(context) -> None:
    from ehs_interfaces.msg import EpisodeStatus
    from ehs_interfaces.srv import StartEpisode
    # Pacing only: the watchdogs (tested on an injected clock below) are set beyond any stall
    # of a loaded machine (1000 s), so a stall cannot end this episode.
    plant, probe, ex, got, status = _realtime_rig(
        context, '/realtime', True, **{'safety.command_timeout_periods': 1_000_000,
                                       'safety.measurement_timeout_periods': 1_000_000})
    try:
        t0 = time.monotonic()
        res = plant._on_start(StartEpisode.Request(duration_s=0.2), StartEpisode.Response())
        assert res.success and res.samples == 201
        _spin_until(ex, lambda: any(s.status != EpisodeStatus.RUNNING for s in status))
        assert status[-1].status == EpisodeStatus.COMPLETED, status[-1].reason
        # Paced by the wall clock, not by the loop: never faster (a stall only makes it slower).
        assert time.monotonic() - t0 >= 0.2 - 1e-3
        _spin_until(ex, lambda: len(got) == 201)  # the last ones may still be on their way
        assert [m.sample for m in got] == list(range(201))
        stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in got])
        assert np.all(np.diff(stamps) >= 0) and stamps[-1] - stamps[0] >= 0.2 - 1e-3
        # The loop's latency is measured on every sample sent.
        summary = plant.latency.summary()
        assert summary['periods'] == 201 and summary['latency_p50_ms'] > 0
    finally:
        plant.destroy_node()
        probe.destroy_node()


def test_realtime_command_watchdog_closes_the_valve(context) -> None:
    from ehs_interfaces.msg import EpisodeStatus
    from ehs_interfaces.srv import StartEpisode
    clock = SampleClock()
    plant, probe, ex, got, status = _realtime_rig(
        context, '/rtwatchdog', False, clock=clock, **{'safety.command_timeout_periods': 30})
    clock.plant = plant
    try:
        assert plant._on_start(StartEpisode.Request(duration_s=2.0),
                               StartEpisode.Response()).success
        _spin_until(ex, lambda: any(s.status == EpisodeStatus.FAILED for s in status))
        fault = plant.supervisor.fault
        assert fault.kind == 'command_watchdog' and 'no valve command' in status[-1].reason
        # Armed at sample 0; the tick after sample 31 is the first to find more than 30
        # periods without a command.
        assert (fault.time_s, fault.sample) == (31e-3, 31)
        assert plant._held_v == 0.0 and not plant._running
        _spin_until(ex, lambda: len(got) == 32)
        assert [m.sample for m in got] == list(range(32))
    finally:
        plant.destroy_node()
        probe.destroy_node()


def test_a_realtime_observer_takes_the_voltage_the_rig_reports(context) -> None:
    """command_input applied: the Kalman observer's input is each measurement's
    valve_applied_v, not the controller's commands it hears (which here differ)."""
    from ehs_common.parameters import PERIOD_S, PlantParameters
    from ehs_observer.sources import make_source
    obs, ctl, probe, ex, pub, states, cmds = _observer_and_controller(context, '/applied', [
        Parameter('mode', value='kalman'), Parameter('command_input', value='applied')])
    direct = make_source('kalman', PlantParameters(), PERIOD_S)
    direct.reset(0.0)
    try:
        _spin_until(ex, lambda: pub.get_subscription_count() >= 1
                    and ctl._pub_cmd.get_subscription_count() >= 2
                    and obs._pub.get_subscription_count() >= 2)
        expected = []
        for k in range(30):
            force, applied = 100.0 + 7.0 * k, 0.0 if k == 0 else 0.3 * (k % 5)
            pub.publish(Measurement(sample=k, force_n=force, valve_applied_v=applied))
            e = direct.update(force, 0.0, 0.0, applied)
            expected.append((e.x1_force_n, e.x2_force_rate_n_per_s, e.x3_net_force_n))
            _spin_until(ex, lambda k=k: len(cmds) >= k + 1)
        assert any(c.voltage_v != 0.0 for c in cmds)  # commands were heard, and not used
        assert [(s.x1_force_n, s.x2_force_rate_n_per_s, s.x3_net_force_n)
                for s in states] == expected
    finally:
        for n in (obs, ctl, probe):
            n.destroy_node()


@pytest.mark.parametrize('settle_s, forced_at', [(0.5, 9), (None, 17)])
def test_a_failed_episodes_bag_closes_once_its_per_sample_counts_stop_moving(
        ros, monkeypatch: pytest.MonkeyPatch, settle_s: float | None, forced_at: int) -> None:
    """The runner against scripted recorder answers on an injected clock (1/8 s a call): the
    measurements stop at 5 of 10, the states at 3 (their node died), the diagnostics go on.
    With a settle time the bag is closed (forced) once the per-sample counts stood still that
    long, whatever the diagnostics do; without one, only at the 2 s deadline."""
    from ehs_interfaces.srv import StopRecording

    from ehs_episodes.graph import EpisodeRunner
    runner = EpisodeRunner(namespace='/settle')
    clock = [0.0]
    forced: list[bool] = []

    def answer(_client, req, timeout_s: float = 10.0):
        clock[0] += 0.125
        forced.append(req.force)
        k = len(forced)
        return StopRecording.Response(
            success=req.force, complete=False,
            topics=[topics.MEASUREMENT, topics.STATE, topics.DIAGNOSTICS],
            counts=[min(k, 5), min(k, 3), k])
    try:
        monkeypatch.setattr(runner, '_call', answer)
        monkeypatch.setattr(runner._executor, 'spin_once', lambda timeout_sec: None)
        counts, complete = runner._stop_recording(10, force=False, wait_s=2.0,
                                                  settle_s=settle_s, now=lambda: clock[0])
    finally:
        runner.close()
    assert forced.index(True) == forced_at == len(forced) - 1
    assert counts[topics.MEASUREMENT] == 5 and counts[topics.STATE] == 3 and not complete
