"""Where a session's episodes run: in the twin, or on one or more graph instances."""
from __future__ import annotations

import dataclasses
import shutil
import time
from collections.abc import Callable
from pathlib import Path

from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.graph import EpisodeRunner
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.processes import GraphError, GraphProcesses
from ehs_episodes.twin_batch import BatchEpisode, run_twin_batch
from ehs_pso_tuner.screening import Screen
from ehs_pso_tuner.session import Scored, fitness_of
from ehs_pso_tuner.session_log import Candidate, Outcome, OutcomeKind, ScenarioScore
from ehs_pso_tuner.session_settings import TuningSettings

MAX_RETRIES = 2  # fresh graph instances tried for one episode before it gets the penalty


class TwinEvaluator:
    """Episodes in-process (same core code, no DDS), every candidate of a call (over every
    scenario, in a robust session: :mod:`ehs_pso_tuner.robust`) in one batch of the compiled
    twin (:mod:`ehs_episodes.twin_batch`, equal to the per-sample twin to the last bit); bags
    only if asked for."""

    def __init__(self, settings: TuningSettings) -> None:
        self.settings = settings
        # What the graph's nodes would hold:
        self.records = GraphRecords.for_graph(settings.backend.graph)
        robust = settings.robust
        self.scenarios = [(sc, sc.records(self.records)) for sc in robust.scenarios(
            self.records, settings.episode.seed, settings.episode.reference)] \
            if robust.active else []

    def _episodes(self, c: Candidate) -> list[tuple[str, BatchEpisode]]:
        """(bag name, episode) of each of the candidate's scenarios (one if not robust)."""
        spec = self.settings.spec(Gains(*c.gains))
        if not self.scenarios:
            return [(c.bag_name, BatchEpisode(spec, self.records))]
        return [(f'{c.bag_name}_s{sc.index}',
                 BatchEpisode(dataclasses.replace(spec, seed=sc.seed, reference=sc.reference),
                              records)) for sc, records in self.scenarios]

    def _scored(self, data: EpisodeData, spec: EpisodeSpec, session: Path,
                bag_name: str) -> tuple[Scored, str]:
        bag = ''
        if self.settings.backend.twin_bags:
            from ehs_episodes.bag_io import read_episode
            from ehs_episodes.twin_bag import write_twin_bag
            path = session / bag_name
            shutil.rmtree(path, ignore_errors=True)
            write_twin_bag(data, path, spec)
            data, bag = read_episode(path), bag_name
        return fitness_of(data, self.settings), bag

    def evaluate(self, candidates: list[Candidate], session: Path,
                 done: Callable[[Candidate, Outcome], None]) -> None:
        """Run the candidates in one batch; ``done`` for each, in order (the wall time of
        each is its share of the batch's)."""
        if not candidates:
            return
        t0 = time.perf_counter()
        plan = [self._episodes(c) for c in candidates]
        results = iter(run_twin_batch([e for episodes in plan for _, e in episodes]))
        wall = (time.perf_counter() - t0) / len(candidates)
        for c, episodes in zip(candidates, plan, strict=True):
            scored = [(*self._scored(next(results), e.spec, session, name), i)
                      for i, (name, e) in enumerate(episodes)]
            if not self.scenarios:
                ((f, status, kind), bag, _) = scored[0]
                done(c, Outcome(f, status, bag, wall, kind))
                continue
            scores = [ScenarioScore(self.scenarios[i][0].index, f, status, bag,
                                    kind is not OutcomeKind.SCORED)
                      for (f, status, kind), bag, i in scored]
            failed = [s for s in scores if s.failed]
            status = 'ok' if not failed else (f'penalty: {len(failed)} of {len(scores)} '
                                              f'scenarios, first {failed[0].status}')
            fitness = self.settings.robust.aggregate([s.fitness for s in scores],
                                                     [s.failed for s in scores],
                                                     self.settings.penalty)
            done(c, Outcome(fitness, status, '', wall,
                            OutcomeKind.PENALTY if failed else OutcomeKind.SCORED,
                            tuple(scores)))

    def close(self) -> None:
        """Nothing to stop."""


class GraphInstance:
    """One graph instance under its own namespace, restartable (the tuner's own, or one per
    Dask worker process: :mod:`ehs_pso_tuner.distributed`)."""

    def __init__(self, settings: TuningSettings, namespace: str) -> None:
        self.settings = settings
        self.namespace = namespace
        self.procs: GraphProcesses | None = None
        self.runner: EpisodeRunner | None = None
        self.restarts = 0

    def start(self) -> None:
        graph = self.settings.backend.graph
        self.procs = GraphProcesses(self.namespace, graph)
        self.procs.start(self.settings.episode)
        # A simulated rig's latched fault is cleared for the next episode; a real one's is not.
        self.runner = EpisodeRunner(self.procs, self.namespace, clear_faults=not graph.device)
        self.runner.wait_ready(120.0)

    def stop(self) -> None:
        if self.runner is not None:
            self.runner.close()
        if self.procs is not None:
            self.procs.stop()
        self.runner = self.procs = None

    def restart(self) -> None:
        self.stop()
        self.restarts += 1
        self.start()

    def run(self, c: Candidate, session: Path) -> Outcome:
        """One episode, retried on a fresh instance when a node dies or falls silent."""
        spec = self.settings.spec(Gains(*c.gains))
        path = session / c.bag_name
        reason = ''
        for attempt in range(1 + MAX_RETRIES):
            shutil.rmtree(path, ignore_errors=True)
            t0 = time.perf_counter()
            try:
                if self.runner is None:
                    self.start()
                assert self.runner is not None
                res = self.runner.run_episode(spec, path)
            except GraphError as exc:
                reason = str(exc)
                if exc.fault_latched:
                    # A real rig's safety fault is for an operator to clear; restarting the
                    # bridge would drop the latch. Stop: the session resumes from its log.
                    raise
                if exc.end is not None and exc.end.candidate_caused:
                    # The gains did it (stroke, a safety limit, a safe hold): a result, scored
                    # once; a retry would repeat the risk on a real rig.
                    return Outcome(self.settings.penalty,
                                   f'penalty: {exc.end.name.lower()}: {reason}', c.bag_name,
                                   time.perf_counter() - t0, OutcomeKind.PENALTY)
                if self.settings.backend.graph.device:
                    # A real rig's loop failed (a watchdog, a node): not the candidate's doing,
                    # and not to be tried again unattended. The session resumes from its log.
                    raise
                if attempt < MAX_RETRIES:
                    self.restart()
                continue
            f, status, kind = fitness_of(res.data, self.settings)
            return Outcome(f, status, c.bag_name, time.perf_counter() - t0, kind)
        return Outcome(self.settings.penalty, f'penalty: failed on {1 + MAX_RETRIES} graph '
                       f'instances: {reason.splitlines()[0] if reason else "?"}', '', 0.0,
                       OutcomeKind.GRAPH_FAILED)


class GraphEvaluator:
    """Episodes over the real ROS graph, one instance on this machine (several instances in
    parallel go through Dask workers: :class:`~ehs_pso_tuner.distributed.DaskEvaluator`)."""

    def __init__(self, settings: TuningSettings) -> None:
        if settings.backend.distributed:
            raise ValueError('graph episodes on several workers go through DaskEvaluator')
        self.settings = settings
        self.screen = Screen(settings) if settings.backend.screen_params else None
        self.graph = GraphInstance(settings, '/tune0')
        self.graph.start()

    def evaluate(self, candidates: list[Candidate], session: Path,
                 done: Callable[[Candidate, Outcome], None]) -> None:
        """Run the candidates one after the other; ``done`` for each. With a screen, a
        candidate the identified twin predicts to trip never reaches the rig."""
        for c in candidates:
            t0 = time.perf_counter()
            why = self.screen.reason(Gains(*c.gains)) if self.screen is not None else ''
            if why:
                done(c, Outcome(self.settings.penalty, f'penalty: screened: {why}', '',
                                time.perf_counter() - t0, OutcomeKind.SCREENED))
            else:
                done(c, self.graph.run(c, session))

    def close(self) -> None:
        """Stop the instance."""
        self.graph.stop()
