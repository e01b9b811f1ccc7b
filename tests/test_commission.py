"""Commissioning a rig nobody tuned for, through the graph: excite, identify, tune in the
twin, confirm on the rig; resumed after a stage is lost; the transfer of the gains."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from ehs_app.commission import STATE_FILE, CommissionSettings, commission
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_pso_tuner.evaluators import TwinEvaluator
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.session import BackendOptions, TuningSettings, run_session

pytestmark = pytest.mark.graph

# A stand-in rig: the rig plant with the three values this run frees moved from Table 1's
# (the others as the nodes assume), so that the fit's structure is the rig's.
HIDDEN = {'bulk_modulus_pa': 1.15e9, 'valve_flow_gain_m3_per_s_v': 4.4e-6,
          'spool_natural_frequency_hz': 72.0}


def test_commissioning_a_stand_in_rig(ros, tmp_path: Path) -> None:
    hidden = tmp_path / 'hidden.yaml'
    hidden.write_text('/**/plant_sim:\n  ros__parameters:\n' + ''.join(
        f'    {k}: {v!r}\n' for k, v in HIDDEN.items()))
    graph = GraphOptions(plant='rig', device_params_file=str(hidden))
    pso = PsoSettings(particles=4, iterations=4, seed=1)
    settings = CommissionSettings(graph=graph, excitation_s=4.0, free=tuple(HIDDEN),
                                  episode=EpisodeSpec(mode='measured', duration_s=1.5,
                                                      derivative_cutoff_hz=50.0), pso=pso)
    out = tmp_path / 'run'
    lines: list[str] = []
    state = commission(out, settings, say=lines.append)
    done = state['done']
    assert list(done) == ['excite', 'identify', 'tune', 'confirm']
    assert [m for m in lines if m.startswith('[')][::2] == [
        f'[{i}/4] {s} ...' for i, s in enumerate(done, 1)]  # progress at each stage
    for e in done['identify']['estimates']:
        assert abs(e['value'] / HIDDEN[e['name']] - 1.0) < 0.03, e
    tuned = done['confirm']['tuned']
    assert tuned['rig_end'] == 'COMPLETED'
    # The twin of the identified model predicts the rig's ITAE for the gains it tuned.
    assert tuned['rig']['itae_n_s2'] == pytest.approx(tuned['twin']['itae_n_s2'], rel=0.10)
    # Transfer: gains tuned on the identified twin against gains tuned on the rig itself
    # (the stand-in rig's own twin: bit-exact with its graph), both measured on the rig.
    truth = GraphRecords.for_graph(graph)
    session = tmp_path / 'rig-tuned'
    direct = run_session(session, TuningSettings(
        episode=settings.episode, pso=pso, backend=BackendOptions(kind='twin', graph=graph)),
        TwinEvaluator)
    on_rig = run_twin(dataclasses.replace(settings.episode, gains=type(
        settings.episode.gains)(*direct.best_gains)), truth).metrics().itae_n_s2
    assert tuned['rig']['itae_n_s2'] <= 1.10 * on_rig, (tuned['rig']['itae_n_s2'], on_rig)
    report = (out / 'commission.md').read_text()
    assert '| tuned |' in report and 'identified.png' in report
    assert (out / 'identified.png').stat().st_size > 10_000
    # Resumable: a lost stage (and only it) runs again, from the stored settings; the tuning
    # session, found whole, resumes to the same result.
    saved = json.loads((out / STATE_FILE).read_text())
    del saved['done']['tune']
    (out / STATE_FILE).write_text(json.dumps(saved))
    lines.clear()
    again = commission(out, None, say=lines.append)
    assert [m for m in lines if m.endswith('...')] == ['[3/4] tune ...']
    assert {k: v for k, v in again['done']['tune'].items() if k != 'wall_s'} == \
        {k: v for k, v in done['tune'].items() if k != 'wall_s'}
    assert again['done']['confirm'] == done['confirm']
