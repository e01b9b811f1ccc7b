"""``./ehs ARGS`` as a process of its own, as a user starts it, forked from the warm server.

A new ``python -m ehs_app.cli`` spends 1.2-1.7 s importing numpy, numba, rclpy and the project
before it parses its arguments (more on a loaded machine), and the suite starts dozens. Here
the process is a fork of the server that already imported them (:mod:`ehs_episodes.forked`,
the graph's nodes' way): its own pid, session, environment and exit code, stdout and stderr
to files, the same ``main``. Where the server is not used (``EHS_FORKSERVER=0``, coverage), it
is the interpreter started afresh.
"""
from __future__ import annotations

import contextlib
import importlib.util
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from ehs_episodes import forked

CLI = [sys.executable, '-m', 'ehs_app.cli']
ENTRY = 'ehs_app.cli:main'
MAIN = str(importlib.util.find_spec('ehs_app.cli.__main__').origin)  # type: ignore[union-attr]


def start(args: list[str], out_path: Path, err_path: Path | None = None,
          env: dict[str, str] | None = None) -> forked.ForkedProcess | subprocess.Popen[bytes]:
    """``./ehs ARGS`` started, its stdout to ``out_path`` (stderr too, unless ``err_path``),
    in a session of its own."""
    argv = [*CLI, *args]
    env = dict(os.environ if env is None else env)
    if forked.available():  # (sys.argv as `python -m` sets it: the module's path first)
        return forked.ForkedProcess([MAIN, *args], env, str(out_path), entry=ENTRY,
                                    err_path=str(err_path) if err_path else None)
    with contextlib.ExitStack() as files:
        out = files.enter_context(open(out_path, 'ab'))
        err = files.enter_context(open(err_path, 'ab')) if err_path else subprocess.STDOUT
        return subprocess.Popen(argv, env=env, stdout=out, stderr=err, start_new_session=True)


def run(*args: str, env: dict[str, str] | None = None,
        timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """``./ehs ARGS`` to its end: its exit code, stdout and stderr, as ``subprocess.run(...,
    capture_output=True, text=True)`` gives them; killed after ``timeout`` [s]
    (``subprocess.TimeoutExpired``)."""
    with tempfile.TemporaryDirectory(prefix='ehs-cli-') as d:
        out, err = Path(d) / 'stdout', Path(d) / 'stderr'
        proc = start(list(args), out, err, env)
        try:
            code = proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(30)
            raise
        return subprocess.CompletedProcess([*CLI, *args], code, out.read_text(),
                                           err.read_text())
