"""A Dask evaluator for tests that SIGKILLs the worker running one chosen candidate, in the
middle of that task, whatever the machine's speed: the task's first attempt announces its
process and waits to be killed; the attempt that retries it elsewhere runs normally."""
from __future__ import annotations

import functools
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

import cloudpickle

from ehs_pso_tuner.distributed import DaskEvaluator
from ehs_pso_tuner.session_settings import TuningSettings

STALLED = (1, 0)  # (iteration, particle) of the task whose worker is killed
STALL_LIMIT_S = 120.0  # a stalled task nobody killed fails instead of hanging the test


def _stalling(marker: str, task: Any, settings_json: dict, candidate: Any,
              session: str) -> Any:
    """The session's own task; the first attempt at :data:`STALLED` writes its pid to
    ``marker`` and waits there for its SIGKILL."""
    if (candidate.iteration, candidate.particle) == STALLED:
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            pass  # the retry
        else:
            os.write(fd, str(os.getpid()).encode())
            os.close(fd)
            threading.Event().wait(STALL_LIMIT_S)
            raise RuntimeError(f'the stalled task was not killed in {STALL_LIMIT_S:g} s')
    return task(settings_json, candidate, session)


class KillsOneMidTask(DaskEvaluator):
    """Set ``marker`` (a path of the test's) and clear ``killed`` before the session; after
    it, ``killed`` holds (pid, the tasks the scheduler had that worker running)."""

    marker = ''
    killed: list[tuple[int, list[str]]] = []

    def __init__(self, settings: TuningSettings) -> None:
        super().__init__(settings)
        cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers lack tests/
        self._task = functools.partial(_stalling, self.marker, self._task)

    def evaluate(self, candidates, session, done) -> None:
        if KillsOneMidTask.killed:
            super().evaluate(candidates, session, done)
            return
        finished = threading.Event()

        def kill_when_stalled() -> None:
            marker = Path(self.marker)
            while not (marker.exists() and marker.read_text()):
                if finished.wait(0.01):  # this iteration had no stalled task
                    return
            pid, keys = int(marker.read_text()), []
            try:  # what the scheduler has that worker running (the tests' evidence)
                worker = next(w for w, p in self.worker_pids().items() if p == pid)
                keys = list(self.client.processing()[worker])
            finally:  # the stalled task waits for this kill whatever the lookup did
                os.kill(pid, signal.SIGKILL)
                KillsOneMidTask.killed.append((pid, keys))
        killer = threading.Thread(target=kill_when_stalled, daemon=True)
        killer.start()
        try:
            super().evaluate(candidates, session, done)
        finally:
            finished.set()
            killer.join()
