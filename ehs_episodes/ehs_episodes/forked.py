"""Node processes forked from a warm server instead of started from nothing.

A node process started with ``subprocess.Popen`` spends 0.6-1.0 s of CPU importing numpy,
numba, rclpy and its own modules before its ``main`` runs, and a graph is four of them. Here
the standard library's forkserver (:mod:`multiprocessing`; one per process that starts
graphs, started on its first node) imports every node module once, and each node is a fork of
it that calls its console script's entry point with its own argv, environment and log file:
the same code, the same ``main``, the same exit codes, without the imports.

The forkserver imports and never runs anything: no rclpy context, no DDS participant and no
numba thread pool exists before a fork, so each node makes its own. Not used (the nodes are
started as their executables) when ``EHS_FORKSERVER=0``, when coverage measures the
processes (``COVERAGE_PROCESS_START``: a fork runs no start-up hook), and in a daemonic
process of multiprocessing (a Dask worker).

:class:`ForkedProcess` is the part of ``subprocess.Popen`` the graph uses (``pid``,
``returncode``, ``poll``, ``wait``, ``send_signal``, ``kill``). No rclpy.
"""
from __future__ import annotations

import ctypes
import importlib
import multiprocessing
import os
import signal
import subprocess
import sys
from functools import cache
from importlib.metadata import entry_points
from multiprocessing import forkserver
from multiprocessing.context import ForkServerContext
from typing import Any

_PR_SET_PDEATHSIG = 1


def available() -> bool:
    """Whether nodes are forked from the server (else started as executables)."""
    # (multiprocessing lets no daemonic process of its own, such as a Dask worker, start
    # processes through it: those start the executables)
    return (os.environ.get('EHS_FORKSERVER', '1') != '0'
            and not os.environ.get('COVERAGE_PROCESS_START')
            and sys.platform == 'linux' and not multiprocessing.current_process().daemon)


@cache
def node_entry_points() -> dict[str, str]:
    """{executable name: 'module:function'} of every node console script of the project."""
    return {e.name: e.value for e in entry_points(group='console_scripts')
            if e.module.startswith('ehs_') and e.module != 'ehs_app.cli'}


_extra_preload: list[str] = []


def preload(*modules: str) -> None:
    """Have the server import ``modules`` too (before its first fork: an upper layer's entry
    point to fork, say the CLI for the tests). RuntimeError once the server is set up."""
    if _context.cache_info().currsize:
        raise RuntimeError('the forkserver is already set up: preload before the first fork')
    _extra_preload.extend(modules)


@cache
def _context() -> ForkServerContext:
    ctx = multiprocessing.get_context('forkserver')
    assert isinstance(ctx, ForkServerContext)
    ctx.set_forkserver_preload(sorted({v.partition(':')[0]
                                       for v in node_entry_points().values()}
                                      | set(_extra_preload)))
    return ctx


def die_with_parent() -> None:
    """SIGKILL to this process when the one that started it dies (Linux's parent-death
    signal): a tuner killed with SIGKILL must not leave its graph running, or a resumed
    session would find a second plant on its topics."""
    ctypes.CDLL('libc.so.6', use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)


def _run(entry: str, argv: list[str], env: dict[str, str], log_path: str,
         err_path: str | None) -> None:
    """In the fork: what ``Popen(argv, env=env, stdout=log, stderr=err or STDOUT,
    start_new_session=True)`` of the console script would do, then its entry point."""
    server_pid = os.getppid()
    os.setsid()
    # SIGKILL when the server dies, which it does when the process that started the graph
    # does: the server exits once no process holds its "alive" pipe. Each fork is handed
    # that pipe too (to start processes of its own; a node starts none), which would keep
    # the server, and so this node, alive after a tuner killed with SIGKILL: closed here.
    # (multiprocessing keeps it in a private field: no public way to decline it.)
    server: Any = vars(forkserver)['_forkserver']
    if server._forkserver_alive_fd is not None:
        os.close(server._forkserver_alive_fd)
        server._forkserver_alive_fd = None
    die_with_parent()
    # A process on its own now, as an executable started by Popen is: one that starts
    # processes of its own (a forked CLI's graph, its Dask workers) may, which multiprocessing
    # refuses a daemonic one. (The parent's handle stays daemonic: ended at its exit.)
    multiprocessing.current_process().daemon = False
    if os.getppid() != server_pid:  # the server was gone before the line above
        os._exit(1)
    os.environ.clear()
    os.environ.update(env)
    for path, targets in ((log_path, (1,) if err_path else (1, 2)), (err_path, (2,))):
        if path:
            fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            for target in targets:
                os.dup2(fd, target)
            os.close(fd)
    sys.argv = list(argv)
    module, _, name = entry.partition(':')
    sys.exit(getattr(importlib.import_module(module), name)())


class ForkedProcess:
    """A node process forked from the server, seen as a ``subprocess.Popen``."""

    def __init__(self, argv: list[str], env: dict[str, str], log_path: str, *,
                 entry: str | None = None, err_path: str | None = None) -> None:
        """``argv[0]``'s entry point (a node executable's; or ``entry``, 'module:function',
        a module :func:`preload` named), its output to ``log_path`` (stderr to ``err_path``
        if given)."""
        exe = os.path.basename(argv[0])
        entry = entry or node_entry_points().get(exe)
        if entry is None:
            raise ValueError(f'{exe} is not a node executable of this project')
        self.args = argv
        for path in (log_path, err_path):
            if path:
                open(path, 'ab').close()  # there from the start, as a Popen's log file is
        self._proc = _context().Process(target=_run,
                                        args=(entry, argv, env, log_path, err_path),
                                        name=exe, daemon=True)
        self._proc.start()
        assert self._proc.pid is not None
        self.pid: int = self._proc.pid

    @property
    def returncode(self) -> int | None:
        """The exit code (minus the signal that ended it), None while it runs."""
        return self._proc.exitcode

    def poll(self) -> int | None:
        """:attr:`returncode`, without waiting."""
        return self._proc.exitcode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the end; ``subprocess.TimeoutExpired`` after ``timeout`` [s]."""
        self._proc.join(timeout)
        code = self._proc.exitcode
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return code

    def send_signal(self, sig: int) -> None:
        """Signal the process, if it still runs."""
        if self._proc.exitcode is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        """SIGKILL."""
        self.send_signal(signal.SIGKILL)
