"""The command line: every command parses, bad input is an error message, not a traceback."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

COMMANDS = ('episode', 'tune', 'score', 'report', 'replay', 'reestimate', 'reproduce', 'design',
            'run', 'params')


def ehs(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'ehs_pso_tuner.cli', *args],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize('command', COMMANDS)
def test_every_command_has_help(command: str) -> None:
    out = ehs(command, '--help')
    assert out.returncode == 0 and 'usage:' in out.stdout


def test_twin_episode_prints_its_metrics(tmp_path: Path) -> None:
    out = ehs('episode', '--twin', '--duration', '0.2', '--noise', 'off', '--bag',
              str(tmp_path / 'bag'))
    assert out.returncode == 0, out.stderr
    assert 'ITAE (eq 21)' in out.stdout and (tmp_path / 'bag' / 'metadata.yaml').exists()
    assert (tmp_path / 'bag' / 'episode.png').exists()
    score = ehs('score', str(tmp_path / 'bag'))
    assert score.returncode == 0 and 'ITAE' in score.stdout


@pytest.mark.parametrize('args, words, code', [
    (('score', '/nonexistent'), 'not a rosbag2 directory', 1),
    (('report', '/nonexistent'), 'not a tuning session', 1),
    (('replay', '/nonexistent'), 'not a rosbag2 directory', 1),
    (('episode', '--twin', '--gains', '1,-2,3'), 'k2 must be > 0', 2),
    (('episode', '--twin', '--reference', 'pulse:3'), 'reference kind', 2),
    (('tune', '--twin', '--particles', '0'), 'particles and iterations', 2),
    (('run', 'no_such_package', 'x'), 'error', 2),
])
def test_bad_input_is_an_error_message(args: tuple, words: str, code: int) -> None:
    out = ehs(*args)
    assert out.returncode == code, out.stdout + out.stderr
    assert words in out.stderr + out.stdout
    assert 'Traceback' not in out.stderr


def test_resume_of_a_missing_session_and_reuse_of_a_full_one(tmp_path: Path) -> None:
    out = ehs('tune', '--twin', '--resume', str(tmp_path / 'none'))
    assert out.returncode == 2 and 'not a tuning session' in out.stderr
    ok = ehs('tune', '--twin', '--particles', '2', '--iterations', '2', '--duration', '0.2',
             '--session', str(tmp_path / 's'))
    assert ok.returncode == 0, ok.stderr
    again = ehs('tune', '--twin', '--session', str(tmp_path / 's'))
    assert again.returncode == 2 and 'use --resume' in again.stderr
