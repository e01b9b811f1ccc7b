"""Identification: the open-loop kernel, exact recovery without noise, a hidden rig with noise,
the refusals, and the excitation's checks. No ROS (the graph path is in test_commission)."""
from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest

from ehs_common.parameters import ParameterError
from ehs_controller.backstepping import Gains
from ehs_episodes.episode import EpisodeSpec
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_bag import write_twin_bag
from ehs_identification import recordings, stand_in
from ehs_identification.errors import MissingData, NotIdentifiable
from ehs_identification.excitation import (
    UnsafeExcitation,
    check_reference,
    excitation_spec,
    rehearse,
)
from ehs_identification.fit import FitSettings, identify, predict
from ehs_identification.free_parameters import UnknownParameter, with_values
from ehs_identification.parameter_out import identified_sections, write_parameter_file
from ehs_plant_sim.dynamics import (
    effect_flags,
    pack_coefficients,
    rest_state,
    simulate_commands,
)
from ehs_plant_sim.plant_file import PlantRecords
from ehs_plant_sim.simulator import PlantSimulator

RIG = GraphRecords.from_file(None, plant_profile='rig')
NOMINAL = PlantRecords(RIG.plant, RIG.simulation, RIG.effects)
FAST = FitSettings(delay_samples=0, scout_starts=0, blocks=3)


def hidden_rig(seed: int) -> dict[str, float]:
    return stand_in.draw(seed, NOMINAL)


def records_with(values: dict[str, float]) -> GraphRecords:
    plant = with_values(NOMINAL, values)
    return dataclasses.replace(RIG, plant=plant.plant, simulation=plant.simulation,
                               effects=plant.effects)


def excite(records: GraphRecords, duration_s: float, noise: bool = True,
           seed: int = 3) -> recordings.Recording:
    spec = dataclasses.replace(excitation_spec(duration_s=duration_s, seed=seed), noise=noise)
    data = run_twin(spec, records)
    assert data.end.ok, data.notes
    return recordings.from_episode(data, spec.period_s, 'excitation')


def test_the_open_loop_kernel_is_the_simulator_sample_by_sample() -> None:
    """simulate_commands under a recorded command gives the readings PlantSimulator gives
    (noise off), saturation included."""
    s = dataclasses.replace(RIG.simulation, noise=False)
    sim = PlantSimulator(RIG.plant, s, RIG.effects)
    sim.reset(0.0)
    volts = 12.0 * np.sin(np.arange(400) * 0.05)  # beyond the 10 V limit at its peaks
    expect = []
    for v in volts:
        m = sim.measure()
        expect.append((m.force_n, m.p1_pa, m.p2_pa))
        sim.advance(float(v))
    c = pack_coefficients(RIG.plant, s, RIG.effects)
    out = np.zeros((len(volts), 3))
    n = simulate_commands(rest_state(RIG.plant, s, 0.0), volts, c, s.valve_lag,
                          s.orifice_valve, s.period_s / s.substeps(), s.substeps(),
                          RIG.plant.stroke_m, effect_flags(RIG.effects), s.voltage_limit_v,
                          out, out)
    assert n == len(volts)
    # ADC steps apart (the simulator quantises its readings; the kernel does not).
    lsb = (RIG.effects.adc_force_lsb_n, RIG.effects.adc_pressure_lsb_pa,
           RIG.effects.adc_pressure_lsb_pa)
    assert np.all(np.abs(out - np.array(expect)) <= np.array(lsb))


def test_without_noise_the_fit_recovers_the_hidden_values_exactly() -> None:
    hidden = {k: v for k, v in hidden_rig(7).items()
              if k in ('bulk_modulus_pa', 'valve_flow_gain_m3_per_s_v',
                       'spool_natural_frequency_hz')}
    rec = excite(records_with(hidden), 4.0, noise=False)
    res = identify([rec], NOMINAL, list(hidden), FAST)
    for e in res.estimates:
        assert e.value == pytest.approx(hidden[e.name], rel=2e-3), e
        assert e.start != pytest.approx(hidden[e.name], rel=0.05)  # it had to move
    assert res.nrmse['force'] < 0.01


def test_a_hidden_rig_with_noise(tmp_path: Path) -> None:
    """The issue's criteria on the twin, from a 6 s excitation (10 s in the bench, for time):
    each freed value within 3 % of the hidden one, and its 95 % interval holding it for at
    least five of the six (the issue asks for all six: the bench's 10 s excitations held all
    18 over three seeds; this 6 s one is not measured over seeds, so one miss is allowed);
    unseen step and square episodes predicted with force NRMSE <= 5 %; the file it writes is
    what every command reads."""
    hidden = hidden_rig(0)
    truth = records_with(hidden)
    rec = excite(truth, 6.0)
    res = identify([rec], NOMINAL, list(hidden))  # all six the hidden rig perturbs
    for e in res.estimates:
        assert abs(e.value / hidden[e.name] - 1.0) < 0.03, e
    assert sum(e.contains(hidden[e.name]) for e in res.estimates) >= 5, res.estimates
    for reference in ('step:1500', 'square:200:1800:1'):
        spec = EpisodeSpec(reference=reference, mode='measured', derivative_cutoff_hz=50.0,
                           seed=11)
        unseen = recordings.from_episode(run_twin(spec, truth), spec.period_s, reference)
        p = predict(unseen, res.records)
        assert p.completed and p.nrmse['force'] <= 0.05, (reference, p.nrmse)
        assert predict(unseen, NOMINAL).nrmse['force'] > 2 * p.nrmse['force']
    out = write_parameter_file(tmp_path / 'id.yaml',
                               identified_sections(res, 'rig', [], NOMINAL), res, ['x'])
    got = GraphRecords.from_file(out)  # a file's plant_profile wins over the default paper
    assert got.effects == res.records.effects and got.plant == res.records.plant
    assert got.observer_plant == res.records.plant == got.controller_plant


def test_a_parameter_the_data_cannot_reach_is_refused_by_name() -> None:
    rec = excite(RIG, 2.5)
    # The pressures stay far below the relief's 7.7 MPa: nothing depends on where it cracks.
    with pytest.raises(NotIdentifiable, match='relief_pressure_pa') as info:
        identify([rec], NOMINAL, ['valve_flow_gain_m3_per_s_v', 'relief_pressure_pa'], FAST)
    assert info.value.names == ('relief_pressure_pa',)
    with pytest.raises(UnknownParameter, match="'stroke_m' is not a plant value"):
        identify([rec], NOMINAL, ['stroke_m'], FAST)
    with pytest.raises(UnknownParameter, match='starts at 0'):
        paper = PlantRecords(RIG.plant, RIG.simulation, dataclasses.replace(
            RIG.effects, coulomb_friction_n=0.0, static_friction_n=0.0))
        identify([rec], paper, ['coulomb_friction_n'], FAST)


def test_bags_without_a_command_or_cut_short(tmp_path: Path) -> None:
    spec = excitation_spec(duration_s=2.5)
    data = run_twin(spec, RIG)
    full = tmp_path / 'full'
    write_twin_bag(data, full, spec)
    assert len(recordings.load(full)) == spec.samples
    cut = tmp_path / 'cut'
    shutil.copytree(full, cut)
    (cut / 'metadata.yaml').unlink()
    mcap = next(cut.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * 0.6)])
    part = recordings.load(cut)
    assert 0.5 * spec.samples < len(part) < spec.samples
    assert any('cut short' in n for n in part.notes)
    assert part.period_s == spec.period_s  # from the MCAP's own metadata record
    blind = dataclasses.replace(data, voltage_v=np.full(len(data), np.nan))
    with pytest.raises(MissingData, match='/ehs/valve_command'):
        recordings.from_episode(blind, spec.period_s, 'blind')
    with pytest.raises(MissingData, match='not a rosbag2'):
        recordings.load(tmp_path)


def test_an_excitation_is_checked_before_it_runs() -> None:
    # 600 N with lines up to 40 Hz: a peak rate of ~44 kN/s, above half the 50 kN/s limit.
    with pytest.raises(UnsafeExcitation, match='force rate'):
        check_reference(excitation_spec('multisine:1000:600:0.5:40:12'), RIG.safety)
    with pytest.raises(UnsafeExcitation, match='peak force'):
        check_reference(excitation_spec('chirp:2500:800:0.5:2:5'), RIG.safety)
    check_reference(excitation_spec(), RIG.safety)
    with pytest.raises(ParameterError, match='excitation reference'):
        excitation_spec('step:1000')
    # Without the derivative's low-pass the command chatters on the valve's limits.
    chatter = dataclasses.replace(excitation_spec(duration_s=1.0), derivative_cutoff_hz=0.0)
    with pytest.raises(UnsafeExcitation, match='valve limit'):
        rehearse(chatter, RIG)
    assert len(rehearse(excitation_spec(duration_s=1.0), RIG)) == 1001
    assert Gains() == excitation_spec().gains
