"""The C device paced by compiled code: ``sim_device --impl compiled``, a stand-in I/O box that
ticks on time.

:class:`CDevice` with its periods run by :func:`run_paced`, compiled with ``nogil=True``: the
device's thread sleeps to each absolute CLOCK_MONOTONIC deadline, receives what the bridge sent
(``recv``, MSG_DONTWAIT, on a socket connected to the bridge), passes it to
:c:func:`ehs_device_receive`, runs :c:func:`ehs_device_tick` and sends the MEASUREMENT it packed,
all without the GIL, the way the I/O box's timer interrupt would. The protocol's device side is
the C library's (one implementation); the library's hooks are numba ``cfunc`` callbacks that
advance the plant with the simulator's own compiled kernels (:func:`rk4_advance`,
:func:`sensor_outputs`, :func:`saturate_command`) and add the simulator's own seeded noise
(:meth:`PlantSimulator.noise_rows`, drawn by Python a block at a time). The devices paced by
Python run Python in every period, where a collection or an import can delay a tick (the
bridge's rows of 2026-12-20 in docs/live.md); this one runs none there.

What needs Python returns to it between periods, with the next deadline kept: a RESET (the rig
put at rest by :meth:`PlantSimulator.reset` before the next period), the library's events (the
device's watchdog, a safe hold: ``on_zero``, ``on_release``), a plant fault and a refill of the
noise block. The sensors must be plain (no ADC, no sensor delay: those are the Python sensor
chain's): another profile is refused. No rclpy.
"""
from __future__ import annotations

import copy
import ctypes as C
import math
import os
import time
from enum import IntEnum
from typing import Any

import numpy as np
from numba import carray, cfunc, njit, types

from ehs_common.rt_os import ADDRESS, MSG_DONTWAIT, extern, now_ns, recv, send, sleep_until
from ehs_plant_sim import c_device as cd
from ehs_plant_sim.dynamics import (
    N_COEFFS,
    N_STATES,
    integrator_of,
    rk4_advance,
    sensor_outputs,
)
from ehs_plant_sim.simulator import saturate_command
from ehs_rig import rig_protocol as rp

ehs_device_receive: Any = extern('ehs_device_receive', types.int32, (
    ADDRESS, ADDRESS, types.uint64, types.int32))
ehs_device_tick: Any = extern('ehs_device_tick', types.void, (ADDRESS, ADDRESS))
ehs_device_take_events: Any = extern('ehs_device_take_events', types.uint32, (ADDRESS,))


class W(IntEnum):
    """The int64 words at the start of the hooks' context (shared by the loop and Python)."""

    NOW_NS = 0        # the device's clock for the hooks: set before each call into C [ns]
    NEXT_NS = 1       # the next period's deadline (CLOCK_MONOTONIC) [ns]
    STOP = 2          # Python asks the loop to return
    NOISE_AT = 3      # the next noise row of the block
    NOISE_ROWS = 4    # the rows the block holds
    REST_ASKED = 5    # a RESET asked the rig to rest (at F.REST_FORCE_N)
    FAULTS = 6        # plant faults (the piston left its stroke) since Python last looked
    FRESH_NOISE = 7   # the next reading adds F.FRESH (a fault restarted the noise)
    EVENTS = 8        # the library's event bits since Python last looked
    TICKS = 9         # plant periods advanced since Python last looked
    LAG = 10          # the plant's integrator settings (PlantSimulator's)
    ORIFICE = 11
    STEPS = 12
    FX = 13


class F(IntEnum):
    """The float64 scalars after the words; the plant's arrays follow them (offsets below)."""

    VALVE_SIGN = 0    # -1: a miswired valve
    LIMIT_V = 1       # the valve's command limit [V]
    DT_S = 2          # the RK4 step [s]
    STROKE_M = 3      # the piston's stroke [m]
    REST_FORCE_N = 4  # the force a RESET asked the rig to rest at [N]
    CLOCK_PPM = 5     # the device's clock runs this many ppm fast of the host's


class Pause(IntEnum):
    """Why :func:`run_paced` returned to Python."""

    STOPPED = 0  # asked to, or its time is up
    REST = 1     # a RESET: put the rig at rest before the next period
    EVENTS = 2   # the library raised events, or the plant faulted
    NOISE = 3    # the noise block is used up


N_WORDS, N_SCALARS, NOISE_BLOCK = 16, 8, 1024
# Offsets into the float64 part: the plant's state, its coefficients, the rest state at 0 N,
# the first noise row after a restart, the noise-free reading, the noise block.
X = N_SCALARS
COEFFS = X + N_STATES
REST0 = COEFFS + N_COEFFS
FRESH = REST0 + N_STATES
READING = FRESH + 3
NOISE = READING + 3
N_FLOATS = NOISE + 3 * NOISE_BLOCK
CONTEXT_BYTES = 8 * (N_WORDS + N_FLOATS)


@njit(cache=True, inline='always')
def _context(ctx: Any) -> tuple[np.ndarray, np.ndarray]:
    """The hooks' context (the address :class:`PacedDevice` gave the library) as its words and
    its floats."""
    b = carray(ctx, (CONTEXT_BYTES,), np.uint8)
    return b[:8 * N_WORDS].view(np.int64), b[8 * N_WORDS:].view(np.float64)


# The C library's hooks (ehs_device_hooks), called from ehs_device_receive and _tick.
_cpointer: Any = types.CPointer  # (numba's types carry no annotations)
_F64P = _cpointer(types.float64)


@cfunc(types.uint64(types.voidptr), cache=True)
def hook_now(ctx: Any) -> int:
    w, _ = _context(ctx)
    return int(w[W.NOW_NS])


@cfunc(types.void(types.voidptr, _F64P, _F64P, _F64P), cache=True)
def hook_sensors(ctx: Any, force: Any, p1: Any, p2: Any) -> None:
    """PlantSimulator.measure: the noise-free reading plus the next noise row."""
    w, f = _context(ctx)
    r = f[READING:READING + 3]
    sensor_outputs(f[X:X + N_STATES], f[COEFFS:COEFFS + N_COEFFS], w[W.FX], r)
    if w[W.FRESH_NOISE] != 0:
        n = f[FRESH:FRESH + 3]
        w[W.FRESH_NOISE] = 0
    else:
        j = NOISE + 3 * w[W.NOISE_AT]
        n = f[j:j + 3]
        w[W.NOISE_AT] += 1
    force[0], p1[0], p2[0] = r[0] + n[0], r[1] + n[1], r[2] + n[2]


@cfunc(types.void(types.voidptr, types.float64), cache=True)
def hook_valve(ctx: Any, voltage_v: float) -> None:
    """PlantSimulator.advance for the coming period; a fault puts the rig back at rest at 0 N
    and restarts the noise (as CDevice's hook does with PlantSimulator.reset)."""
    w, f = _context(ctx)
    x = f[X:X + N_STATES]
    v = saturate_command(f[F.VALVE_SIGN] * voltage_v, f[F.LIMIT_V])
    w[W.TICKS] += 1
    if not rk4_advance(x, v, f[COEFFS:COEFFS + N_COEFFS], w[W.LAG] != 0, w[W.ORIFICE] != 0,
                       f[F.DT_S], w[W.STEPS], f[F.STROKE_M], w[W.FX]):
        w[W.FAULTS] += 1
        x[:] = f[REST0:REST0 + N_STATES]
        w[W.FRESH_NOISE] = 1


@cfunc(types.int32(types.voidptr, types.float64), cache=True)
def hook_rest(ctx: Any, force_n: float) -> int:
    """Noted for Python, which rests the rig before the next period (the loop returns)."""
    w, f = _context(ctx)
    f[F.REST_FORCE_N] = force_n
    w[W.REST_ASKED] = 1
    return 0


@njit(cache=True, inline='always')
def _stamp(t_ns: int, ppm: float) -> int:
    """CLOCK_MONOTONIC ``t_ns`` on the device's own clock [ns]."""
    return t_ns if ppm == 0.0 else t_ns + int(round(t_ns * ppm * 1e-6))


@njit(cache=True, nogil=True)
def run_paced(dev: np.ndarray, ctx: np.ndarray, fd: int, until_ns: int, period_ns: int,
              rx: np.ndarray, tx: np.ndarray) -> int:
    """The device's periods from ``ctx``'s NEXT_NS until a :class:`Pause`: at each deadline
    receive every datagram waiting (``recv`` on ``fd``, connected to the bridge), tick the C
    device ``dev`` (an ``ehs_device`` in an array) and send its MEASUREMENT. A period more than
    ten periods late starts the count again from now (the machine stalled), as the Python
    device does."""
    ts = np.zeros(2, dtype=np.int64)
    w = ctx[:N_WORDS]
    ppm = ctx.view(np.float64)[N_WORDS + F.CLOCK_PPM]
    while True:
        sleep_until(ts, w[W.NEXT_NS])
        now = now_ns(ts)
        if w[W.STOP] != 0 or now >= until_ns:
            return Pause.STOPPED.value
        w[W.NOW_NS] = _stamp(now, ppm)
        while True:
            n = recv(fd, rx, len(rx), MSG_DONTWAIT)
            if n <= 0:
                break  # (nothing waiting; or ECONNREFUSED: no bridge bound yet)
            ehs_device_receive(dev, rx, n, 1)
            if w[W.REST_ASKED] != 0:
                return Pause.REST.value  # (this period's tick follows, after the rest)
        ehs_device_tick(dev, tx)
        send(fd, tx, len(tx), MSG_DONTWAIT)  # (refused: nobody listens yet; a box sends on)
        w[W.NEXT_NS] += period_ns
        if w[W.NEXT_NS] < now - 10 * period_ns:
            w[W.NEXT_NS] = now
        w[W.EVENTS] |= ehs_device_take_events(dev)
        if w[W.EVENTS] != 0 or w[W.FAULTS] != 0:
            return Pause.EVENTS.value
        if w[W.NOISE_AT] >= w[W.NOISE_ROWS]:
            return Pause.NOISE.value


class PacedDevice(cd.CDevice):
    """:class:`CDevice` whose periods run in compiled code on time (see the module)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """:class:`CDevice`'s arguments (its defaults, not a copy of them)."""
        super().__init__(*args, **kwargs)
        if not self.sim.plain_sensors:
            raise ValueError('the compiled device reads plain sensors: the rig\'s ADC and '
                             'sensor delay are the Python device\'s (--impl c or python)')
        cd.load_symbols()
        # The device's struct in an array the compiled calls take, its hooks the cfuncs.
        self._dev_words = np.zeros(-(-C.sizeof(cd.Device) // 8), dtype=np.int64)
        dev = cd.Device.from_buffer(self._dev_words.data)
        C.memmove(C.addressof(dev), C.addressof(self._dev), C.sizeof(cd.Device))
        self._ctx = np.zeros(N_WORDS + N_FLOATS, dtype=np.int64)
        hooks: Any = (hook_now, hook_sensors, hook_valve, hook_rest)  # (numba's cfuncs)
        dev.hooks = cd.Hooks(*(kind(h.address) for kind, h in zip(
            (cd.NOW, cd.SENSORS, cd.VALVE, cd.REST), hooks, strict=True)), self._ctx.ctypes.data)
        self._dev = dev
        self._w, self._f = self._ctx[:N_WORDS], self._ctx[N_WORDS:].view(np.float64)
        self._sock.connect(self._bridge)  # (recv takes the bridge's datagrams only)
        self._rx = np.zeros(2048, dtype=np.uint8)
        self._tx = np.zeros(rp.PACKET_SIZE, dtype=np.uint8)

    def stop(self) -> None:
        super().stop()
        self._w[W.STOP] = 1

    def run(self, duration_s: float = math.inf) -> None:
        """Sample, send and apply commands every period until stopped (or ``duration_s``)."""
        w, f, sim = self._w, self._f, self.sim
        start = time.monotonic_ns()
        until = start + round(duration_s * 1e9) if math.isfinite(duration_s) else 2**62
        period_ns = round(self.period_s * 1e9)
        self._put_settings()
        self._put_plant()
        w[W.NEXT_NS], w[W.STOP] = start, int(self._stop.is_set())
        while True:
            pause = Pause(run_paced(self._dev_words, self._ctx, self._sock.fileno(), until,
                                    period_ns, self._rx, self._tx))
            sim.x[:] = f[X:X + N_STATES]
            sim.sample += int(w[W.TICKS])
            w[W.TICKS] = 0
            self.sample, self.commands = self._dev.sample, self._dev.commands
            self.voltage_v = self._dev.voltage_v
            if pause == Pause.STOPPED:
                return
            if w[W.FAULTS]:
                self.plant_faults += int(w[W.FAULTS])
                w[W.FAULTS] = 0
                sim.reset(0.0)
                sim.noise_rows(1)  # (the fresh row the hook took: F.FRESH)
                self._put_plant()
            if w[W.REST_ASKED]:
                w[W.REST_ASKED] = 0
                sim.reset(float(f[F.REST_FORCE_N]))
                self._put_plant()
            if w[W.EVENTS]:
                self._dispatch(int(w[W.EVENTS]), time.monotonic())
                w[W.EVENTS] = 0
            if w[W.NOISE_AT] >= w[W.NOISE_ROWS]:
                self._refill_noise()

    def _put_settings(self) -> None:
        """The plant's coefficients and integrator, the valve's sign, the clock's rate, and
        what a fault's reset gives (the rest at 0 N, the restarted noise's first row) into the
        context, before the first period (none of them changes while the device runs)."""
        w, f, sim = self._w, self._f, self.sim
        f[COEFFS:COEFFS + N_COEFFS] = sim.coefficients
        i = integrator_of(sim.params, sim.settings, sim.effects)
        w[W.LAG], w[W.ORIFICE], w[W.STEPS], w[W.FX] = int(i.lag), int(i.orifice), i.steps, \
            i.effects
        f[F.VALVE_SIGN], f[F.LIMIT_V], f[F.DT_S] = self.valve_sign, i.voltage_limit_v, i.dt_s
        f[F.STROKE_M], f[F.CLOCK_PPM] = i.stroke_m, self.clock_ppm
        rest = copy.deepcopy(sim)
        rest.reset(0.0)
        f[REST0:REST0 + N_STATES] = rest.x
        f[FRESH:FRESH + 3] = rest.noise_rows(1)[0]

    def _put_plant(self) -> None:
        """The simulator's state and its next noise block into the context (before the first
        period, and after the simulator was reset)."""
        self._f[X:X + N_STATES] = self.sim.x
        self._refill_noise()

    def _refill_noise(self) -> None:
        """The simulator's next block of noise rows (the loop returns for it once the hooks
        have read the last row, or a reset restarted the noise)."""
        w, f = self._w, self._f
        f[NOISE:] = self.sim.noise_rows(NOISE_BLOCK).ravel()
        w[W.NOISE_AT], w[W.NOISE_ROWS] = 0, NOISE_BLOCK


def warm_up() -> None:
    """Compile the loop and the hooks into numba's cache (``./ehs setup``): two periods on a
    socket nobody listens to."""
    dev = PacedDevice(os.urandom(32), bind=('127.0.0.1', rp.kernel_udp_port()),
                      bridge=('127.0.0.1', 9))
    try:
        dev.run(duration_s=0.002)
    finally:
        dev.close()
