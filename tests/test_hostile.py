"""Random and hostile input (hypothesis): handlers, validation and bag readers never crash and
never let a non-finite command through; a bag cut short is still read by score, replay and
report, which say so."""
from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import cli_process
import pytest
import rclpy
from ehs_interfaces.msg import EpisodeStatus, Measurement, State, ValveCommand
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.context import Context
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.parameter import Parameter

from ehs_common.parameters import PlantParameters, SimulationSettings, problems
from ehs_controller.backstepping import Gains
from ehs_controller.controller_node import ControllerNode
from ehs_episodes.bag_io import BagError, read_episode
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_bag import write_twin_bag
from ehs_observer.kalman import KalmanSettings
from ehs_observer.observer_node import ObserverNode
from ehs_plant_sim.plant_node import PlantNode
from ehs_rig import rig_protocol as rp
from ehs_rig.safety import SafetyLimits, Supervisor

KEY = b'k' * 32
PEER = ('127.0.0.1', 4000)
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)
SAMPLE = st.integers(min_value=0, max_value=2**64 - 1)
FAST = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope='module')
def nodes():
    """Observer, controller and plant in a private context; handlers are called directly."""
    ctx = Context()
    rclpy.init(context=ctx)
    obs = ObserverNode(context=ctx, namespace='/hyp', parameter_overrides=[
        Parameter('mode', value='kalman')])
    ctl = ControllerNode(context=ctx, namespace='/hyp')
    plant = PlantNode(context=ctx, namespace='/hyp')
    yield obs, ctl, plant
    for n in (obs, ctl, plant):
        n.destroy_node()
    rclpy.try_shutdown(context=ctx)


@FAST
@given(sample=SAMPLE, x1=ANY_FLOAT, x2=ANY_FLOAT, x3=ANY_FLOAT, valid=st.booleans())
def test_controller_never_publishes_a_non_finite_command(nodes, sample, x1, x2, x3,
                                                         valid) -> None:
    _, ctl, _ = nodes
    ctl._on_state(State(sample=sample, x1_force_n=x1, x2_force_rate_n_per_s=x2,
                        x3_net_force_n=x3, valid=valid))
    v = ctl._cmd.voltage_v  # the message just published
    assert math.isfinite(v) and abs(v) <= 10.0
    assert ctl._cmd.sample == sample


@FAST
@given(sample=SAMPLE, force=ANY_FLOAT, p1=ANY_FLOAT, p2=ANY_FLOAT, v=ANY_FLOAT,
       mode=st.sampled_from(['kalman', 'measured']))
def test_observer_publishes_finite_states_or_marks_them_invalid(nodes, sample, force, p1, p2,
                                                                v, mode) -> None:
    obs, _, _ = nodes
    assert obs.set_parameters([Parameter('mode', value=mode),
                               Parameter('command_input', value='latest')])[0].successful
    obs._on_command(ValveCommand(sample=sample, voltage_v=v))
    obs._on_measurement(Measurement(sample=sample, force_n=force, p1_pa=p1, p2_pa=p2))
    out = obs._out
    finite = all(math.isfinite(x) for x in (out.x1_force_n, out.x2_force_rate_n_per_s,
                                             out.x3_net_force_n))
    assert finite or not out.valid


def _start_plant(plant: PlantNode) -> None:
    """A fresh lockstep episode on the plant (its fault cleared, at rest at 0 N)."""
    import time

    from ehs_interfaces.srv import Reset, StartEpisode
    deadline = time.monotonic() + 30  # the observer's subscription, discovered once
    while plant._pub_meas.get_subscription_count() == 0:
        assert time.monotonic() < deadline, 'the observer never subscribed'
        time.sleep(0.01)
    plant.supervisor.clear()
    assert plant._on_reset(Reset.Request(initial_force_n=0.0), Reset.Response()).success
    res = plant._on_start(StartEpisode.Request(duration_s=10.0), StartEpisode.Response())
    assert res.success, res.message


@FAST
@given(volts=st.lists(ANY_FLOAT, min_size=1, max_size=5))
def test_plant_applies_only_finite_commands_within_the_rating(nodes, volts) -> None:
    """Each command answers the running episode's sample; what reaches the valve (the
    simulator's advance) is finite and within +/-10 V, and a command outside is refused
    whole: a latched fault, nothing applied."""
    _, _, plant = nodes
    _start_plant(plant)
    applied: list[float] = []
    real_advance = plant.sim.advance

    def advance(v: float) -> None:
        applied.append(v)
        real_advance(v)
    plant.sim.advance = advance  # type: ignore[method-assign]
    try:
        for v in volts:
            before = len(applied)
            plant._on_command(ValveCommand(sample=plant.sim.sample, voltage_v=v))
            if not (math.isfinite(v) and abs(v) <= 10.0):
                assert plant.supervisor.fault is not None  # refused, latched, 0 V
                assert len(applied) == before
            elif plant.supervisor.fault is None:
                assert applied[before:] == [v]
        assert all(math.isfinite(a) and abs(a) <= 10.0 for a in applied)
    finally:
        del plant.sim.advance
        if plant._running:
            plant._finish(EpisodeStatus.FAILED, 'test over')
        plant.supervisor.clear()


@FAST
@given(steps=st.lists(st.tuples(ANY_FLOAT, ANY_FLOAT, ANY_FLOAT, ANY_FLOAT), max_size=40))
def test_supervisor_output_is_finite_and_zero_once_tripped(steps) -> None:
    sup = Supervisor(SafetyLimits(), 1e-3)
    for k, (f, p1, p2, v) in enumerate(steps):
        sup.measurement(k, f, p1, p2, k * 1e-3)
        out = sup.command(v, k * 1e-3)
        assert math.isfinite(out) and abs(out) <= SafetyLimits().command_limit_v
        if sup.fault is not None:
            assert out == 0.0


def _field_values(record) -> st.SearchStrategy:
    names = [f.name for f in dataclasses.fields(record)]
    return st.dictionaries(st.sampled_from(names), st.one_of(
        ANY_FLOAT, st.integers(-2**70, 2**70), st.booleans(), st.text(max_size=8)), max_size=4)


@FAST
@given(data=st.data())
def test_validation_of_any_value_never_raises(data) -> None:
    for record in (PlantParameters(), SimulationSettings(), SafetyLimits(), KalmanSettings(),
                   Gains()):
        changes = data.draw(_field_values(record))
        candidate = dataclasses.replace(record, **changes)
        reasons = problems(candidate)  # never raises: a wrong kind is a reason too
        for name, value in changes.items():
            default = getattr(record, name)
            if isinstance(value, str) != isinstance(default, str) or \
                    isinstance(value, bool) != isinstance(default, bool):
                assert any(name in r for r in reasons), (name, value, reasons)


@FAST
@given(name=st.sampled_from(['k1', 'k2', 'k3', 'reference', 'voltage_limit_v']),
       value=st.one_of(ANY_FLOAT, st.integers(-2**63, 2**63 - 1), st.text(max_size=12),
                       st.booleans()))
def test_refused_parameters_are_never_applied(nodes, name, value) -> None:
    _, ctl, _ = nodes
    before = ctl.step.law.gains, ctl.step.reference.spec
    try:
        result = ctl.set_parameters([Parameter(name, value=value)])[0]
    except InvalidParameterTypeException:  # rclpy refuses a wrong type by raising
        assert not isinstance(value, float) or name == 'reference', (name, value)
        result = None
    if result is None or not result.successful:
        assert (ctl.step.law.gains, ctl.step.reference.spec) == before
    for g in dataclasses.astuple(ctl.step.law.gains):
        assert math.isfinite(g) and g > 0
    ctl.set_parameters([Parameter('k1', value=2000.0), Parameter('k2', value=500.0),
                        Parameter('k3', value=100.0), Parameter('reference', value='step:1000')])


@FAST
@given(data=st.binary(max_size=200), port=st.integers(1, 65535))
def test_random_datagrams_are_never_accepted(data, port) -> None:
    f = rp.PacketFilter(KEY, PEER)
    assert f.accept(data, ('127.0.0.1', port), 0) is None
    assert f.counters.accepted == 0


@FAST
@given(index=st.integers(0, rp.PACKET_SIZE - 1), flip=st.integers(1, 255))
def test_any_changed_byte_is_refused(index, flip) -> None:
    good = rp.encode(rp.Packet(rp.COMMAND, 0, 5, 1, 5, 1.0), KEY)
    bad = bytearray(good)
    bad[index] ^= flip
    f = rp.PacketFilter(KEY, PEER)
    assert f.accept(bytes(bad), PEER, 1) is None
    assert f.accept(good, PEER, 1) is not None


@pytest.fixture(scope='module')
def long_bag(tmp_path_factory) -> Path:
    spec = EpisodeSpec(gains=Gains(), duration_s=2.0, mode='kalman')  # > one 1 MiB chunk
    path = tmp_path_factory.mktemp('bags') / 'full'
    write_twin_bag(run_twin(spec), path, spec)
    return path


@settings(max_examples=25, deadline=None)
@given(cut=st.floats(0.0, 1.0), garbage=st.binary(max_size=64))
def test_bag_readers_raise_bag_errors_only(long_bag: Path, tmp_path_factory, cut: float,
                                           garbage: bytes) -> None:
    bag = tmp_path_factory.mktemp('cut') / 'bag'
    shutil.copytree(long_bag, bag)
    mcap = next(bag.glob('*.mcap'))
    raw = mcap.read_bytes()
    mcap.write_bytes(raw[:int(len(raw) * cut)] + garbage)
    try:
        data = read_episode(bag)
    except BagError:
        return
    assert 0 < len(data) <= 2001 and all(math.isfinite(v) for v in data.force_n)


@pytest.mark.graph
def test_a_cut_bag_is_read_by_score_replay_and_report(long_bag: Path, tmp_path: Path) -> None:
    from ehs_app.report import write_report
    from ehs_pso_tuner.evaluators import TwinEvaluator
    from ehs_pso_tuner.pso import PsoSettings
    from ehs_pso_tuner.session import run_session
    from ehs_pso_tuner.session_log import read_log
    from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings
    session = tmp_path / 'session'
    settings_ = TuningSettings(episode=EpisodeSpec(duration_s=2.0, mode='kalman'),
                               backend=BackendOptions(kind='twin', twin_bags=True),
                               pso=PsoSettings(particles=2, iterations=1, seed=3))
    run_session(session, settings_, TwinEvaluator)
    best = min(read_log(session), key=lambda e: e.fitness)
    mcap = next((session / best.bag).glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[:int(mcap.stat().st_size * 0.9)])  # a killed recorder
    score = cli_process.run('score', str(session / best.bag))
    assert score.returncode == 0 and 'cut short' in score.stdout, score.stdout + score.stderr
    rescore = cli_process.run('score', str(session))
    assert 'cut short' in rescore.stdout and rescore.returncode == 1  # fewer samples now
    from ehs_app.replay import BagPlayer
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        player = BagPlayer(session / best.bag, context=ctx, rate=50.0)
        assert any('cut short' in n for n in player.notes)
        stats = player.play()  # publishes what the bag holds
        assert stats.messages == len(player.rows) > 1000
        player.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    report = write_report(session)
    assert 'cut short' in report.read_text()
