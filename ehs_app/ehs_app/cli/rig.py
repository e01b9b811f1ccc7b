"""``./ehs rig key|init|check``: a rig owner's first day (the key, the rig file, a look at the
rig before any loop closes on it)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ehs_common.parameters import ParameterError

if TYPE_CHECKING:
    from ehs_common.parameters import PlantParameters, SimulationSettings
    from ehs_rig.options import BridgeOptions
    from ehs_rig.safety import SafetyLimits


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command's arguments."""
    r = sub.add_parser('rig', help="a rig's key, its rig file, and the checks before the loop "
                       'closes')
    verbs = r.add_subparsers(dest='verb', required=True)
    k = verbs.add_parser('key', help='make the shared HMAC key (32 random bytes as base64 '
                         'text, mode 600); the I/O box holds the same bytes')
    k.add_argument('--out', required=True, help='the key file to create (never overwritten)')
    k.set_defaults(func=cmd_rig_key)
    i = verbs.add_parser('init', help='write the rig file: every value to set, with its unit '
                         'and how to choose it, the safety limits derived from the geometry')
    i.add_argument('--out', required=True, help='the rig file to write (never overwritten)')
    i.add_argument('--key-file', required=True,
                   help='the shared key (made with `rig key` if it does not exist)')
    i.add_argument('--from', dest='source', default='',
                   help='a ros__parameters YAML with your values so far (e.g. a geometry, or '
                   "`identify`'s output): the file starts from them, the limits follow them")
    i.add_argument('--device', default='', help="the I/O box's HOST:PORT")
    i.add_argument('--bind', default='', help="this PC's HOST:PORT facing the rig")
    i.set_defaults(func=cmd_rig_init)
    c = verbs.add_parser('check', help='idle readings, the link, then the polarity under '
                         'small valve pulses; refused with the reason (run it with no graph '
                         'running: it talks to the box itself)')
    c.add_argument('--params', required=True, help='the rig file')
    c.add_argument('--pulse-v', type=float, default=None, help='polarity pulse [V] (default '
                   '2, or 20 %% of a smaller command limit)')
    c.add_argument('--pulse-s', type=float, default=None, help='each pulse held [s] (0.2)')
    c.add_argument('--max-force-step', type=float, default=None,
                   help='a pulse stops once the force moved this far [N] (300)')
    c.add_argument('--report', default='', help='also write the report to this file')
    c.set_defaults(func=cmd_rig_check)


def cmd_rig_key(a: argparse.Namespace) -> int:
    """Make the shared key."""
    from ehs_rig.rig_file import RigFileError, write_key
    try:
        write_key(Path(a.out))
    except (RigFileError, OSError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    print(f'wrote {a.out} (mode 600): put the same text bytes in the I/O box')
    return 0


def _rig_records(values: dict[str, Any]) -> tuple[PlantParameters, SimulationSettings,
                                                  BridgeOptions, SafetyLimits]:
    """The plant, simulation settings, bridge options and safety limits the rig bridge
    would hold with these values (refused here, by name, not in the first episode)."""
    from ehs_common import topics
    from ehs_common.parameter_files import record_for
    from ehs_common.parameters import PlantParameters, SimulationSettings
    from ehs_rig.options import BridgeOptions
    from ehs_rig.safety import SafetyLimits
    node = topics.BRIDGE_NODE
    return (record_for(PlantParameters(), values, node=node),
            record_for(SimulationSettings(), values, node=node),
            record_for(BridgeOptions(), values, node=node),
            record_for(SafetyLimits(), values, 'safety.', node))


def cmd_rig_init(a: argparse.Namespace) -> int:
    """Write the rig file (and the key if it does not exist)."""
    from ehs_common import topics
    from ehs_common.parameter_files import values_for
    from ehs_episodes.node_parameters import load_checked
    from ehs_rig.options import parse_endpoint
    from ehs_rig.rig_file import RigFileError, rig_file_text, write_key

    out, key = Path(a.out), Path(a.key_file)
    if out.exists():
        print(f'error: {out} exists: edit it, or give another --out', file=sys.stderr)
        return 2
    sections = load_checked(a.source) if a.source else []
    values = {**values_for(sections, topics.BRIDGE_NODE), 'key_file': str(key.resolve())}
    if a.device:
        values['device_host'], values['device_port'] = parse_endpoint(a.device, '--device')
    if a.bind:
        values['bind_host'], values['bind_port'] = parse_endpoint(a.bind, '--bind')
    plant, settings, bridge, limits = _rig_records(values)
    try:
        if not key.exists():
            write_key(key)
            print(f'wrote the key {key} (mode 600): put the same text bytes in the I/O box')
    except (RigFileError, OSError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    out.write_text(rig_file_text(plant, settings, bridge, limits))
    print(f'wrote {out}: set every value for your rig (each line says its unit and how to '
          f'choose it), then `./ehs rig check --params {out}`')
    return 0


def cmd_rig_check(a: argparse.Namespace) -> int:
    """Idle readings, the link, the polarity; 0 when the rig passed, 1 with the finding."""
    import dataclasses

    from ehs_common import topics
    from ehs_common.parameter_files import values_for
    from ehs_common.parameters import validated
    from ehs_episodes.node_parameters import load_checked
    from ehs_rig import rig_protocol as rp
    from ehs_rig.rig_check import CheckReport, CheckSettings, RigCheckError, run_check
    from ehs_rig.rig_driver import UdpDriver

    values = values_for(load_checked(a.params), topics.BRIDGE_NODE)
    _plant, settings, bridge, limits = _rig_records(values)
    changes = {k: v for k, v in (('pulse_v', a.pulse_v), ('pulse_s', a.pulse_s),
                                 ('max_force_step_n', a.max_force_step)) if v is not None}
    if a.pulse_v is None:
        changes['pulse_v'] = min(CheckSettings().pulse_v, 0.2 * limits.command_limit_v)
    check = validated(dataclasses.replace(CheckSettings(), **changes))
    if check.pulse_v > limits.command_limit_v:
        raise ParameterError(f'--pulse-v {check.pulse_v:g} is above safety.command_limit_v '
                             f'{limits.command_limit_v:g}')
    try:
        driver = UdpDriver(rp.load_key(bridge.key_file), (bridge.bind_host, bridge.bind_port),
                           (bridge.device_host, bridge.device_port),
                           max_age_s=bridge.max_age_periods * settings.period_s)
    except (rp.ProtocolError, OSError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    print(f'rig check: the I/O box at {bridge.device_host}:{bridge.device_port}, this PC at '
          f'{bridge.bind_host}:{bridge.bind_port}', flush=True)
    expected = {'force_n': settings.force_noise_std_n, 'p1_pa': settings.pressure_noise_std_pa,
                'p2_pa': settings.pressure_noise_std_pa}
    report: CheckReport | None
    failure: RigCheckError | None = None
    try:
        report = run_check(driver, limits, settings.period_s, expected, check,
                           progress=lambda m: print(f'[rig check] {m}', flush=True))
    except RigCheckError as exc:
        report, failure = exc.report, exc
    finally:
        driver.close()
    text = report.lines() if report is not None else []
    verdict = f'refused ({failure.finding.value}): {failure}' if failure else 'passed'
    print('\n'.join(text))
    if a.report:
        Path(a.report).write_text('\n'.join([*text, f'rig check {verdict}']) + '\n')
    if failure is not None:
        print(f'error: rig check {verdict}', file=sys.stderr)
        return 1
    print('rig check passed: the loop may close on this rig')
    return 0
