"""A session's episodes on a Dask cluster: a local one of worker processes (``--workers N``)
or a running one (``--cluster ADDRESS``); twin episodes (one candidate's scenarios as one
batch a task) or graph episodes (each worker process runs a graph instance of its own, in a
ROS domain and namespace of its own, discovery on localhost).

Dask distributed, not Ray: it needs no daemon of its own (a scheduler and workers are plain
processes started by ``dask scheduler`` / ``dask worker`` or by :class:`LocalCluster`), it
retries the tasks of a worker that died on the others (``distributed.scheduler.allowed-failures``),
and it is pure Python on PyPI for Python 3.11 here. What travels: the session's settings
(JSON) and one candidate per task out, its :class:`Outcome` (fitness, status, scenario scores)
back; bags stay where the worker ran unless the session keeps them (``--twin-bags``, whose
directory must then be one that every worker sees; a graph episode always records its bag
there). Each evaluation is a function of the settings and the gains alone (common random
numbers), so the result equals the serial one however the tasks were spread, retried or
reordered.
"""
from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ehs_pso_tuner.session_log import Candidate, Outcome
from ehs_pso_tuner.session_settings import TuningSettings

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


# One graph instance per settings per worker process, started at its first task.
_GRAPHS: dict[str, Any] = {}
DOMAINS = 100  # a worker's ROS domain: the caller's + 1 + (its index mod this), mod 230
_WORKER_INDEX: list[int] = []  # this process's worker index, once its domain is set


def _worker_ros() -> str:
    """Give this worker process a ROS domain of its own (once: before rclpy starts here, and
    never again, since rclpy keeps the domain it started in) and return a namespace of its
    own for its next graph."""
    import os
    import zlib

    from distributed import get_worker

    from ehs_episodes.graph import init_ros
    if not _WORKER_INDEX:
        name = str(get_worker().name)
        index = int(name) if name.isdigit() else zlib.crc32(name.encode())
        base = int(os.environ.get('ROS_DOMAIN_ID', '0'))
        os.environ['ROS_DOMAIN_ID'] = str((base + 1 + index % DOMAINS) % 230)
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        init_ros()
        _WORKER_INDEX.append(index)
    # The pid in the namespace too: a worker restarted after a kill (same name, same domain)
    # does not meet the dead one's nodes, which discovery may list for a while; the count
    # keeps apart the graphs of two sessions served by one worker.
    return f'/dask{_WORKER_INDEX[0]}_{os.getpid()}_{len(_GRAPHS)}'


def graph_episode_on_worker(settings_json: dict[str, Any], candidate: Candidate,
                            session: str) -> Outcome:
    """One candidate on this worker's own graph instance (retried on a fresh instance when
    a node dies, as on the tuner's own machine)."""
    from ehs_pso_tuner.evaluators import GraphInstance
    key = json.dumps(settings_json, sort_keys=True)
    graph = _GRAPHS.get(key)
    if graph is None:
        graph = _GRAPHS[key] = GraphInstance(TuningSettings.from_json(settings_json),
                                             _worker_ros())
    return graph.run(candidate, Path(session))


def graphs_on_worker() -> tuple[str, list[str]]:
    """This worker process's ROS domain and the namespaces of its graph instances."""
    import os
    return os.environ.get('ROS_DOMAIN_ID', ''), [g.namespace for g in _GRAPHS.values()]


def stop_graphs_on_worker() -> int:
    """Stop every graph instance of this worker process; how many there were."""
    n = len(_GRAPHS)
    for graph in _GRAPHS.values():
        graph.stop()
    _GRAPHS.clear()
    return n


class DaskEvaluator:
    """A session's candidates as Dask tasks (twin or graph episodes, as the settings' backend
    says); ``done`` is called as each one finishes."""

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
        self._task = graph_episode_on_worker if settings.backend.kind == 'graph' else \
            evaluate_on_worker

    def worker_pids(self) -> dict[str, int]:
        """Worker address -> process id (a test kills one)."""
        import os
        return dict(self.client.run(os.getpid))

    def evaluate(self, candidates: list[Candidate], session: Path,
                 done: Callable[[Candidate, Outcome], None]) -> None:
        """Submit every candidate; report each as it completes (in any order)."""
        from distributed import as_completed
        futures = {self.client.submit(self._task, self._settings, c, str(session),
                                      pure=False): c for c in candidates}
        for future in as_completed(futures):
            done(futures[future], future.result())

    def close(self) -> None:
        """Stop the workers' graphs (if any), disconnect; a local cluster is shut down with
        its workers."""
        if self._task is graph_episode_on_worker:
            import contextlib
            with contextlib.suppress(Exception):  # a worker gone already took its graph along
                self.client.run(stop_graphs_on_worker)
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()
