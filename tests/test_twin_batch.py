"""The batched twin equals the per-sample twin to the last bit, episode by episode.

Both run the same compiled per-sample functions (law, estimators, supervisor checks, plant);
what is compared here is the batch's own loop: the order of the steps, the matching of
commands to samples, the sensor chain, the ends and their notes. (tests/test_graph.py checks
the same against the running graph.)
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numba
import numpy as np
import pytest

from ehs_common.outcomes import EpisodeEnd
from ehs_common.parameters import replace_validated
from ehs_controller.backstepping import Gains
from ehs_episodes import twin_batch
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.graph_options import GraphOptions
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_batch import BatchEpisode, run_twin_batch
from ehs_observer.sources import MODES
from ehs_plant_sim import dynamics

pytestmark = pytest.mark.pure

PAPER = GraphRecords()
RIG = GraphRecords.for_graph(GraphOptions(plant='rig'))
GAINS = (Gains(2000.0, 500.0, 100.0), Gains(12494.0, 500.0, 100.0), Gains(4617.0, 72.6, 78.9),
         Gains(8732.4, 47.1, 43.3))


def _assert_identical(batch: list[EpisodeData], episodes: list[BatchEpisode]) -> None:
    for e, got in zip(episodes, batch, strict=True):
        want = run_twin(e.spec, e.records)
        for column in EpisodeData.COLUMNS:
            np.testing.assert_array_equal(getattr(got, column), getattr(want, column),
                                          err_msg=f'{column} of {e.spec}')
        assert (got.end, got.notes) == (want.end, want.notes), e.spec


def test_modes_plants_references_and_seeds_in_one_batch() -> None:
    """Every mode, paper and rig plant, step and square, three seeds, mixed in one batch (and
    the diverging gains end in a safe hold at the same sample)."""
    episodes = [BatchEpisode(EpisodeSpec(gains=g, mode=mode, reference=ref, seed=i % 3,
                                         duration_s=0.5), records)
                for records in (PAPER, RIG) for mode in MODES
                for i, g in enumerate(GAINS) for ref in ('step:1000', 'square:200:1000:4')]
    batch = run_twin_batch(episodes)
    _assert_identical(batch, episodes)
    assert {d.end for d in batch} >= {EpisodeEnd.COMPLETED, EpisodeEnd.SAFE_HOLD}


def test_the_eso_with_the_pressures_and_without_its_compensation() -> None:
    """The extended-state observer with the pressures as a second output, and with the law's
    cancellation of its estimate off (eq 12 as printed on its states): each the per-sample
    twin's to the last bit, and each a different loop from the other."""
    with_p = dataclasses.replace(RIG, eso=replace_validated(RIG.eso, pressure_noise_n=100.0))
    episodes = [BatchEpisode(EpisodeSpec(gains=GAINS[0], mode='eso', seed=2, duration_s=0.5,
                                         compensate_disturbance=comp), records)
                for records in (RIG, with_p) for comp in (True, False)]
    batch = run_twin_batch(episodes)
    _assert_identical(batch, episodes)
    volts = [d.voltage_v for d in batch]
    for i, j in ((0, 1), (0, 2), (2, 3)):
        assert not np.array_equal(volts[i], volts[j]), (i, j)


@pytest.mark.parametrize('change, end', [
    ({'safety': {'force_limit_n': 1005.0}}, EpisodeEnd.SAFETY_LIMIT),
    ({'safety': {'force_rate_limit_n_per_s': 3000.0}}, EpisodeEnd.SAFETY_LIMIT),
    ({'safety': {'command_limit_v': 2.0}}, EpisodeEnd.SAFETY_LIMIT),
    ({'plant': {'stroke_m': 0.004}, 'safety': {'force_limit_n': 1e6,
                                               'force_rate_limit_n_per_s': 1e9}},
     EpisodeEnd.STROKE),
    ({'effects': {'sensor_delay_samples': 2, 'adc': True}}, EpisodeEnd.COMPLETED),
    ({'effects': {'band_limited_noise': True}}, EpisodeEnd.COMPLETED),
])
def test_every_end_and_the_sensor_chain(change: dict, end: EpisodeEnd) -> None:
    """Each way an episode ends, with the supervisor's, the plant's own note; the converter,
    the delayed readings and band-limited noise."""
    records = dataclasses.replace(RIG, **{name: replace_validated(getattr(RIG, name), **values)
                                          for name, values in change.items()})
    episodes = [BatchEpisode(EpisodeSpec(gains=g, mode=mode, duration_s=1.0, seed=1), records)
                for mode in ('measured', 'kalman') for g in GAINS[:2]]
    batch = run_twin_batch(episodes)
    _assert_identical(batch, episodes)
    assert end in {d.end for d in batch}
    if end is not EpisodeEnd.COMPLETED:
        assert all(d.notes for d in batch if d.end is end)


def test_threads_and_batch_order_change_nothing() -> None:
    """One thread or two, alone or among others, in any order: the same episode."""
    episodes = [BatchEpisode(EpisodeSpec(gains=g, mode='kalman', seed=s, duration_s=0.3), RIG)
                for g in GAINS for s in (0, 7)]
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = run_twin_batch(episodes)
    finally:
        numba.set_num_threads(before)
    shuffled = run_twin_batch(episodes[::-1])[::-1]
    alone = [run_twin_batch([e])[0] for e in episodes[:3]]
    for a, b in zip(one, shuffled, strict=True):
        np.testing.assert_array_equal(a.force_n, b.force_n)
        np.testing.assert_array_equal(a.voltage_v, b.voltage_v)
    for a, b in zip(one, alone, strict=False):
        np.testing.assert_array_equal(a.x2_n_per_s, b.x2_n_per_s)


def test_episodes_of_different_lengths_come_back_in_order() -> None:
    specs = [EpisodeSpec(duration_s=d, seed=i) for i, d in enumerate((0.2, 0.1, 0.2, 0.05))]
    batch = run_twin_batch([BatchEpisode(s) for s in specs])
    assert [len(d) for d in batch] == [s.samples for s in specs]
    _assert_identical(batch, [BatchEpisode(s) for s in specs])


def test_the_batchs_samples_and_the_plant_step_compile_without_numbas_runtime() -> None:
    """A batch's sample loop and rk4_lanes are compiled without numba's runtime (NRT): with
    it, its atomic reference counts took 40 % of a rig batch's time (docs/tuning.md,
    "Without numba's reference counts"), which no result shows and only the bench would."""
    dispatchers: tuple[Any, ...] = (twin_batch._samples, dynamics.rk4_lanes)
    for function in dispatchers:
        assert function.targetoptions.get('_nrt') is False, function.__name__
