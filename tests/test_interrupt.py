"""Ctrl-C (SIGINT to the process group, as a terminal sends it) and SIGTERM on running
commands: one line, the shell's exit status, and no node process left behind."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ehs_pso_tuner.session_log import read_log


def _node_processes(domain: str) -> list[int]:
    """Pids of project executables (lib/ehs_*) running in ROS domain ``domain``."""
    out = []
    for proc in Path('/proc').iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / 'cmdline').read_bytes()
            env = (proc / 'environ').read_bytes().split(b'\0')
        except OSError:
            continue
        if b'/lib/ehs_' in cmd and f'ROS_DOMAIN_ID={domain}'.encode() in env:
            out.append(int(proc.name))
    return out


def _start(tmp_path: Path, *args: str) -> tuple[subprocess.Popen, dict[str, str], Path]:
    domain = str((int(os.environ['ROS_DOMAIN_ID']) + 31) % 90 + 10)
    env = {**os.environ, 'ROS_DOMAIN_ID': domain}
    log = tmp_path / 'out.log'
    proc = subprocess.Popen([sys.executable, '-m', 'ehs_app.cli', *args], env=env,
                            stdout=log.open('wb'), stderr=subprocess.STDOUT,
                            start_new_session=True)  # its own group, as a shell job
    return proc, env, log


def _wait(cond, proc: subprocess.Popen, log: Path, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert proc.poll() is None, log.read_text()
        if time.monotonic() > deadline:
            pytest.fail('timed out: ' + log.read_text())
        time.sleep(0.02)


def _end(proc: subprocess.Popen, env: dict[str, str], log: Path, signum: int) -> str:
    os.killpg(proc.pid, signum)
    try:
        code = proc.wait(60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = log.read_text()
    assert code == 128 + signum, text
    assert 'Traceback' not in text and 'ExternalShutdownException' not in text, text
    assert not _node_processes(env['ROS_DOMAIN_ID']), 'node processes were left running'
    return text


def test_ctrl_c_on_a_graph_session_says_how_to_resume(tmp_path: Path) -> None:
    session = tmp_path / 'session'
    proc, env, log = _start(tmp_path, 'tune', '--particles', '2', '--iterations', '5',
                            '--duration', '0.3', '--session', str(session))
    try:
        _wait(lambda: len(read_log(session)) >= 1, proc, log)
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    text = _end(proc, env, log, signal.SIGINT)
    lines = [line for line in text.splitlines() if line.startswith('interrupted')]
    assert len(lines) == 1 and f'./ehs tune --resume {session}' in lines[0], text


def test_sigterm_on_a_graph_episode_stops_its_graph(tmp_path: Path) -> None:
    proc, env, log = _start(tmp_path, 'episode', '--duration', '60', '--bag',
                            str(tmp_path / 'bag'))
    try:
        _wait(lambda: (tmp_path / 'bag').exists(), proc, log)  # recording: the loop runs
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    text = _end(proc, env, log, signal.SIGTERM)
    assert sum(line.startswith('interrupted (SIGTERM)') for line in text.splitlines()) == 1
