"""The command line: every command parses, bad input is an error message, not a traceback."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import cli_process
import numpy as np
import pytest

COMMANDS = ('episode', 'tune', 'score', 'report', 'replay', 'reestimate', 'reproduce', 'design',
            'run', 'params', 'excite', 'identify', 'commission')


def ehs(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """``./ehs ARGS`` in a process of its own (tests/cli_process.py)."""
    return cli_process.run(*args, timeout=timeout)


def ehs_refusal(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    """``./ehs ARGS`` run in this process (for input refused before any work: a process start
    costs 1.2 s of CPU, and what is tested is the message): its exit code and its output.
    What the call changed in the process is put back: the signal handlers, and rclpy (a graph
    command initialises it before its graph refuses the file), which the session's ``ros``
    fixture initialises once."""
    import signal

    import rclpy

    from ehs_app.cli import main
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    ros_before = rclpy.ok()
    try:
        code = main(list(args))
    except SystemExit as exc:  # argparse's refusals
        code = exc.code if isinstance(exc.code, int) else 1
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        if rclpy.ok() and not ros_before:
            rclpy.shutdown()
    out = capsys.readouterr()
    return code, out.err + out.out


def test_the_top_level_help_lists_the_commands() -> None:
    """Through a new process, as a user starts it (every command's own --help:
    tests/test_cli_options.py)."""
    out = ehs('--help')
    assert out.returncode == 0 and all(c in out.stdout for c in COMMANDS)


def test_twin_episode_prints_its_metrics(tmp_path: Path) -> None:
    out = ehs('episode', '--twin', '--duration', '0.2', '--noise', 'off', '--bag',
              str(tmp_path / 'bag'))
    assert out.returncode == 0, out.stderr
    assert 'ITAE (eq 21)' in out.stdout and (tmp_path / 'bag' / 'metadata.yaml').exists()
    assert (tmp_path / 'bag' / 'episode.png').exists()
    score = ehs('score', str(tmp_path / 'bag'))
    assert score.returncode == 0 and 'ITAE' in score.stdout


@pytest.mark.pure
def test_doubts_on_the_command_line() -> None:
    """--doubt NAME:RANGE as FitSettings.doubts; 'none' alone is no doubt at all."""
    from ehs_app.cli.identify import parse_doubts
    from ehs_common.parameters import ParameterError
    assert parse_doubts(['air_fraction:0.5', 'hose_volume_m3: 0.2']) == (
        ('air_fraction', 0.5), ('hose_volume_m3', 0.2))
    assert parse_doubts(['none']) == ()
    with pytest.raises(ParameterError, match="'air_fraction'"):
        parse_doubts(['air_fraction'])


def test_excite_then_identify_then_design_on_the_file(tmp_path: Path) -> None:
    bag, out = tmp_path / 'excite', tmp_path / 'rig.yaml'
    run = ehs('excite', '--twin', '--plant', 'rig', '--duration', '2.5', '--bag', str(bag))
    assert run.returncode == 0, run.stderr
    assert 'rehearsed in the twin' in run.stderr
    fit = ehs('identify', str(bag), '--out', str(out), '--free', 'valve_flow_gain_m3_per_s_v',
              '--segment', '0.5', '--delay', '0', '--predict', str(bag),
              '--doubt', 'air_fraction:0.5')
    assert fit.returncode == 0, fit.stderr
    assert 'valve_flow_gain_m3_per_s_v' in fit.stdout and 'predicted excite' in fit.stdout
    assert out.exists() and out.with_suffix('.png').exists()
    design = ehs('design', '--params', str(out))
    assert design.returncode == 0 and str(out) in design.stdout
    for args, words in ((('--free', 'stroke_m'), "'stroke_m' is not a plant value"),
                        (('--free', 'relief_pressure_pa', '--delay', '0'),
                         'cannot determine relief_pressure_pa'),
                        (('--doubt', 'air_fraction'), 'give NAME:RANGE'),
                        (('--doubt', 'nope:0.1'), "doubts: 'nope' is not a plant value")):
        bad = ehs('identify', str(bag), '--out', str(tmp_path / 'x.yaml'), *args)
        assert bad.returncode in (1, 2) and words in bad.stderr, bad.stderr
        assert 'Traceback' not in bad.stderr
    unsafe = ehs('excite', '--twin', '--reference', 'multisine:1000:600:0.5:40:12')
    assert unsafe.returncode == 2 and 'force rate' in unsafe.stderr


@pytest.mark.parametrize('args, words, code', [
    (('score', '/nonexistent'), 'not a rosbag2 directory', 1),
    (('report', '/nonexistent'), 'not a tuning session', 1),
    (('replay', '/nonexistent'), 'not a rosbag2 directory', 1),
    (('episode', '--twin', '--gains', '1,-2,3'), 'k2 must be > 0', 2),
    (('episode', '--twin', '--reference', 'pulse:3'), 'reference kind', 2),
    (('tune', '--twin', '--particles', '0'), 'particles and iterations', 2),
    (('tune', '--robust', 'mean'), 'robust sessions run in the twin', 2),
    (('tune', '--twin', '--robust', 'cvar:2'), 'cvar level must be in (0, 1]', 2),
    (('tune', '--twin', '--robust', 'mean', '--plant-draws', '4', '--vary', 'bulk_modulus_pa'),
     '--vary takes NAME=FRACTION', 2),
    (('tune', '--twin', '--optimizer', 'de', '--particles', '4'), 'particles >= 5', 2),
    (('tune', '--rig', 'bridge', '--device', '127.0.0.1:9', '--workers', '2'),
     'a real rig runs one episode at a time', 2),
    (('tune', '--screen', 'model.yaml', '--workers', '2'), 'no --workers or --cluster with '
     '--screen', 2),
    (('run', 'no_such_package', 'x'), 'error', 2),
])
def test_bad_input_is_an_error_message(args: tuple, words: str, code: int,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    if args[0] == 'run':  # (it would run the node in this process: a process of its own)
        out = ehs(*args)
        got, text = out.returncode, out.stdout + out.stderr
    else:  # (an exception, which would be a traceback, fails the test here)
        got, text = ehs_refusal(capsys, *args)
    assert got == code, text
    assert words in text
    assert 'Traceback' not in text


def test_a_study_of_one_condition_in_one_mode(tmp_path: Path) -> None:
    """./ehs study's options reach the library: one condition, one mode, one iteration (the
    study itself: tests/test_study.py); an unknown mode is one line."""
    out = tmp_path / 'study'
    run = ehs('study', '--only', '1', '--modes', 'eso', '--iterations', '1', '--out', str(out))
    assert run.returncode == 0, run.stderr
    rows = json.loads((out / 'study.json').read_text())['rows']
    assert [(r['condition'], r['mode']) for r in rows] == [('paper, 1 ms, 2 s', 'eso')]
    assert (out / 'README.md').exists() and not (out / 'c01' / 'kalman').exists()
    bad = ehs('study', '--modes', 'measured,luenberger', '--out', str(tmp_path / 'bad'))
    assert bad.returncode == 2 and 'study modes are some of measured' in bad.stderr
    assert 'Traceback' not in bad.stderr and not (tmp_path / 'bad').exists()


def test_resume_of_a_missing_session_and_reuse_of_a_full_one(tmp_path: Path) -> None:
    out = ehs('tune', '--twin', '--resume', str(tmp_path / 'none'))
    assert out.returncode == 2 and 'not a tuning session' in out.stderr
    ok = ehs('tune', '--twin', '--particles', '2', '--iterations', '2', '--duration', '0.2',
             '--session', str(tmp_path / 's'))
    assert ok.returncode == 0, ok.stderr
    again = ehs('tune', '--twin', '--session', str(tmp_path / 's'))
    assert again.returncode == 2 and 'use --resume' in again.stderr


def test_a_bad_parameter_file_is_one_line_on_every_command(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    typo = tmp_path / 'typo.yaml'
    typo.write_text('/**:\n  ros__parameters:\n    safety.force_limt_n: 100.0\n')
    broken = tmp_path / 'broken.yaml'
    broken.write_text('/**:\n  ros__parameters:\n   a: [\n')
    for args in (('episode', '--params', str(typo)), ('episode', '--twin', '--params', str(typo)),
                 ('tune', '--twin', '--params', str(typo), '--session', str(tmp_path / 's')),
                 ('design', '--params', str(typo)), ('episode', '--params', str(broken)),
                 ('episode', '--params', str(tmp_path / 'missing.yaml'))):
        code, text = ehs_refusal(capsys, *args)
        assert code == 2, args
        errors = [line for line in text.splitlines() if line.startswith('error:')]
        assert len(errors) == 1 and 'Traceback' not in text, text
        assert str(tmp_path) in errors[0]
    assert not (tmp_path / 's').exists()  # refused before a session was made
    assert "'safety.force_limt_n'" in ehs_refusal(capsys, 'episode', '--twin', '--params',
                                                  str(typo))[1]
    # and as a process of its own, from the command line
    out = ehs('episode', '--twin', '--params', str(typo))
    assert out.returncode == 2 and "'safety.force_limt_n'" in out.stderr


def test_the_twin_loads_the_parameter_file_the_graph_would(tmp_path: Path) -> None:
    """A softer oil for the simulated plant alone, then for every node: the second differs
    from the first only if the controller took the file's physics too (the observer's copy:
    tests/test_parameter_files.py)."""
    import json
    physics = '    bulk_modulus_pa: 0.5e9\n    valve_lag: true\n'
    files = {'plant': f'/**/plant_sim:\n  ros__parameters:\n{physics}',
             'all': f'/**:\n  ros__parameters:\n{physics}'}
    # (measured states: a Kalman observer on the wrong model can diverge, a correct outcome
    # but not the one compared here)
    args = ('--duration', '0.5', '--noise', 'off', '--no-plot', '--mode', 'measured', '--json')
    itae = {}
    for name in ('none', *files):
        extra: tuple[str, ...] = ()
        if name in files:
            (tmp_path / f'{name}.yaml').write_text(files[name])
            extra = ('--params', str(tmp_path / f'{name}.yaml'))
        run = ehs('episode', '--twin', *args, str(tmp_path / f'{name}.json'), *extra)
        assert run.returncode == 0, run.stderr
        itae[name] = json.loads((tmp_path / f'{name}.json').read_text())['itae_n_s2']
    assert itae['none'] != itae['plant'] != itae['all'] != itae['none'], itae


def _table_rows(text: str, first_cell: str) -> list[list[str]]:
    """The cells of each markdown table row whose first cell starts with ``first_cell``."""
    rows = [[c.strip() for c in line.strip().strip('|').split('|')]
            for line in text.splitlines() if line.startswith('|')]
    return [r for r in rows if r[0].startswith(first_cell)]


def test_reproduce_end_to_end_writes_table3_and_every_figure(tmp_path: Path) -> None:
    """The README's first command on a small budget: both modes tuned, confirmed over the
    graph with no twin gap, Table 3 beside the paper's with finite numbers, Figs 5-10 drawn."""
    import math

    import matplotlib.image as mpimg
    out = tmp_path / 'repro'
    run = ehs('reproduce', '--iterations', '2', '--out', str(out), timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    readme = (out / 'README.md').read_text()
    (best,) = _table_rows(readme, 'best ITAE')
    assert [math.isfinite(float(best[i])) and float(best[i]) > 0 for i in (2, 4)] == [True] * 2
    (gains,) = _table_rows(readme, 'k1, k2, k3')
    for mode, cell in (('measured', gains[2]), ('kalman', gains[4])):
        assert len([float(g) for g in cell.split(',')]) == 3, (mode, cell)
    confirmations = _table_rows(readme, 'measured, ') + _table_rows(readme, 'kalman, ')
    assert len(confirmations) == 4  # both modes on the step and the square wave
    for row in confirmations:
        assert math.isfinite(float(row[1])) and float(row[-1]) == 0.0, row  # ITAE, twin gap
    assert [float(r[1]) for r in _table_rows(readme, 'measured, step')] == [float(best[2])]
    for mode in ('measured', 'kalman'):
        report = out / mode / 'report' / 'report.md'
        figures = re.findall(r'!\[[^]]*\]\(([^)]+\.png)\)', report.read_text())
        assert [f.split('_')[0] for f in figures] == [f'fig{n}' for n in range(5, 11)], figures
        for name in figures:
            image = mpimg.imread(report.parent / name)
            assert image.ndim == 3 and image.shape[0] > 100 and image[..., :3].std() > 0.02, name


def test_design_takes_its_linearisation_operating_force_and_period() -> None:
    out = ehs('design', '--linearisation', 'exact', '--operating-force', '800', '--period',
              '0.002')
    assert out.returncode == 0, out.stderr
    assert 'linearisation exact at x1 = 800 N' in out.stdout and 'T = 2 ms' in out.stdout
    # The extended-state observer's design follows, its four error poles inside the circle.
    eso = out.stdout.split('extended-state observer (mode eso')[1]
    poles = re.search(r'discrete error poles \|z\|: \[([^]]+)\]', eso)
    assert poles is not None, eso
    assert [0.0 < float(z) < 1.0 for z in poles.group(1).split()] == [True] * 4


def test_an_eso_episode_states_its_compensation_in_its_bag(tmp_path: Path) -> None:
    from ehs_episodes.bag_io import episode_options, read_episode
    for comp in ('on', 'off'):
        out = ehs('episode', '--twin', '--mode', 'eso', '--compensate', comp, '--duration',
                  '0.3', '--plant', 'rig', '--no-plot', '--bag', str(tmp_path / comp))
        assert out.returncode == 0, out.stderr
        options = episode_options(tmp_path / comp)
        assert options is not None and options['mode'] == 'eso'
        assert options['compensate_disturbance'] is (comp == 'on')
    on, off = (read_episode(tmp_path / c).voltage_v for c in ('on', 'off'))
    assert len(on) == len(off) == 301 and not np.array_equal(on, off)


def test_an_rt_priority_the_os_refuses_is_an_error_naming_the_fix(tmp_path: Path) -> None:
    """Without realtime rights (here: root without CAP_SYS_NICE, rtprio limit 0), asking for
    SCHED_FIFO stops the command before a process starts, with the way out in one line."""
    import shutil
    drop = ['setpriv', '--inh-caps=-sys_nice', '--bounding-set=-sys_nice']
    if os.geteuid() != 0 or not shutil.which('setpriv'):
        from ehs_common.scheduling import fifo_refusal
        if fifo_refusal(20) is None:
            pytest.skip('this user has realtime rights and cannot drop them')
        drop = []
    out = subprocess.run([*drop, sys.executable, '-m', 'ehs_app.cli', 'episode', '--clock',
                          'realtime', '--rt-priority', '20', '--duration', '0.1', '--bag',
                          str(tmp_path / 'bag')], capture_output=True, text=True, timeout=120)
    assert out.returncode == 1, out.stdout + out.stderr
    error = out.stderr.strip().splitlines()[-1]
    assert error.startswith('error: SCHED_FIFO priority 20 refused by the OS') and \
        '--allow-normal-scheduling' in error, out.stderr
    assert not (tmp_path / 'bag').exists()
