"""The C device (``ehs_device/``, the I/O box's side of the protocol in C99) with the plant
simulator answering its hooks: ``sim_device --impl c``.

The protocol's device side (packing, HMAC, the receiver's checks, the watchdog, RESET) runs in
the C library a firmware would link; the physics stays in :class:`PlantSimulator` (one
implementation), reached through the library's hooks: the time, the sensors, the valve and the
rest position. The socket stays in Python, as the POSIX example's stays in its ``main``.
ctypes mirrors the library's structs; :func:`library` checks their sizes against the library's
own ``ehs_struct_size``. No rclpy.
"""
from __future__ import annotations

import ctypes as C
import functools
import math
import os
from pathlib import Path

from llvmlite import binding

from ehs_common.parameters import PlantParameters, SimulationSettings
from ehs_plant_sim.rig_effects import PAPER, RigEffects
from ehs_plant_sim.sim_device import Impairments, SimulatedDevice
from ehs_plant_sim.simulator import PlantFault
from ehs_rig import rig_protocol as rp

# The protocol's device side of sim_device --impl: sim_device.py's, this module's, or this
# module's paced by compiled code (paced_device.py).
IMPLEMENTATIONS = ('python', 'c', 'compiled')
MAX_KEY_BYTES = 64
OFFSET_BUCKETS = 8
# ehs_outcome, in the library's order: the LinkCounters field each one counts in.
OUTCOMES = ('accepted', 'duplicated', 'replayed', 'out_of_order', 'late', 'forged',
            'unauthenticated', 'malformed', 'wrong_source')
EVENT_WATCHDOG_ZERO, EVENT_RELEASED, EVENT_SAFE_HOLD, EVENT_RESET = 1, 2, 4, 8


class Packet(C.Structure):
    _fields_ = [('kind', C.c_uint8), ('flags', C.c_uint16), ('sequence', C.c_uint64),
                ('timestamp_ns', C.c_uint64), ('ref', C.c_uint64), ('a', C.c_double),
                ('b', C.c_double), ('c', C.c_double), ('d', C.c_double), ('ack', C.c_uint64)]


class Config(C.Structure):
    _fields_ = [('key', C.c_uint8 * MAX_KEY_BYTES), ('key_bytes', C.c_size_t),
                ('first_sequence', C.c_uint64), ('watchdog_ns', C.c_uint64),
                ('max_age_ns', C.c_uint64), ('offset_window_ns', C.c_uint64),
                ('voltage_limit_v', C.c_double), ('max_reset_force_n', C.c_double)]


NOW = C.CFUNCTYPE(C.c_uint64, C.c_void_p)
SENSORS = C.CFUNCTYPE(None, C.c_void_p, C.POINTER(C.c_double), C.POINTER(C.c_double),
                      C.POINTER(C.c_double))
VALVE = C.CFUNCTYPE(None, C.c_void_p, C.c_double)
REST = C.CFUNCTYPE(C.c_int, C.c_void_p, C.c_double)


class Hooks(C.Structure):
    _fields_ = [('now_ns', NOW), ('read_sensors', SENSORS), ('write_valve', VALVE),
                ('rest', REST), ('ctx', C.c_void_p)]


class Counters(C.Structure):
    _fields_ = [('by_outcome', C.c_uint64 * len(OUTCOMES)), ('lost', C.c_uint64),
                ('restarts', C.c_uint64)]


class Filter(C.Structure):
    _fields_ = [('highest', C.c_int64), ('seen', C.c_uint64),
                ('bucket_min', C.c_int64 * OFFSET_BUCKETS),
                ('bucket_index', C.c_uint64 * OFFSET_BUCKETS),
                ('bucket_used', C.c_uint8 * OFFSET_BUCKETS), ('counters', Counters),
                ('offset_ns', C.c_int64)]


class Device(C.Structure):
    _fields_ = [('config', Config), ('hooks', Hooks), ('filter', Filter),
                ('sequence', C.c_uint64), ('sample', C.c_uint64), ('command_v', C.c_double),
                ('voltage_v', C.c_double), ('last_command_ns', C.c_uint64),
                ('have_command', C.c_int), ('watchdog_on', C.c_int), ('safe_hold_on', C.c_int),
                ('reset_done', C.c_int), ('reset_ack', C.c_uint64), ('last_reset', C.c_uint64),
                ('commands', C.c_uint64), ('events', C.c_uint32)]


Bytes = C.c_uint8 * rp.PACKET_SIZE


class DeviceLibraryError(RuntimeError):
    """The C library is missing or does not match these bindings; the message says why."""


def library_path() -> Path:
    """Where the set-up installed ``libehs_device.so`` (a plain CMake package of the colcon
    workspace: found under the workspace's install prefix, not in the ament index)."""
    for prefix in os.environ.get('COLCON_PREFIX_PATH', '').split(os.pathsep):
        path = Path(prefix) / 'ehs_device' / 'lib' / 'libehs_device.so'
        if prefix and path.is_file():
            return path
    raise DeviceLibraryError('the C device library is not built (no ehs_device/lib/'
                             'libehs_device.so under COLCON_PREFIX_PATH): run ./ehs setup')


@functools.cache
def library() -> C.CDLL:
    """The C device library, its functions typed, its structs' sizes checked."""
    lib = C.CDLL(str(library_path()))
    lib.ehs_struct_size.restype = C.c_size_t
    lib.ehs_struct_size.argtypes = [C.c_int]
    for i, mirror in enumerate((Packet, Config, Hooks, Filter, Device)):
        if lib.ehs_struct_size(i) != C.sizeof(mirror):
            raise DeviceLibraryError(f'{mirror.__name__} is {C.sizeof(mirror)} bytes here and '
                                     f'{lib.ehs_struct_size(i)} in the library: rebuild it '
                                     f'(./ehs setup) or update ehs_plant_sim/c_device.py')
    lib.ehs_pack.argtypes = [C.POINTER(Packet), C.c_char_p, C.c_size_t, Bytes]
    lib.ehs_pack.restype = None
    lib.ehs_hmac_sha256.argtypes = [C.c_char_p, C.c_size_t, C.c_char_p, C.c_size_t,
                                    C.c_uint8 * 32]
    lib.ehs_hmac_sha256.restype = None
    lib.ehs_filter_init.argtypes = [C.POINTER(Filter)]
    lib.ehs_filter_init.restype = None
    lib.ehs_filter_accept.argtypes = [C.POINTER(Filter), C.c_char_p, C.c_size_t, C.c_char_p,
                                      C.c_size_t, C.c_int, C.c_uint64, C.c_uint64, C.c_uint64,
                                      C.POINTER(Packet)]
    lib.ehs_filter_accept.restype = C.c_int
    lib.ehs_device_config_init.argtypes = [C.POINTER(Config), C.c_char_p, C.c_size_t,
                                           C.c_uint64]
    lib.ehs_device_config_init.restype = C.c_int
    lib.ehs_device_init.argtypes = [C.POINTER(Device), C.POINTER(Config), C.POINTER(Hooks)]
    lib.ehs_device_init.restype = None
    lib.ehs_device_receive.argtypes = [C.POINTER(Device), C.c_char_p, C.c_size_t, C.c_int]
    lib.ehs_device_receive.restype = C.c_int
    lib.ehs_device_tick.argtypes = [C.POINTER(Device), Bytes]
    lib.ehs_device_tick.restype = None
    lib.ehs_device_take_events.argtypes = [C.POINTER(Device)]
    lib.ehs_device_take_events.restype = C.c_uint32
    return lib


@functools.cache
def load_symbols() -> None:
    """The C library's symbols into the process, for compiled code's calls to it (numba
    intrinsics resolve them when the code loads; its structs' sizes are checked first)."""
    library()
    binding.load_library_permanently(str(library_path()))


def pack(packet: rp.Packet, key: bytes) -> bytes:
    """``packet``'s datagram as the C library packs it (rp.encode's twin)."""
    out = Bytes()
    library().ehs_pack(C.byref(Packet(*packet)), key, len(key), out)
    return bytes(out)


def hmac_sha256(key: bytes, data: bytes) -> bytes:
    """The C library's HMAC-SHA256 of ``data``."""
    out = (C.c_uint8 * 32)()
    library().ehs_hmac_sha256(key, len(key), data, len(data), out)
    return bytes(out)


def counters_of(c: Counters) -> rp.LinkCounters:
    """The C receiver's counters as the bridge's record."""
    return rp.LinkCounters(**{n: c.by_outcome[i] for i, n in enumerate(OUTCOMES)},
                           lost=c.lost, restarts=c.restarts)


class CDevice(SimulatedDevice):
    """:class:`SimulatedDevice` with its protocol side in the C library (see the module)."""

    def __init__(self, key: bytes, bind: tuple[str, int] = rp.DEVICE_ADDRESS,
                 bridge: tuple[str, int] = rp.BRIDGE_ADDRESS, watchdog_s: float = 0.02,
                 params: PlantParameters | None = None,
                 settings: SimulationSettings | None = None,
                 impairments: Impairments | None = None,
                 effects: RigEffects = PAPER, clock_ppm: float = 0.0) -> None:
        impairments = impairments or Impairments()
        if impairments != Impairments():
            raise ValueError('impairments are the Python device\'s test features: use '
                             '--impl python for them')
        if not rp.MIN_KEY_BYTES <= len(key) <= MAX_KEY_BYTES:
            raise rp.ProtocolError(f'the C device holds keys of {rp.MIN_KEY_BYTES} to '
                                   f'{MAX_KEY_BYTES} bytes, this one is {len(key)}')
        super().__init__(key, bind, bridge, watchdog_s, params, settings, impairments, effects,
                         clock_ppm)
        lib = self._lib = library()
        cfg = Config()
        lib.ehs_device_config_init(C.byref(cfg), key, len(key), rp._first_sequence())
        cfg.watchdog_ns = round(watchdog_s * 1e9)
        cfg.max_age_ns = round(self._filter.max_age_s * 1e9)
        cfg.voltage_limit_v = self.sim.settings.voltage_limit_v
        cfg.max_reset_force_n = self.sim.params.max_force_n
        self._now_ns = 0  # what the now_ns hook answers: set before each call into C
        # (kept referenced: the library holds only the function pointers)
        self._hooks = Hooks(NOW(self._hook_now), SENSORS(self._hook_sensors),
                            VALVE(self._hook_valve), REST(self._hook_rest), None)
        self._dev = Device()
        lib.ehs_device_init(C.byref(self._dev), C.byref(cfg), C.byref(self._hooks))
        self._out = Bytes()

    @property
    def counters(self) -> rp.LinkCounters:
        return counters_of(self._dev.filter.counters)

    # The hooks: exceptions cannot cross into C, so each one answers what it can.
    def _hook_now(self, _ctx: int) -> int:
        return self._now_ns

    def _hook_sensors(self, _ctx: int, force: C._Pointer[C.c_double],
                      p1: C._Pointer[C.c_double], p2: C._Pointer[C.c_double]) -> None:
        s = self.sim.measure()
        force[0], p1[0], p2[0] = s.force_n, s.p1_pa, s.p2_pa

    def _hook_valve(self, _ctx: int, voltage_v: float) -> None:
        self.voltage_v = voltage_v
        try:
            self.sim.advance(self.valve_sign * voltage_v)
        except PlantFault:
            self.plant_faults += 1  # the piston hit an end stop: put it back at rest, go on
            self.sim.reset(0.0)

    def _hook_rest(self, _ctx: int, force_n: float) -> int:
        self.sim.reset(force_n)
        return 0

    def tick(self, now_s: float) -> None:
        """One period: the C device's receive and tick, the plant answering its hooks."""
        self._receive(now_s)
        self._now_ns = self._stamp_ns(now_s)
        self._lib.ehs_device_tick(C.byref(self._dev), self._out)
        self.sample, self.commands = self._dev.sample, self._dev.commands
        self._events(now_s)
        self._sendto(bytes(self._out))

    def _receive(self, now_s: float) -> None:
        while True:
            try:
                data, source = self._sock.recvfrom(2048)
            except (BlockingIOError, OSError):
                return
            self._now_ns = self._stamp_ns(now_s)
            self._lib.ehs_device_receive(C.byref(self._dev), data, len(data),
                                         int((source[0], source[1]) == self._bridge))
            self._events(now_s)

    def _events(self, now_s: float) -> None:
        self._dispatch(self._lib.ehs_device_take_events(C.byref(self._dev)), now_s)

    def _dispatch(self, events: int, now_s: float) -> None:
        """The library's event bits, reported as the Python device reports them."""
        if events & EVENT_SAFE_HOLD:
            self._zeroed(now_s, 'bridge safe hold')
        if events & EVENT_WATCHDOG_ZERO:
            self._zeroed(now_s, 'device watchdog')
        if events & EVENT_RELEASED and self.on_release is not None:
            self.on_release(now_s)
        if events & EVENT_RESET:
            self.voltage_v = 0.0


def c_filter_accept(f: Filter, key: bytes, data: bytes, from_peer: bool, now_ns: int,
                    max_age_s: float = math.inf, window_s: float = rp.OFFSET_WINDOW_S
                    ) -> tuple[str, rp.Packet | None]:
    """The C receiver's verdict on one datagram (its outcome's name, and the packet if
    accepted): for tests that hold it against :class:`rp.PacketFilter`."""
    out = Packet()
    max_age_ns = 2**64 - 1 if math.isinf(max_age_s) else round(max_age_s * 1e9)
    o = library().ehs_filter_accept(C.byref(f), key, len(key), data, len(data),
                                    int(from_peer), now_ns, max_age_ns, round(window_s * 1e9),
                                    C.byref(out))
    name = OUTCOMES[o]
    if name != 'accepted':
        return name, None
    return name, rp.Packet(out.kind, out.flags, out.sequence, out.timestamp_ns, out.ref,
                           out.a, out.b, out.c, out.d, out.ack)
