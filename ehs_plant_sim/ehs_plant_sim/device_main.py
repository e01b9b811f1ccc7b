"""``sim_device``: a simulated rig I/O box on loopback, its protocol side in Python
(:mod:`ehs_plant_sim.sim_device`) or in the C library (:mod:`ehs_plant_sim.c_device`), paced
by Python or by compiled code (:mod:`ehs_plant_sim.paced_device`).

Run it alone: ``ros2 run ehs_plant_sim sim_device --key-file KEY`` (``--help`` for more).
"""
from __future__ import annotations

import argparse
import dataclasses
import gc

from ehs_common.parameters import validated
from ehs_common.scheduling import apply_process_priority
from ehs_plant_sim.c_device import IMPLEMENTATIONS, CDevice, DeviceLibraryError
from ehs_plant_sim.plant_file import plant_records_from_file
from ehs_plant_sim.rig_effects import PROFILES
from ehs_plant_sim.sim_device import BRIDGE_ADDRESS, DEVICE_ADDRESS, SimulatedDevice
from ehs_rig import rig_protocol as rp
from ehs_rig.options import parse_endpoint


def main(argv: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_plant_sim sim_device --key-file KEY``."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].replace('``', ''))
    ap.add_argument('--key-file', required=True, help='shared HMAC key (chmod 600)')
    ap.add_argument('--bind', default='%s:%d' % DEVICE_ADDRESS, help='device address HOST:PORT')
    ap.add_argument('--bridge', default='%s:%d' % BRIDGE_ADDRESS, help='bridge address HOST:PORT')
    ap.add_argument('--watchdog-ms', type=float, default=20.0,
                    help='0 V after this long without a command [ms]')
    ap.add_argument('--period-ms', type=float, default=1.0, help='sample period [ms]')
    ap.add_argument('--noise', action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--initial-force', type=float, default=0.0, help='[N]')
    ap.add_argument('--plant', choices=PROFILES, default=PROFILES[0],
                    help='plant profile: paper (eqs 1-5) or rig (the rig effects on)')
    ap.add_argument('--clock-ppm', type=float, default=0.0,
                    help="the device's clock runs this many ppm fast (negative: slow) of the "
                    "host's, as an I/O box's crystal off its nominal")
    ap.add_argument('--impl', choices=IMPLEMENTATIONS, default=IMPLEMENTATIONS[0],
                    help="the protocol's device side: python (this module), c (the C99 "
                    "library of ehs_device, the plant answering its hooks) or compiled (the "
                    "C library paced by compiled code, off the GIL: ticks on time)")
    ap.add_argument('--reversed-valve', action='store_true',
                    help='a miswired valve: the plant gets the negative of each command (what '
                    '`./ehs rig check` must refuse)')
    ap.add_argument('--params', default='',
                    help="a ros__parameters YAML: the plant_sim node's values on top of the "
                    "profile (a stand-in rig that differs from the nodes' model)")
    args = ap.parse_args(argv)
    if refused := apply_process_priority():
        print(f'warning: {refused}', flush=True)
    try:
        plant = plant_records_from_file(args.params, args.plant)
        key = rp.load_key(args.key_file)
        kind = _device_class(args.impl)
        dev = kind(key, parse_endpoint(args.bind, '--bind'),
                   parse_endpoint(args.bridge, '--bridge'), args.watchdog_ms * 1e-3,
                   params=plant.plant, settings=validated(dataclasses.replace(
                       plant.simulation, period_s=args.period_ms * 1e-3, noise=args.noise,
                       seed=args.seed)), effects=plant.effects, clock_ppm=args.clock_ppm)
    except (rp.ProtocolError, OSError, ValueError, DeviceLibraryError) as exc:
        raise SystemExit(f'error: {exc}') from None  # (ParameterError is a ValueError)
    dev.sim.reset(args.initial_force)
    dev.valve_sign = -1.0 if args.reversed_valve else 1.0
    # CLOCK_MONOTONIC is one clock for every process: tests compare these with kill times.
    dev.on_zero = lambda t, why: print(f'valve at 0 V at monotonic {t:.6f} s ({why})',
                                       flush=True)
    dev.on_release = lambda t: print(f'valve released at monotonic {t:.6f} s (released: '
                                     'commands again)', flush=True)
    print(f'simulated device ({args.impl}) on {args.bind}, bridge {args.bridge}, watchdog '
          f'{args.watchdog_ms:g} ms' + (', valve reversed' if args.reversed_valve else ''),
          flush=True)
    gc.collect()
    gc.freeze()  # no full collection over the start-up objects in the middle of a period
    try:
        dev.run()
    except KeyboardInterrupt:
        pass
    finally:
        dev.close()


def _device_class(impl: str) -> type[SimulatedDevice]:
    """The device of ``--impl`` (the compiled one imported only when asked: its hooks load
    from numba's cache at import)."""
    if impl == 'compiled':
        from ehs_plant_sim.paced_device import PacedDevice
        return PacedDevice
    return CDevice if impl == 'c' else SimulatedDevice


if __name__ == '__main__':
    main()
