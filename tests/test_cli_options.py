"""Every command and option of the CLI is exercised by a test or listed in cli_untested.py with
the reason; the options every graph command shares reach the records they set."""
from __future__ import annotations

import argparse
import os
import re
from pathlib import Path

import pytest
from cli_untested import UNTESTED

from ehs_app.cli import build_parser

pytestmark = pytest.mark.pure
TESTS = Path(__file__).resolve().parent
GRAPH_COMMANDS = ('episode', 'excite', 'commission', 'tune', 'up')  # add_graph_options


def cli_options(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()
                ) -> list[tuple[str, str]]:
    """(command path, the option's longest spelling) of every option, help aside."""
    out = []
    for act in parser._actions:
        if isinstance(act, argparse._SubParsersAction):
            for name, sub in act.choices.items():
                out += cli_options(sub, (*prefix, name)) or [(' '.join((*prefix, name)), '')]
        elif act.option_strings and act.dest != 'help':
            out.append((' '.join(prefix), max(act.option_strings, key=len)))
    return out


def _exercised(command: str, option: str, texts: dict[str, str]) -> bool:
    """Some test file names the command (its last word) and passes the option, as string
    literals: what a test that runs the command with it has to write."""
    word = re.escape(command.split()[-1])
    opt = re.escape(option)
    return any(re.search(rf"""['"]{word}['"]""", t) and
               (not option or re.search(rf"""['"]{opt}(=[^'"]*)?['"]""", t))
               for t in texts.values())


def test_every_option_is_exercised_by_a_test_or_listed_as_untested_with_a_reason() -> None:
    texts = {p.name: p.read_text() for p in TESTS.glob('test_*.py')}
    options = cli_options(build_parser())
    neither = [o for o in options if not _exercised(*o, texts) and o not in UNTESTED]
    assert not neither, f'options no test passes and cli_untested.py does not list: {neither}'
    stale = [o for o in UNTESTED if o not in options or _exercised(*o, texts)]
    assert not stale, f'cli_untested.py lists options that are tested or gone: {stale}'
    assert all(len(why) > 20 for why in UNTESTED.values())


def test_every_command_has_help(capsys: pytest.CaptureFixture[str]) -> None:
    commands = sorted({c for c, _o in cli_options(build_parser())})
    assert len(commands) >= 25
    for command in commands:
        with pytest.raises(SystemExit) as done:
            build_parser().parse_args([*command.split(), '--help'])
        assert done.value.code == 0 and 'usage:' in capsys.readouterr().out, command


@pytest.mark.parametrize('command', GRAPH_COMMANDS)
def test_the_shared_episode_and_graph_options_reach_their_records(command: str,
                                                                  tmp_path: Path) -> None:
    from ehs_app.cli.common import episode_spec, graph_options
    params, device = tmp_path / 'rig.yaml', tmp_path / 'device.yaml'
    a = build_parser().parse_args([
        command, '--gains', '1000,200,50', '--reference', 'step:500', '--duration', '0.7',
        '--period', '0.002', '--noise', 'off', '--seed', '9', '--mode', 'kalman',
        '--cutoff', '40', '--deployment', 'loop', '--rig', 'bridge',
        '--device', '127.0.0.1:4444', '--key-file', 'k.key', '--bridge-port', '4555',
        '--rt-priority', '17', '--params', str(params)])
    spec, g = episode_spec(a), graph_options(a)
    assert (spec.gains.k1, spec.gains.k2, spec.gains.k3) == (1000.0, 200.0, 50.0)
    assert (spec.reference, spec.duration_s, spec.period_s, spec.noise, spec.seed, spec.mode,
            spec.derivative_cutoff_hz) == ('step:500', 0.7, 0.002, False, 9, 'kalman', 40.0)
    assert (g.deployment, g.rig, g.device, g.key_file, g.bridge_port,
            g.rt_priority) == ('loop', 'bridge', '127.0.0.1:4444', 'k.key', 4555, 17)
    assert g.clock_mode == 'realtime'  # a bridge always runs on the wall clock
    assert g.params_file == str(params)
    # (a plant profile and the simulated plant's own file are for a simulated rig)
    composed = graph_options(build_parser().parse_args([
        command, '--composed', '--clock', 'realtime', '--plant', 'rig', '--device-params',
        str(device)]))
    assert (composed.deployment, composed.clock_mode, composed.plant,
            composed.device_params_file) == ('composed', 'realtime', 'rig', str(device))
    drifting = graph_options(build_parser().parse_args([
        command, '--rig', 'bridge', '--device-clock-ppm', '-250', '--device-impl', 'c']))
    assert (drifting.device_clock_ppm, drifting.device_impl) == (-250.0, 'c')
    pinned = graph_options(build_parser().parse_args([
        command, '--deployment', 'compiled', '--clock', 'realtime', '--cpu', '1',
        '--allow-normal-scheduling']))
    assert (pinned.deployment, pinned.rt_cpu, pinned.allow_normal_scheduling) == \
        ('compiled', 1, True)
    assert not graph_options(build_parser().parse_args([command])).allow_normal_scheduling
    # The default: the compiled loop for realtime episodes, the simulator's and the bridge's
    # (up's continuous ones too), one process per node otherwise.
    defaults = {clock: graph_options(build_parser().parse_args([command, *clock.split()]))
                for clock in ('', '--clock realtime', '--rig bridge')}
    assert {c: g.deployment for c, g in defaults.items()} == {
        '': 'separate', '--clock realtime': 'compiled', '--rig bridge': 'compiled'}


def test_the_tuning_options_reach_the_session_settings(tmp_path: Path) -> None:
    from ehs_app.cli.tune import tune_settings
    a = build_parser().parse_args([
        'tune', '--twin', '--twin-bags', '--optimizer', 'cma', '--particles', '7',
        '--iterations', '11', '--pbest', 'iteration', '--pso-seed', '5', '--lower', '10,1,1',
        '--upper', '9000,400,90', '--max-velocity', '0.3', '--stall', '4', '--fitness', 'ise',
        '--robust', 'cvar:0.5', '--plant-draws', '3', '--vary', 'bulk_modulus_pa=0.2',
        '--noise-seeds', '1,2', '--references', 'step:1000,square:200:1000:1',
        '--draw-seed', '8', '--workers', '2', '--cluster', 'tcp://127.0.0.1:8786'])
    s = tune_settings(a)
    p = s.pso
    assert (p.particles, p.iterations, p.pbest, p.seed, p.lower, p.upper,
            p.max_velocity_fraction, p.stall_iterations) == (
        7, 11, 'iteration', 5, (10.0, 1.0, 1.0), (9000.0, 400.0, 90.0), 0.3, 4)
    assert (s.optimizer, s.fitness) == ('cma', 'ise')
    r = s.robust
    assert (r.rule, r.plant_draws, r.vary, r.seeds, r.references, r.draw_seed) == (
        'cvar:0.5', 3, (('bulk_modulus_pa', 0.2),), (1, 2),
        ('step:1000', 'square:200:1000:1'), 8)
    b = s.backend
    assert (b.kind, b.twin_bags, b.workers, b.cluster) == ('twin', True, 2, 'tcp://127.0.0.1:8786')


@pytest.mark.parametrize('options, field', [
    (dict(deployment='compiled'), 'deployment'),  # lockstep
    (dict(deployment='fused', clock_mode='realtime', rt_cpu=0), 'rt_cpu'),
    (dict(deployment='compiled', clock_mode='realtime', rt_cpu=4096), 'rt_cpu'),
    (dict(device_impl='c'), 'device_impl'),  # no device behind a simulator
    (dict(rig='bridge', device='127.0.0.1:9', key_file='k', device_impl='c'), 'device_impl'),
    (dict(rig='bridge', device_impl='rust'), 'device_impl'),
])
def test_a_compiled_loop_the_machine_cannot_run_is_refused_by_name(options: dict,
                                                                    field: str) -> None:
    """The compiled deployment runs realtime episodes (the simulator's or the bridge's), its
    CPU one of this machine's: anything else is refused before a process starts, naming the
    setting."""
    from ehs_common.parameters import ParameterError
    from ehs_episodes.graph_options import GraphOptions
    with pytest.raises(ParameterError, match=field):
        GraphOptions(**options)
    GraphOptions(deployment='compiled', clock_mode='realtime', rt_cpu=0)  # and these run
    GraphOptions(deployment='compiled', rig='bridge', rt_cpu=0)


def test_a_refused_rt_priority_stops_the_graph_before_it_starts_unless_allowed(
        monkeypatch) -> None:
    from ehs_common.scheduling import fifo_refusal
    from ehs_episodes import processes
    from ehs_episodes.episode import EpisodeSpec
    from ehs_episodes.graph_options import GraphOptions
    # This machine grants it (root, or an rtprio limit), and asking leaves the caller as it was.
    policy = os.sched_getscheduler(0)
    if fifo_refusal(20) is None:
        assert os.sched_getscheduler(0) == policy
    monkeypatch.setattr(processes, 'fifo_refusal', lambda prio: 'Operation not permitted')
    with pytest.raises(processes.RealtimeRightsError, match='--allow-normal-scheduling'):
        processes.check_realtime_rights(GraphOptions(rt_priority=20))
    procs = processes.GraphProcesses(rt_priority=20)
    try:
        with pytest.raises(processes.RealtimeRightsError, match='refused by the OS'):
            procs.start(EpisodeSpec())
        assert not procs.procs  # refused before any process started
    finally:
        procs.stop()
    processes.check_realtime_rights(GraphOptions(rt_priority=20, allow_normal_scheduling=True))
    processes.check_realtime_rights(GraphOptions())  # (no priority asked for)
