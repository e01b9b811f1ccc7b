"""The Foxglove live view: a tuning session's evaluations reach a WebSocket client as they are
logged, and the committed layout is the generator's and names only what the view serves.

(That the view serves a running graph's loop topics as the graph published them is tested
with ``./ehs up`` in test_live.py.)"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
from foxglove_ws import FoxgloveClient

from ehs_app.live_view import UNPLOTTED, VIEW_TOPICS, LiveView, layout_json
from ehs_episodes.bag_io import typestore
from ehs_episodes.episode import EpisodeSpec
from ehs_pso_tuner.evaluators import TwinEvaluator
from ehs_pso_tuner.pso import PsoSettings
from ehs_pso_tuner.session import run_session
from ehs_pso_tuner.session_log import read_log
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings

LAYOUT = Path(__file__).resolve().parents[1] / 'docs' / 'foxglove' / 'ehs_live.json'
EVALUATIONS = '/ehs/tuning/evaluation'


def test_a_followed_session_reaches_the_client_as_it_is_logged(ros, tmp_path: Path) -> None:
    session = tmp_path / 'session'  # not there yet: the view waits for it
    view = LiveView('/view_session', port=0, session=session, all_topics=True)
    client = FoxgloveClient(f'ws://127.0.0.1:{view.port}', [EVALUATIONS])
    try:
        assert client.wait(lambda c: c.subscribed() == {EVALUATIONS}, 10.0)
        # Every channel the view can serve (all_topics), with the schema the bags have.
        assert set(client.channels) == set(VIEW_TOPICS)
        for topic, ch in client.channels.items():
            assert ch['schemaName'] == VIEW_TOPICS[topic]
            assert ch['schema'] == typestore().generate_msgdef(VIEW_TOPICS[topic],
                                                               ros_version=2)[0]
        settings = TuningSettings(episode=EpisodeSpec(duration_s=0.2, mode='kalman'),
                                  backend=BackendOptions(kind='twin'),
                                  pso=PsoSettings(particles=2, iterations=2))
        run_session(session, settings, TwinEvaluator)
        logged = read_log(session)
        assert client.wait(lambda c: len(c.messages[EVALUATIONS]) >= len(logged), 30.0)
        served = [m for _, m in client.messages[EVALUATIONS]]
        assert [m.evaluation for m in served] == [e.evaluation for e in logged]
        for m, e in zip(served, logged, strict=True):
            assert (list(m.gains), m.fitness, m.status, m.best_fitness) == \
                (e.gains, e.fitness, e.status, e.best_fitness)
            assert m.fitness_kind == settings.fitness and math.isfinite(m.fitness)
    finally:
        client.close()
        view.close()


def test_a_decimation_below_one_is_refused(ros) -> None:
    with pytest.raises(ValueError, match='at least 1'):
        LiveView('/view_refused', port=0, every=0)


@pytest.mark.pure
def test_the_committed_layout_is_the_generators_and_names_fields_served_by_default() -> None:
    assert LAYOUT.read_text() == layout_json(), \
        'docs/foxglove/ehs_live.json is stale: ./ehs view --write-layout FILE writes it'
    paths: list[str] = []

    def walk(node: object) -> None:  # every series' message path and every panel's topic
        if isinstance(node, dict):
            paths.extend(v for k, v in node.items() if k in ('value', 'topicToRender'))
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
    walk(json.loads(LAYOUT.read_text()))
    assert len(paths) >= 10, paths
    ts = typestore()
    for path in paths:
        topic, _, field = re.sub(r'\{[^}]*\}', '', path).partition('.')
        assert topic in VIEW_TOPICS and topic[1:] not in UNPLOTTED, path  # served by default
        if field:
            assert field in [f[0] for f in ts.get_msgdef(VIEW_TOPICS[topic]).fields], path
