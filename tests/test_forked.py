"""Node processes forked from the warm server (ehs_episodes.forked): the executable's argv,
log file, exit code, signals and session, as subprocess.Popen gives them, and no node left
running when the process that started it is killed."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ehs_episodes import forked
from ehs_episodes.processes import executable, free_udp_port

pytestmark = pytest.mark.graph


def _device(tmp_path: Path, *args: str) -> list[str]:
    key = tmp_path / 'rig.key'
    key.write_bytes(os.urandom(24).hex().encode())
    key.chmod(0o600)
    return [executable('ehs_plant_sim', 'sim_device'), '--key-file', str(key), *args]


def _gone(pid: int) -> bool:
    """The process has exited (a zombie nobody reaped counts as gone)."""
    try:
        return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0] in 'ZX'
    except (FileNotFoundError, ProcessLookupError):
        return True


def test_a_forked_node_runs_its_executables_entry_with_its_argv_log_and_exit_code(
        tmp_path: Path) -> None:
    assert forked.available()
    log = tmp_path / 'device.log'
    bad = forked.ForkedProcess(_device(tmp_path, '--no-such-option'), dict(os.environ),
                               str(log))
    assert bad.wait(60) == 2 == bad.poll() == bad.returncode  # argparse's refusal
    assert 'sim_device: error: unrecognized arguments: --no-such-option' in log.read_text()
    with pytest.raises(ValueError, match='not a node executable'):
        forked.ForkedProcess(['/bin/true'], {}, str(log))


def test_an_entry_point_forked_with_stderr_apart_is_a_process_that_may_start_its_own(
        tmp_path: Path) -> None:
    """Any module's entry point (the tests fork the CLI so), stdout and stderr to their
    files, and not multiprocessing's daemon in the child: a forked CLI forks its graph's nodes
    and starts Dask workers, which a daemonic process may not."""
    out, err = tmp_path / 'out', tmp_path / 'err'
    p = forked.ForkedProcess(['probe', 'one'], {**os.environ, 'FORKED_PROBE': 'yes'},
                             str(out), entry='forked_probe:main', err_path=str(err))
    assert p.wait(60) == 3
    assert out.read_text() == 'argv probe one; FORKED_PROBE=yes; may fork nodes: True\n'
    assert err.read_text() == 'to stderr\n'


def test_a_forked_node_leads_its_own_session_and_dies_by_the_signal_sent(
        tmp_path: Path) -> None:
    p = forked.ForkedProcess(_device(tmp_path, '--bind', f'127.0.0.1:{free_udp_port()}'),
                             dict(os.environ), str(tmp_path / 'device.log'))
    try:
        deadline = time.monotonic() + 60.0
        while 'simulated device' not in (tmp_path / 'device.log').read_text():  # it runs
            assert p.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        with pytest.raises(subprocess.TimeoutExpired):
            p.wait(0.01)
        assert os.getsid(p.pid) == p.pid == os.getpgid(p.pid)  # the graph's killpg needs it
        p.send_signal(signal.SIGKILL)
        assert p.wait(30) == -signal.SIGKILL
    finally:
        p.kill()


def test_no_forked_node_outlives_the_process_that_started_it(tmp_path: Path) -> None:
    """A tuner killed with SIGKILL takes its graph with it (the server it forked from goes,
    and each node's parent-death signal follows)."""
    start = ('import os, sys, time; from ehs_episodes import forked; '
             'p = forked.ForkedProcess(sys.argv[1:-1], dict(os.environ), sys.argv[-1]); '
             'print(p.pid, flush=True); time.sleep(600)')
    parent = subprocess.Popen([sys.executable, '-c', start,
                               *_device(tmp_path, '--bind', f'127.0.0.1:{free_udp_port()}'),
                               str(tmp_path / 'device.log')], stdout=subprocess.PIPE)
    node = 0
    try:
        assert parent.stdout is not None
        node = int(parent.stdout.readline())
        deadline = time.monotonic() + 60.0
        while 'simulated device' not in (tmp_path / 'device.log').read_text():  # it runs
            assert not _gone(node) and time.monotonic() < deadline
            time.sleep(0.01)
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 30.0
        while not _gone(node):
            assert time.monotonic() < deadline, f'node {node} outlived its starter'
            time.sleep(0.01)
    finally:
        parent.kill()
        if node and not _gone(node):  # (the test failed: no process of it is left behind)
            os.kill(node, signal.SIGKILL)
