"""The effects a real rig has and the paper's model leaves out, each with a switch. No rclpy.

Two profiles: ``paper`` (every switch off: the model of eqs 1-5 bit for bit) and ``rig``
(every effect on, with the defaults below). A ``ros__parameters`` file overrides any value of
either (``--plant rig --params FILE``). Where each default comes from, for a rig of Table 1's
size (a 40/28.6 mm cylinder, 20 mm of stroke either side, a 7 MPa supply, a ~100 Hz valve):

- spool: a second-order lag at 100 Hz (the paper: "about 100 Hz"; servo valves of this size
  list 80-150 Hz at the -90 degree point), damping 0.7 (catalogue phase curves), stroke = the
  command range;
- overlap 0.05 V (0.5 % of the command range: a servo valve is nearly zero-lapped, a
  proportional valve 1-5 %); internal leakage 2e-13 m^3/(s Pa) per metering land (about
  0.3 L/min in all at 7 MPa, the order of a servo valve's quoted tare flow);
- orifice flow on the metering edge in use, the gains set so that at the operating point
  (1000 N, the paper's step) the small-signal flow gain is Table 1's Kv;
- chambers: gauge pressures never below the vapour/air-release level (-0.098 MPa: 3 kPa
  absolute), a cross-port relief at 110 % of the supply rating (7.7 MPa) with a 8e-11
  m^3/(s Pa) override slope (~5 L/min at 1 MPa over the cracking pressure), 0.5 % entrained
  air at atmospheric pressure (0.1-1 % is usual in a working circuit), isothermal (n = 1),
  8.5e-6 m^3 of line between valve and each port (0.3 m of 6 mm bore tube, a manifold-mounted
  valve) and 2e-14 m^3/(s Pa) across the piston seal (~0.01 L/min at 7 MPa);
- friction: Coulomb 50 N and static 80 N (about 1 % of the 8.8 kN the cylinder makes at 7 MPa,
  usual for PTFE seals), Stribeck velocity 5 mm/s, smoothed with tanh(v / 1 mm/s);
- sensors: a 1 kHz first-order bandwidth on the load-cell amplifier and on the pressure
  transducers, noise of the paper's RMS (10 N, 42.5 kPa) band-limited to 200 Hz, 16-bit ADCs
  over +/-10 kN and 0-25 MPa (the transducers' gauge range: they read no vacuum), no delay
  (1 sample on a fieldbus).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from ehs_common.parameters import ParameterError, SimulationSettings, positive, setting

PROFILES = ('paper', 'rig')
ATMOSPHERE_PA = 1.01325e5  # absolute pressure of a gauge 0 [Pa]


@dataclass(frozen=True)
class RigEffects:
    """The switches and values of the rig effects (all off: the paper's model)."""

    # -- valve -------------------------------------------------------------------------------
    spool_dynamics: bool = setting(False, 'spool as a second-order lag (supersedes valve_lag)')
    spool_natural_frequency_hz: float = positive(100.0, 'spool natural frequency [Hz]', 1e5)
    spool_damping: float = positive(0.7, 'spool damping ratio [-]', 10.0)
    valve_overlap: bool = setting(False, 'overlapped spool: a deadband around 0 V')
    overlap_v: float = setting(0.05, 'spool overlap (deadband half-width) [V]', 0.0, 5.0)
    valve_leakage: bool = setting(False, 'internal valve leakage across the metering lands')
    valve_leakage_m3_per_s_pa: float = setting(
        2e-13, 'leakage conductance of each metering land [m^3/(s Pa)]', 0.0, 1e-8)
    orifice_at_operating_point: bool = setting(
        False, 'orifice valve gains set so that the flow gain is Kv at operating_force_n '
        '(instead of at rated_pressure_drop_pa); needs orifice_valve')
    operating_force_n: float = setting(1000.0, 'operating point of the orifice gains [N]',
                                       -1e6, 1e6)
    # -- chambers ----------------------------------------------------------------------------
    cavitation: bool = setting(False, 'no chamber pressure below vapour_pressure_pa')
    vapour_pressure_pa: float = setting(
        -9.8e4, 'lowest chamber pressure, gauge: vapour/air release [Pa]', -ATMOSPHERE_PA, 0.0)
    relief: bool = setting(False, 'cross-port relief valves: chamber to tank above '
                           'relief_pressure_pa')
    relief_pressure_pa: float = positive(7.7e6, 'relief cracking pressure, gauge [Pa]', 1e9)
    relief_gain_m3_per_s_pa: float = positive(8e-11, 'relief flow per Pa above cracking '
                                              '[m^3/(s Pa)]', 1e-6)
    entrained_air: bool = setting(False, 'bulk modulus falls at low pressure (entrained air)')
    air_fraction: float = setting(0.005, 'entrained air by volume at atmospheric pressure [-]',
                                  0.0, 0.5)
    polytropic_index: float = setting(1.0, 'air polytropic index (1 isothermal, 1.4 adiabatic)',
                                      1.0, 1.4)
    hoses: bool = setting(False, 'line volume between valve and each port')
    hose_volume_m3: float = setting(8.5e-6, 'line volume per port [m^3]', 0.0, 1.0)
    piston_leakage: bool = setting(False, 'leakage across the piston seal')
    piston_leakage_m3_per_s_pa: float = setting(
        2e-14, 'piston-seal leakage conductance [m^3/(s Pa)]', 0.0, 1e-8)
    # -- friction ----------------------------------------------------------------------------
    friction: bool = setting(False, 'Coulomb and Stribeck friction on top of the viscous c')
    coulomb_friction_n: float = setting(50.0, 'Coulomb friction [N]', 0.0, 1e6)
    static_friction_n: float = setting(80.0, 'static (breakaway) friction [N]', 0.0, 1e6)
    stribeck_velocity_m_per_s: float = positive(0.005, 'Stribeck velocity [m/s]', 10.0)
    friction_smoothing_m_per_s: float = positive(
        0.001, 'tanh smoothing velocity of the friction sign [m/s] (needs an RK4 step below '
        '2.8 * mass * smoothing / static friction)', 1.0)
    # -- sensors -----------------------------------------------------------------------------
    sensor_dynamics: bool = setting(False, 'first-order bandwidth on the sensors')
    force_sensor_bandwidth_hz: float = positive(1000.0, 'load-cell amplifier bandwidth [Hz]',
                                                1e6)
    pressure_sensor_bandwidth_hz: float = positive(1000.0, 'pressure transducer bandwidth '
                                                   '[Hz]', 1e6)
    band_limited_noise: bool = setting(False, 'sensor noise band-limited (first order) at '
                                       'noise_bandwidth_hz, same RMS, instead of white per '
                                       'sample')
    noise_bandwidth_hz: float = positive(200.0, 'sensor noise bandwidth [Hz]', 1e6)
    adc: bool = setting(False, 'quantise and clip the readings as ADCs do')
    adc_bits: int = setting(16, 'ADC resolution [bits]', 4, 32)
    force_range_n: float = positive(1.0e4, 'load-cell ADC range +/- [N]', 1e9)
    pressure_range_pa: float = positive(2.5e7, 'pressure ADC range 0 to this [Pa]', 1e10)
    sensor_delay_samples: int = setting(0, 'readings delayed by this many whole samples',
                                        0, 1000)

    def cross_checks(self) -> list[str]:
        """Checks that involve more than one field."""
        out = []
        if self.friction and self.static_friction_n < self.coulomb_friction_n:
            out.append('static_friction_n must be >= coulomb_friction_n')
        if self.relief and self.cavitation and self.relief_pressure_pa <= self.vapour_pressure_pa:
            out.append('relief_pressure_pa must exceed vapour_pressure_pa')
        return out

    @property
    def adc_force_lsb_n(self) -> float:
        """One ADC step of the load cell [N]."""
        return 2.0 * self.force_range_n / (1 << self.adc_bits)

    @property
    def adc_pressure_lsb_pa(self) -> float:
        """One ADC step of a pressure transducer [Pa]."""
        return self.pressure_range_pa / (1 << self.adc_bits)

    def any_state_effect(self) -> bool:
        """Whether an effect changes the plant's differential equations."""
        return any((self.spool_dynamics, self.valve_overlap, self.valve_leakage, self.cavitation,
                    self.relief, self.entrained_air, self.hoses, self.piston_leakage,
                    self.friction, self.sensor_dynamics))


@dataclass(frozen=True)
class PlantProfile:
    """Which plant the simulator is: the defaults every other plant setting starts from."""

    plant_profile: str = setting(PROFILES[0], 'paper (the model of eqs 1-5) | rig (the rig '
                                 'effects on, and the orifice valve)')

    def cross_checks(self) -> list[str]:
        """A known profile."""
        if self.plant_profile not in PROFILES:
            return [f'plant_profile must be one of {", ".join(PROFILES)}, got '
                    f'{self.plant_profile!r}']
        return []


PAPER = RigEffects()
# Every effect on, and the orifice valve (a SimulationSettings switch) with it.
RIG = dataclasses.replace(PAPER, **{f.name: True for f in dataclasses.fields(RigEffects)
                                    if isinstance(f.default, bool)})
RIG_SIMULATION = dataclasses.replace(SimulationSettings(), orifice_valve=True)


def profile_defaults(name: str) -> tuple[SimulationSettings, RigEffects]:
    """The simulation settings and the effects a profile starts from (a file overrides them)."""
    if name == 'paper':
        return SimulationSettings(), PAPER
    if name == 'rig':
        return RIG_SIMULATION, RIG
    raise ParameterError(f'plant must be one of {", ".join(PROFILES)}, got {name!r}')


def profile_parameters(name: str) -> dict[str, Any]:
    """The plant node's parameters that select a profile: ``plant_profile`` and every setting
    the profile changes from the paper's (given after the shared Table 1 file, which sets the
    paper's simulation settings)."""
    sim, effects = profile_defaults(name)
    out: dict[str, Any] = {'plant_profile': name}
    for record, paper in ((sim, SimulationSettings()), (effects, PAPER)):
        for f in dataclasses.fields(record):
            if getattr(record, f.name) != getattr(paper, f.name):
                out[f.name] = getattr(record, f.name)
    return out
