"""Twin episodes on a Dask cluster: a local one of worker processes (``--workers N``) or a
running one (``--cluster ADDRESS``).

Dask distributed, not Ray: it needs no daemon of its own (a scheduler and workers are plain
processes started by ``dask scheduler`` / ``dask worker`` or by :class:`LocalCluster`), it
retries the tasks of a worker that died on the others (``distributed.scheduler.allowed-failures``),
and it is pure Python on PyPI for Python 3.11 here. What travels: the session's settings
(JSON) and one candidate per task out, its :class:`Outcome` (fitness, status, scenario scores)
back; bags stay where the worker ran unless the session keeps them (``--twin-bags``, whose
directory must then be one that every worker sees). Each evaluation is a function of the
settings and the gains alone (common random numbers), so the result equals the serial one
however the tasks were spread, retried or reordered.
"""
from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ehs_pso_tuner.session import Candidate, Outcome, TuningSettings

# One evaluator per settings per worker process: records are built once, not per task.
_EVALUATORS: dict[str, Any] = {}


def evaluate_on_worker(settings_json: dict[str, Any], candidate: Candidate,
                       session: str) -> Outcome:
    """One candidate in the twin, on whichever worker runs this task."""
    from ehs_pso_tuner.evaluators import TwinEvaluator
    key = json.dumps(settings_json, sort_keys=True)
    evaluator = _EVALUATORS.get(key)
    if evaluator is None:
        import numba
        numba.set_num_threads(1)  # one core per worker process: the workers share the machine
        evaluator = _EVALUATORS[key] = TwinEvaluator(TuningSettings.from_json(settings_json))
    out: list[Outcome] = []
    evaluator.evaluate([candidate], Path(session), lambda _c, o: out.append(o))
    return out[0]


class DaskEvaluator:
    """A session's twin candidates as Dask tasks; ``done`` is called as each one finishes."""

    def __init__(self, settings: TuningSettings) -> None:
        import dask
        from distributed import Client, LocalCluster
        b = settings.backend
        self._cluster = None
        if b.cluster:
            self.client = Client(b.cluster, timeout=30)
        else:
            # Workers forked from a fresh server process (not from this one, whose DDS and
            # numba threads a fork would copy mid-lock); scheduler and workers on loopback
            # only, no dashboard.
            with dask.config.set({'distributed.worker.multiprocessing-method': 'forkserver'}):
                self._cluster = LocalCluster(
                    n_workers=b.workers, threads_per_worker=1, processes=True,
                    host='127.0.0.1', dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self._cluster)
        self._settings = settings.to_json()

    def worker_pids(self) -> dict[str, int]:
        """Worker address -> process id (a test kills one)."""
        import os
        return dict(self.client.run(os.getpid))

    def evaluate(self, candidates: list[Candidate], session: Path,
                 done: Callable[[Candidate, Outcome], None]) -> None:
        """Submit every candidate; report each as it completes (in any order)."""
        from distributed import as_completed
        futures = {self.client.submit(evaluate_on_worker, self._settings, c, str(session),
                                      pure=False): c for c in candidates}
        for future in as_completed(futures):
            done(futures[future], future.result())

    def close(self) -> None:
        """Disconnect; a local cluster is shut down with its workers."""
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()
