"""``rig init``'s rig file: every value a rig owner must set, each with its unit and how to
choose it, the safety limits derived from the geometry and ratings by stated rules. No rclpy.

The file is an ordinary ``ros__parameters`` YAML: ``/**`` (every node: the model the observer
and the controller hold, the period, the sensors' noise) and ``/**/rig_bridge`` (the network,
the key, the safety supervisor). Every rig command takes it as ``--params rig.yaml``.
"""
from __future__ import annotations

import base64
import dataclasses
import os
from pathlib import Path

from ehs_common import topics
from ehs_common.parameters import PlantParameters, SimulationSettings, yaml_scalar
from ehs_rig import rig_protocol as rp
from ehs_rig.options import BridgeOptions
from ehs_rig.safety import SafetyLimits

# How to choose each value (its unit is in its record's doc, printed beside it).
HOW: dict[str, str] = {
    'bulk_modulus_pa': "the oil's effective value with hoses and air (0.8-1.6e9); "
                       '`./ehs identify` fits it',
    'viscous_damping_n_s_per_m': "the rod seals' and the load's; `./ehs identify` fits it",
    'area_head_m2': "the cylinder data sheet: pi/4 bore^2",
    'area_rod_m2': 'the cylinder data sheet: pi/4 (bore^2 - rod^2)',
    'volume_head_m3': 'head chamber at mid-stroke plus the hose and manifold to the valve',
    'volume_rod_m3': 'rod chamber at mid-stroke plus the hose and manifold to the valve',
    'piston_mass_kg': 'piston, rod and the moving part of the load',
    'valve_flow_gain_m3_per_s_v': "rated flow / (rated command) at the valve's rated drop; "
                                  '`./ehs identify` fits it',
    'spring_stiffness_n_per_m': 'the load (specimen) stiffness: force over deflection',
    'stroke_m': 'travel either side of mid-stroke before the end stops, less a margin',
    'period_s': "must equal the I/O box's sample period (`rig check` measures it)",
    'voltage_limit_v': "the valve amplifier's rated command",
    'force_noise_std_n': "the load cell's noise at rest (`rig check` measures it)",
    'pressure_noise_std_pa': "the transducers' noise at rest (`rig check` measures it)",
    'bind_host': "this PC's address on the network that faces the rig (never 0.0.0.0)",
    'bind_port': 'the port the I/O box sends to',
    'device_host': "the I/O box's address",
    'device_port': "the I/O box's port",
    'key_file': 'made by `./ehs rig key`; the same bytes in the I/O box',
    'max_age_periods': 'a reading older than this is stale; one period leaves the link the '
                       "period's remainder",
    'device_silent_s': 'a reset needs the box heard within this',
    'heartbeat_s': "0 V between episodes this often: well inside the box's watchdog",
    'reset_retry_s': 'several retries fit in reset_timeout_s',
    'reset_timeout_s': 'longer than the box takes to come to rest (homing, pressurising)',
    'safety.p1_min_pa': 'gauge pressure: a reading below about -1e5 is a failed sensor',
    'safety.p2_min_pa': 'gauge pressure: a reading below about -1e5 is a failed sensor',
    'safety.p1_max_pa': 'the lowest rating of cylinder, hoses and transducer on the head side',
    'safety.p2_max_pa': 'the lowest rating of cylinder, hoses and transducer on the rod side',
    'safety.force_rate_window_s': 'ten periods or more: the rate of noise falls with it',
    'safety.measurement_timeout_periods': "about the I/O box's own watchdog",
    'safety.command_timeout_periods': "about the I/O box's own watchdog",
}
PLANT_FIELDS = [f.name for f in dataclasses.fields(PlantParameters)]
RIG_SETTINGS = ('period_s', 'voltage_limit_v', 'force_noise_std_n', 'pressure_noise_std_pa')
NETWORK = ('bind_host', 'bind_port', 'device_host', 'device_port', 'key_file',
           'max_age_periods', 'device_silent_s', 'heartbeat_s', 'reset_retry_s',
           'reset_timeout_s')


class RigFileError(ValueError):
    """A rig file or key that cannot be written as asked."""


def derived_limits(plant: PlantParameters, settings: SimulationSettings,
                   base: SafetyLimits) -> tuple[SafetyLimits, dict[str, str]]:
    """The safety limits the geometry and ratings give, and the rule behind each one derived
    (the rest keep ``base``'s values, with :data:`HOW` to choose them)."""
    force = 0.95 * plant.max_force_n
    # The fastest force the valve can make against the load: full flow into the head end,
    # all of it moving the piston (compressibility only slows it).
    valve_rate = (plant.spring_stiffness_n_per_m * plant.valve_flow_gain_m3_per_s_v
                  * settings.voltage_limit_v / plant.area_head_m2)
    limits = dataclasses.replace(base, force_limit_n=force,
                                 command_limit_v=settings.voltage_limit_v)
    rules = {
        'safety.force_limit_n': f'0.95 x spring_stiffness x stroke = 0.95 x '
                                f'{plant.max_force_n:g} N (the force at the end stops)',
        'safety.command_limit_v': 'voltage_limit_v (the valve rating)',
        'safety.force_rate_limit_n_per_s': f'well above what the valve can drive, ks Kv '
                                           f'Umax / A1 = {valve_rate:.4g} N/s here, and '
                                           "above the noise's rate; below a sensor jump",
    }
    return limits, rules


def rig_file_text(plant: PlantParameters, settings: SimulationSettings,
                  bridge: BridgeOptions, base_limits: SafetyLimits) -> str:
    """The rig file for these values, commented (the safety limits derived, see
    :func:`derived_limits`)."""
    limits, rules = derived_limits(plant, settings, base_limits)

    def line(name: str, value: object, doc: str) -> str:
        why = rules.get(name) or HOW.get(name, '')
        return f'    {name}: {yaml_scalar(value)}  # {doc}' + (f'; {why}' if why else '')

    def docs(record: type) -> dict[str, str]:
        return {f.name: f.metadata['bound'].doc for f in dataclasses.fields(record)}

    plant_doc, sim_doc = docs(PlantParameters), docs(SimulationSettings)
    bridge_doc, safety_doc = docs(BridgeOptions), docs(SafetyLimits)
    out = ['# The rig file (written by `./ehs rig init`): set every value for your rig, then',
           '# `./ehs rig check --params rig.yaml` before any loop closes, and pass',
           '# `--params rig.yaml` to every rig command. SI units throughout; pressures gauge.',
           '/**:', '  ros__parameters:',
           '    # The model the observer and the controller hold (eqs 1-5; Table 1 defaults)']
    out += [line(n, getattr(plant, n), plant_doc[n]) for n in PLANT_FIELDS]
    out.append('    # The period and the sensors (the observer and the checks expect these)')
    out += [line(n, getattr(settings, n), sim_doc[n]) for n in RIG_SETTINGS]
    out += [f'/**/{topics.BRIDGE_NODE}:', '  ros__parameters:', '    # The link to the I/O box']
    out += [line(n, getattr(bridge, n), bridge_doc[n]) for n in NETWORK]
    out.append('    # The supervisor: the valve gets 0 V, latched, past any of these')
    out += [line(f'safety.{f.name}', getattr(limits, f.name), safety_doc[f.name])
            for f in dataclasses.fields(SafetyLimits)]
    return '\n'.join(out) + '\n'


def write_key(path: Path) -> None:
    """A new shared key: 32 random bytes as base64 text (the key is that text's bytes, as
    :func:`~ehs_rig.rig_protocol.load_key` reads it), mode 600; an existing file is kept."""
    if path.exists():
        raise RigFileError(f'{path} exists: a rig keeps its key (delete it to make a new one, '
                           'and put the new one in the I/O box)')
    text = base64.b64encode(os.urandom(32)) + b'\n'
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, 'wb') as f:
        f.write(text)
    rp.load_key(path)  # what every reader will check
