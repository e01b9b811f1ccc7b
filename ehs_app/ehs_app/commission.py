"""From a rig's first recording to confirmed gains: excite, identify, tune in the twin, confirm.

Every stage leaves a file a user can open and re-run by hand: the excitation's bag
(``./ehs excite``), the identified ``ros__parameters`` file and its figure (``./ehs
identify``), a tuning session on the twin of the identified model (``./ehs tune --twin
--params``), and the confirmation episodes on the rig with their bags; ``commission.md`` puts
the fit, the tuning and the confirmation side by side. ``commission.json`` records the settings
and each finished stage, so a run stopped anywhere resumes where it stopped (the tuning stage
resumes its session exactly).
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ehs_app.commission_settings import CommissionSettings
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_episodes.node_parameters import GraphRecords
from ehs_identification.excitation import check_reference, excitation_spec, rehearse

__all__ = ['STATE_FILE', 'STAGES', 'CommissionError', 'CommissionSettings', 'commission']

STATE_FILE = 'commission.json'
STAGES = ('excite', 'identify', 'tune', 'confirm')


class CommissionError(RuntimeError):
    """A stage cannot go on (the rig failed an episode, the state file disagrees)."""


Say = Callable[[str], None]


def _state(out: Path) -> dict[str, Any]:
    path = out / STATE_FILE
    return json.loads(path.read_text()) if path.exists() else {}


def _save(out: Path, state: dict[str, Any]) -> None:
    tmp = out / (STATE_FILE + '.tmp')
    tmp.write_text(json.dumps(state, indent=2))
    tmp.replace(out / STATE_FILE)


def _episode_on_rig(spec: EpisodeSpec, bag: Path, graph: GraphOptions,
                    namespace: str) -> EpisodeData:
    """One episode on the rig's graph, read back from its bag (raises CommissionError)."""
    from ehs_episodes.graph import init_ros, run_graph_episode
    from ehs_episodes.processes import GraphError
    init_ros()
    if bag.exists():  # a stage interrupted mid-episode: run it again from the start
        import shutil
        shutil.rmtree(bag)
    try:
        res = run_graph_episode(spec, bag, namespace=namespace, options=graph)
    except GraphError as exc:
        raise CommissionError(f'the rig failed {bag.name}: {exc}') from None
    return res.data


def commission(out: Path, settings: CommissionSettings | None = None,
               say: Say = lambda m: print(m, file=sys.stderr, flush=True)) -> dict[str, Any]:
    """Run (or resume) every stage into ``out``; returns the state (also in commission.json).

    ``settings`` None resumes ``out`` with its stored settings; given for an ``out`` that has
    a state, they must equal the stored ones.
    """
    out.mkdir(parents=True, exist_ok=True)
    state = _state(out)
    if state:
        stored = CommissionSettings.from_json(state['settings'])
        if settings is not None and settings != stored:
            raise CommissionError(f'{out} holds a commissioning run with other settings: '
                                  'resume it without options, or choose a new --out')
        settings = stored
        say(f'resuming {out}: done {", ".join(state["done"]) or "nothing yet"}')
    elif settings is None:
        raise CommissionError(f'{out} holds no commissioning run to resume')
    else:
        state = {'settings': settings.to_json(), 'done': {}}
        _save(out, state)
    done: dict[str, Any] = state['done']
    for i, stage in enumerate(STAGES, 1):
        if stage in done:
            continue
        say(f'[{i}/{len(STAGES)}] {stage} ...')
        t0 = time.monotonic()
        done[stage] = _STAGE_FUNCS[stage](out, settings, done, say)
        done[stage]['wall_s'] = round(time.monotonic() - t0, 2)
        _save(out, state)
        say(f'[{i}/{len(STAGES)}] {stage} done in {done[stage]["wall_s"]:.1f} s')
    from ehs_app.commission_report import write_report
    state['report'] = str(write_report(out, settings, done))
    _save(out, state)
    return state


def _excite(out: Path, s: CommissionSettings, _done: dict[str, Any], say: Say) -> dict[str, Any]:
    spec = dataclasses.replace(excitation_spec(s.excitation, s.excitation_s),
                               period_s=s.episode.period_s)
    nodes = GraphRecords.for_graph(dataclasses.replace(s.graph, device_params_file=''))
    check_reference(spec, nodes.safety)
    rehearse(spec, nodes)  # on the model the nodes hold: the rig itself is unknown
    say(f'  rehearsed {spec.reference} for {spec.duration_s:g} s in the twin: inside the limits')
    bag = out / 'excite'
    data = _episode_on_rig(spec, bag, s.graph, s.namespace)
    return {'bag': str(bag), 'samples': len(data), 'reference': spec.reference}


def _identify(out: Path, s: CommissionSettings, done: dict[str, Any],
              say: Say) -> dict[str, Any]:
    from ehs_identification.run import identify_bags
    run = identify_bags([done['excite']['bag']], out / 'identified.yaml', s.structure,
                        s.graph.params_file, s.free_names(), progress=lambda m: say('  ' + m))
    res = run.result
    for e in res.estimates:
        say(f'  {e.name}: {e.value:.5g} [{e.low:.5g}, {e.high:.5g}] (start {e.start:.5g})')
    for note in res.notes:
        say(f'  note: {note}')
    return {'params': str(run.params), 'figure': str(run.figure), 'nrmse': res.nrmse,
            'notes': list(res.notes), 'delay_samples': res.delay_samples,
            'fit_wall_s': round(res.wall_s, 2),
            'estimates': [dataclasses.asdict(e) for e in res.estimates]}


def _twin_graph(s: CommissionSettings, params: str) -> GraphOptions:
    """The twin of the identified model (its file holds the structure's profile)."""
    return GraphOptions(params_file=params, plant=s.structure)


def _tune(out: Path, s: CommissionSettings, done: dict[str, Any], say: Say) -> dict[str, Any]:
    from ehs_pso_tuner.evaluators import TwinEvaluator
    from ehs_pso_tuner.session import run_session
    from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings
    session = out / 'tuning'
    settings = TuningSettings(episode=s.episode, pso=s.pso, backend=BackendOptions(
        kind='twin', graph=_twin_graph(s, done['identify']['params'])))
    last = {'t': 0.0}

    def progress(it: int, its: int, best: float, _new: int, _wall: float) -> None:
        if time.monotonic() - last['t'] > 5.0 or it >= its:
            last['t'] = time.monotonic()
            say(f'  iteration {it}/{its}: best ITAE {best:.4g}')

    r = run_session(session, settings, TwinEvaluator, resume=session.exists(),
                    progress=progress)
    return {'session': str(session), 'best_gains': list(r.best_gains),
            'best_fitness': r.best_fitness, 'evaluations': r.evaluations}


def _rig_graph(out: Path, s: CommissionSettings, identified: str) -> GraphOptions:
    """The rig's graph with the identified model in its observer and controller (the rig's
    plant, real or a stand-in, keeps its own values): the user's file, then the model."""
    from ehs_common.parameter_files import dump_sections, read_parameter_file
    from ehs_identification.parameter_out import model_sections
    base = read_parameter_file(s.graph.params_file) if s.graph.params_file else []
    path = out / 'rig_params.yaml'
    path.write_text(dump_sections([*base, *model_sections(read_parameter_file(identified))]))
    return dataclasses.replace(s.graph, params_file=str(path))


def _confirm(out: Path, s: CommissionSettings, done: dict[str, Any],
             say: Say) -> dict[str, Any]:
    from ehs_episodes.twin import run_twin
    best = Gains(*done['tune']['best_gains'])
    rig_graph = _rig_graph(out, s, done['identify']['params'])
    model = GraphRecords.for_graph(_twin_graph(s, done['identify']['params']))
    rows = {}
    for name, gains in (('tuned', best), ('default', s.episode.gains)):
        spec = dataclasses.replace(s.episode, gains=gains)
        twin = run_twin(spec, model)
        mt = twin.metrics()
        row: dict[str, Any] = {'gains': [gains.k1, gains.k2, gains.k3],
                               'bag': str(out / f'confirm-{name}'), 'twin': mt.as_dict()}
        try:
            rig = _episode_on_rig(spec, out / f'confirm-{name}', rig_graph, s.namespace)
        except CommissionError as exc:  # a safety trip on the rig is a finding, not a crash
            row.update(rig={}, rig_end='FAILED', reason=str(exc))
            say(f'  {name} gains {gains.k1:g}, {gains.k2:g}, {gains.k3:g}: FAILED on the rig '
                f'({exc}); the twin predicted ITAE {mt.itae_n_s2:.4g}')
        else:
            mr = rig.metrics()
            row.update(rig=mr.as_dict(), rig_end=rig.end.name)
            say(f'  {name} gains {gains.k1:g}, {gains.k2:g}, {gains.k3:g}: ITAE on the rig '
                f'{mr.itae_n_s2:.4g}, predicted by the twin {mt.itae_n_s2:.4g}')
        rows[name] = row
    return rows


_STAGE_FUNCS: dict[str, Callable[[Path, CommissionSettings, dict[str, Any], Say],
                                 dict[str, Any]]] = {
    'excite': _excite, 'identify': _identify, 'tune': _tune, 'confirm': _confirm}
