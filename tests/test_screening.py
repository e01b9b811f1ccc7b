"""Screening a rig session's candidates on the identified twin (ehs_pso_tuner.screening)."""
from __future__ import annotations

from pathlib import Path

import pytest

from ehs_common.parameters import ParameterError
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_pso_tuner.screening import Screen
from ehs_pso_tuner.session_log import OutcomeKind
from ehs_pso_tuner.session_settings import BackendOptions, TuningSettings


def settings(tmp_path: Path, mode: str, cutoff_hz: float) -> TuningSettings:
    model = tmp_path / 'model.yaml'  # an identified rig model: the rig plant, Table 1 values
    model.write_text('/**/plant_sim:\n  ros__parameters:\n    plant_profile: rig\n')
    return TuningSettings(episode=EpisodeSpec(mode=mode, derivative_cutoff_hz=cutoff_hz),
                          backend=BackendOptions(kind='graph', screen_params=str(model)))


def test_the_screen_holds_back_what_the_twin_predicts_to_trip_or_chatter(tmp_path: Path) -> None:
    chatter = Screen(settings(tmp_path, 'measured', 0.0))
    assert 'chatter' in chatter.reason(Gains(2000, 500, 100))
    calm = Screen(settings(tmp_path, 'measured', 50.0))
    assert calm.reason(Gains(2000, 500, 100)) == ''
    # The Kalman observer's model (eqs 6-8) lacks the rig's effects: with these gains it
    # diverges in the twin, and the controller holds the valve: a trip on the rig.
    kalman = Screen(settings(tmp_path, 'kalman', 0.0))
    assert 'safe_hold' in kalman.reason(Gains(2000, 500, 100))
    assert kalman.reason(Gains(100, 1, 1)) == ''
    assert OutcomeKind('screened') is OutcomeKind.SCREENED  # how the log names it


def test_screening_is_for_rig_sessions(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match='screening is for sessions on a rig'):
        BackendOptions(kind='twin', screen_params=str(tmp_path / 'm.yaml'))
