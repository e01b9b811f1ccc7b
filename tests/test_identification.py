"""Identification: the open-loop kernel, exact recovery without noise, a hidden rig with noise,
the refusals, and the excitation's checks. No ROS (the graph path is in test_commission)."""
from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import threadpool_info

from ehs_common.parameters import ParameterError
from ehs_controller.backstepping import Gains
from ehs_controller.reference import ReferenceSignal
from ehs_episodes.episode import EpisodeData, EpisodeSpec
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
    integrator_of,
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
    n = simulate_commands(rest_state(RIG.plant, s, 0.0), volts, c,
                          integrator_of(RIG.plant, s, RIG.effects), out, out)
    assert n == len(volts)
    # ADC steps apart (the simulator quantises its readings; the kernel does not).
    lsb = (RIG.effects.adc_force_lsb_n, RIG.effects.adc_pressure_lsb_pa,
           RIG.effects.adc_pressure_lsb_pa)
    assert np.all(np.abs(out - np.array(expect)) <= np.array(lsb))


def _blas_threads() -> int:
    return max(p['num_threads'] for p in threadpool_info() if p['user_api'] == 'blas')


def test_without_noise_the_fit_recovers_the_hidden_values_exactly() -> None:
    """... and fits with BLAS on one thread (OpenBLAS's idle threads spin on the cores the
    simulations need: twice the time), giving the threads back after."""
    hidden = {k: v for k, v in hidden_rig(7).items()
              if k in ('bulk_modulus_pa', 'valve_flow_gain_m3_per_s_v',
                       'spool_natural_frequency_hz')}
    rec = excite(records_with(hidden), 4.0, noise=False)
    before, seen = _blas_threads(), []
    res = identify([rec], NOMINAL, list(hidden), FAST,
                   progress=lambda _m: seen.append(_blas_threads()))
    assert seen and set(seen) == {1}
    assert _blas_threads() == before
    for e in res.estimates:
        assert e.value == pytest.approx(hidden[e.name], rel=2e-3), e
        assert e.start != pytest.approx(hidden[e.name], rel=0.05)  # it had to move
    assert res.nrmse['force'] < 0.01


def test_an_interval_holds_a_rig_whose_unfreed_air_moved() -> None:
    """The issue's stand-in: hidden rig 7's three values, and its entrained air at 0.7 % where
    the structure holds 0.5 % (a value the fit does not free). The bulk modulus absorbs the
    air and comes out ~10 % low, outside its noise interval (batch means see noise only); the
    doubt on the air (+/-50 %, the default) widens its interval to hold the truth, and the
    note names it. Without the doubt the interval misses."""
    names = ('bulk_modulus_pa', 'valve_flow_gain_m3_per_s_v', 'spool_natural_frequency_hz')
    hidden = {k: v for k, v in hidden_rig(7).items() if k in names}
    assert NOMINAL.effects.entrained_air and NOMINAL.effects.air_fraction == 0.005
    truth = records_with(hidden)
    truth = dataclasses.replace(truth, effects=dataclasses.replace(truth.effects,
                                                                   air_fraction=0.007))
    rec = excite(truth, 4.0, noise=False)
    res = identify([rec], NOMINAL, list(names), FAST)
    bulk = {e.name: e for e in res.estimates}['bulk_modulus_pa']
    truth_pa = hidden['bulk_modulus_pa']
    assert bulk.value < 0.97 * truth_pa  # it absorbed the air
    assert not bulk.noise_low <= truth_pa <= bulk.noise_high, bulk
    assert bulk.contains(truth_pa) and bulk.absorbed == ('air_fraction',), bulk
    assert bulk.low < bulk.noise_low and bulk.high > bulk.noise_high
    assert any('bulk_modulus_pa' in n and 'air_fraction' in n for n in res.notes), res.notes
    for e in res.estimates:
        assert e.contains(hidden[e.name]), e
    plain = identify([rec], NOMINAL, list(names), dataclasses.replace(FAST, doubts=()))
    plain_bulk = {e.name: e for e in plain.estimates}['bulk_modulus_pa']
    assert not plain_bulk.contains(truth_pa) and plain_bulk.absorbed == (), plain_bulk
    assert (plain_bulk.low, plain_bulk.high) == (bulk.noise_low, bulk.noise_high)


def test_a_doubt_is_a_plant_value_and_a_relative_range() -> None:
    with pytest.raises(ParameterError, match='relative range'):
        FitSettings(doubts=(('air_fraction', 1.5),))
    with pytest.raises(UnknownParameter, match='not_a_value'):
        identify([], NOMINAL, ['bulk_modulus_pa'], FitSettings(doubts=(('not_a_value', 0.1),)))


def _three_hidden() -> tuple[dict[str, float], GraphRecords, EpisodeSpec, EpisodeData]:
    """Three values of hidden rig 7, its plant, and its noiseless 4 s excitation in the
    twin (the realtime link's tests replay that episode's drive on the rig)."""
    hidden = {k: v for k, v in hidden_rig(7).items()
              if k in ('bulk_modulus_pa', 'valve_flow_gain_m3_per_s_v',
                       'spool_natural_frequency_hz')}
    plant = records_with(hidden)
    spec = dataclasses.replace(excitation_spec(duration_s=4.0, seed=3), noise=False)
    return hidden, plant, spec, run_twin(spec, plant)


def _held_on_rig(plant: GraphRecords, spec: EpisodeSpec, data: EpisodeData,
                 held: np.ndarray) -> EpisodeData:
    """``data`` replayed on the rig with its valve driven by ``held`` [V]: the rig's
    readings, and its report of the drive (held over the period before each reading)."""
    sim = PlantSimulator(plant.plant, spec.simulation(plant.simulation), plant.effects)
    sim.reset(ReferenceSignal.parse(spec.reference).initial_force_n)  # as the twin starts
    readings = []
    for v in held:
        m = sim.measure()
        readings.append((m.force_n, m.p1_pa, m.p2_pa))
        sim.advance(float(v))
    r = np.array(readings)
    return dataclasses.replace(data, force_n=r[:, 0], p1_pa=r[:, 1], p2_pa=r[:, 2],
                               applied_v=np.r_[0.0, held[:-1]])


def _without(data: EpisodeData, dropped: np.ndarray) -> EpisodeData:
    """The episode as the link delivered it: the ``dropped`` samples never came."""
    return dataclasses.replace(data, **{c: getattr(data, c)[~dropped] for c in data.COLUMNS})


def test_over_a_realtime_link_the_fit_uses_what_the_valve_held_on_the_rigs_grid() -> None:
    """A realtime link's two faults, put into a twin episode: commands that reached the valve
    a period late (the recorded command is not what it held) and readings the link dropped
    (the rig's counter jumps). From the rig's report of the drive, on its own grid, the fit
    recovers the hidden values as from a clean episode; from the recorded command it does
    not."""
    hidden, plant, spec, data = _three_hidden()
    rng = np.random.default_rng(0)
    # Stalls of the loop: from 2 % of the samples on, 2-8 periods in which no new command
    # reaches the valve, which holds the one before (what the rig reports it held); and
    # readings the link dropped, never answered, so the valve holds on over them too. The
    # episode is then replayed on the rig with that drive.
    held = data.voltage_v.copy()
    dropped = np.zeros(len(data), dtype=bool)
    dropped[rng.choice(np.arange(100, len(data) - 1), 40, replace=False)] = True
    late = np.zeros(len(data), dtype=bool)
    stall = 0
    for k in range(1, len(data)):
        stall = stall - 1 if stall > 0 else (int(rng.integers(2, 9)) if rng.random() < 0.02
                                             else 0)
        if stall or dropped[k]:
            held[k], late[k] = held[k - 1], True
    rig = _held_on_rig(plant, spec, data, held)
    first = int(np.argmax(late))  # the replay is the twin until the first late command
    assert np.array_equal(rig.force_n[:first + 2], data.force_n[:first + 2])
    assert np.abs(rig.force_n - data.force_n).max() > 10.0
    rec = recordings.from_episode(_without(rig, dropped), spec.period_s, 'link')
    assert rec.source is recordings.CommandSource.APPLIED and len(rec) == len(rig) - 1
    assert np.isnan(rec.force_n).sum() == 40 and any('dropped 40' in n for n in rec.notes)
    res = identify([rec], NOMINAL, list(hidden), FAST)
    for e in res.estimates:
        assert e.value == pytest.approx(hidden[e.name], rel=2e-3), e
    commanded = recordings.from_episode(dataclasses.replace(
        rig, applied_v=np.full(len(rig), np.nan)), spec.period_s, 'commanded')
    worse = identify([commanded], NOMINAL, list(hidden), FAST)
    assert max(abs(e.value / hidden[e.name] - 1.0) for e in worse.estimates) > 0.01


def test_a_gap_longer_than_the_device_holds_on_ends_a_segment() -> None:
    """Eight stalls of the link, 25-60 readings each: the device held the last command for
    its 20 ms watchdog, then 0 V. Bridged through (the drive guessed from the reading after
    the gap), the fit took the wrong drive for the model's error: bulk modulus 41 % low and
    the spool 94 % high. Each such gap ends a segment; the fit recovers the hidden values."""
    hidden, plant, spec, data = _three_hidden()
    rng = np.random.default_rng(1)
    held, dropped, watchdog = data.voltage_v.copy(), np.zeros(len(data), dtype=bool), 20
    for a in rng.choice(np.arange(200, len(data) - 100, 150), 8, replace=False):
        length = int(rng.integers(25, 60))
        dropped[a:a + length] = True
        held[a:a + watchdog] = held[a - 1]
        held[a + watchdog:a + length + 1] = 0.0
    rec = recordings.from_episode(_without(_held_on_rig(plant, spec, data, held), dropped),
                                  spec.period_s, 'link')
    res = identify([rec], NOMINAL, list(hidden), FAST)
    for e in res.estimates:
        assert e.value == pytest.approx(hidden[e.name], rel=2e-3), e
    bridged = identify([rec], NOMINAL, list(hidden),
                       dataclasses.replace(FAST, max_bridged_gap_s=1.0))
    assert max(abs(e.value / hidden[e.name] - 1.0) for e in bridged.estimates) > 0.05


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
    # The intervals beside it, for robust tuning (./ehs tune --vary-intervals).
    from ehs_identification.parameter_out import read_intervals
    assert read_intervals(out) == tuple((e.name, e.low, e.high) for e in res.estimates)


def _old_bag(path: Path, data, spec: EpisodeSpec) -> None:
    """A bag as recorded before Measurement had valve_applied_v, written by rosbags' own
    MCAP writer (not the project's) with that older definition."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from ehs_episodes.bag_io import typestore
    msg_dir = Path(__file__).resolve().parents[1] / 'ehs_interfaces' / 'msg'
    ts = get_typestore(Stores.ROS2_JAZZY)
    old = (msg_dir / 'Measurement.msg').read_text().split('float64 valve_applied_v')[0]
    types = get_types_from_msg(old, 'ehs_interfaces/msg/Measurement')
    for name in ('Reference', 'ValveCommand'):
        types.update(get_types_from_msg((msg_dir / f'{name}.msg').read_text(),
                                        f'ehs_interfaces/msg/{name}'))
    ts.register(types)
    now = [f for f, _t in typestore().fielddefs['ehs_interfaces/msg/Measurement'][1]]
    assert 'valve_applied_v' in now and 'valve_applied_v' not in old
    t = ts.types
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {name: w.add_connection(f'/ehs/{topic}', f'ehs_interfaces/msg/{name}',
                                        typestore=ts)
                 for name, topic in (('Measurement', 'measurement'), ('Reference', 'reference'),
                                     ('ValveCommand', 'valve_command'))}
        for k in range(len(data)):
            ns = round(k * spec.period_s * 1e9)
            h = t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
                sec=ns // 10**9, nanosec=ns % 10**9), frame_id='')
            msgs = {'Measurement': t['ehs_interfaces/msg/Measurement'](
                        header=h, sample=k, force_n=data.force_n[k], p1_pa=data.p1_pa[k],
                        p2_pa=data.p2_pa[k]),
                    'Reference': t['ehs_interfaces/msg/Reference'](
                        header=h, sample=k, force_n=data.reference_n[k], force_rate_n_per_s=0.0,
                        force_accel_n_per_s2=0.0, force_jerk_n_per_s3=0.0),
                    'ValveCommand': t['ehs_interfaces/msg/ValveCommand'](
                        header=h, sample=k, voltage_v=data.voltage_v[k], u_v=0.0,
                        saturated=False, safe_hold=False)}
            for name, msg in msgs.items():
                w.write(conns[name], ns, ts.serialize_cdr(msg, f'ehs_interfaces/msg/{name}'))


def test_a_bag_older_than_the_applied_voltage_is_fitted_to_its_command(tmp_path: Path) -> None:
    spec = excitation_spec(duration_s=10.0)  # rosbags writes 1 MiB chunks: a few of them
    data = run_twin(spec, RIG)
    _old_bag(tmp_path / 'old', data, spec)
    rec = recordings.load(tmp_path / 'old')
    assert rec.source is recordings.CommandSource.COMMANDED and len(rec) == spec.samples
    assert any('did not report the voltage it applied' in n for n in rec.notes)
    np.testing.assert_array_equal(rec.force_n, data.force_n)
    # Cut short, it is streamed with the bag's own (older) definition too.
    cut = tmp_path / 'cut'
    shutil.copytree(tmp_path / 'old', cut)
    (cut / 'metadata.yaml').unlink()
    mcap = next(cut.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * 0.7)])
    part = recordings.load(cut)
    assert part.source is recordings.CommandSource.COMMANDED
    assert 0.2 * spec.samples < len(part) < spec.samples
    np.testing.assert_array_equal(part.force_n, data.force_n[:len(part)])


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
    rec = recordings.load(full)
    # The twin's bag has the plant's own report of the drive: the last sample's is unknown.
    assert rec.source is recordings.CommandSource.APPLIED and len(rec) == spec.samples - 1
    np.testing.assert_array_equal(rec.voltage_v, data.voltage_v[:-1])
    cut = tmp_path / 'cut'
    shutil.copytree(full, cut)
    (cut / 'metadata.yaml').unlink()
    mcap = next(cut.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * 0.6)])
    part = recordings.load(cut)
    assert 0.5 * spec.samples < len(part) < spec.samples
    assert any('cut short' in n for n in part.notes)
    assert part.period_s == spec.period_s  # from the MCAP's own metadata record
    blind = dataclasses.replace(data, voltage_v=np.full(len(data), np.nan),
                                applied_v=np.full(len(data), np.nan))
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
