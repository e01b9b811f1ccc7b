"""A twin session over a local Dask cluster of two worker processes: the result of the serial
session, and still so when a worker is killed in the middle of a task. No ROS graph."""
from __future__ import annotations

from pathlib import Path

import pytest
from dask_kill import KillsOneMidTask

from ehs_episodes.episode import EpisodeSpec
from ehs_pso_tuner.distributed import DaskEvaluator
from ehs_pso_tuner.evaluators import TwinEvaluator
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.robust import RobustSettings
from ehs_pso_tuner.session import run_session
from ehs_pso_tuner.session_log import read_log
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings

SERIAL = TuningSettings(episode=EpisodeSpec(duration_s=1.0, mode='kalman'),
                        pso=PsoSettings(particles=5, iterations=3, seed=6),
                        backend=BackendOptions(kind='twin'),
                        robust=RobustSettings(rule='mean', seeds=(0, 1)))
CLUSTER = TuningSettings(episode=SERIAL.episode, pso=SERIAL.pso, robust=SERIAL.robust,
                         backend=BackendOptions(kind='twin', workers=2))


def by_candidate(session: Path) -> dict[tuple[int, int], tuple[list[float], float, list]]:
    return {(e.iteration, e.particle): (e.gains, e.fitness, e.scenarios)
            for e in read_log(session)}


@pytest.fixture(scope='module')
def serial(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp('serial') / 'session'
    run_session(path, SERIAL, TwinEvaluator)
    return path


def test_two_local_workers_give_the_serial_result_even_when_one_is_killed(
        serial: Path, tmp_path: Path) -> None:
    whole = run_session(tmp_path / 'cluster', CLUSTER, DaskEvaluator)
    reference = run_session(serial, SERIAL, TwinEvaluator, resume=True)  # already complete
    assert by_candidate(tmp_path / 'cluster') == by_candidate(serial)
    assert (whole.best_gains, whole.best_fitness) == (reference.best_gains,
                                                      reference.best_fitness)
    KillsOneMidTask.marker, KillsOneMidTask.killed = str(tmp_path / 'stalled.pid'), []
    killed = run_session(tmp_path / 'killed', CLUSTER, KillsOneMidTask)
    assert KillsOneMidTask.killed, 'the task meant to stall never started'
    pid, keys = KillsOneMidTask.killed[0]
    assert keys  # it was in the middle of a task
    assert by_candidate(tmp_path / 'killed') == by_candidate(serial)
    assert (killed.best_gains, killed.best_fitness) == (reference.best_gains,
                                                        reference.best_fitness)
