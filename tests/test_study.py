"""The fidelity study end to end on a tiny budget: its sessions, its tables, its transfer."""
from __future__ import annotations

import json
from pathlib import Path

from ehs_app.study import Condition, study
from ehs_pso_tuner.session_log import read_log


def test_a_tiny_study_writes_its_tables_and_resumes(tmp_path: Path) -> None:
    conditions = (Condition('paper, short', plant='paper', duration_s=0.2),
                  Condition('rig, short', duration_s=0.2),
                  Condition('rig, short, q 0.1', duration_s=0.2, observer_q_v=0.1))
    out = tmp_path / 'study'
    lines: list[str] = []
    modes = ('kalman', 'eso')  # two of the three (the default), for time
    study(out, iterations=1, conditions=conditions, modes=modes, log=lines.append)
    data = json.loads((out / 'study.json').read_text())
    assert [(r['condition'], r['mode']) for r in data['rows']] == [
        (c.name, m) for c in conditions for m in modes]
    for i, _c in enumerate(conditions, 1):
        for mode in modes:
            assert len(read_log(out / f'c{i:02d}' / mode)) == 5  # one iteration of 5
        assert not (out / f'c{i:02d}' / 'measured').exists()
    assert 'process_noise_v: 0.1' in (out / 'c03' / 'params.yaml').read_text()
    # Every mode's gains from each plant on each plant, step and square.
    transfers = data['transfers']
    assert len(transfers) == 2 * 2 * 2 * 2
    assert {t['mode'] for t in transfers} == set(modes)
    assert {(t['tuned_on'], t['run_on']) for t in transfers} == {
        ('paper', 'paper'), ('paper', 'rig'), ('rig', 'paper'), ('rig', 'rig')}
    readme = (out / 'README.md').read_text()
    assert '## Gain transfer' in readme and (out / 'fidelity.png').stat().st_size > 1000
    # Run again: every session resumes from its log, the same tables come out.
    study(out, iterations=1, conditions=conditions, modes=modes, log=lines.append)
    assert json.loads((out / 'study.json').read_text())['rows'] == data['rows']
