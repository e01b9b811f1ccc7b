"""The operating system's clock calls as compiled code makes them (no GIL, no rclpy).

:func:`clock_gettime`, :func:`clock_nanosleep` and :func:`futex_wake` are numba intrinsics:
each is a direct call to the C library's symbol, resolved when the compiled function loads,
so the realtime loop sleeps, reads the clock and wakes a waiter without the interpreter, and
numba can cache the code (a ctypes function object in its globals would stop the cache).
Written by hand because numba exposes none of these calls. Linux on x86-64 (the futex
syscall's number); the constants are those of <time.h>, <sys/mman.h> and <linux/futex.h>.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import platform
from typing import Any

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils as _cgutils
from numba.extending import intrinsic

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
MCL_CURRENT, MCL_FUTURE = 1, 2
NS_PER_S = 1_000_000_000
SYS_FUTEX = {'x86_64': 202, 'aarch64': 98}.get(platform.machine(), -1)
FUTEX_WAIT, FUTEX_WAKE = 0, 1

_cg: Any = _cgutils  # (numba's code generation helpers carry no annotations)
_I8P = ir.IntType(8).as_pointer()
_I32 = ir.IntType(32)
_I64 = ir.IntType(64)


def _data(context: Any, builder: Any, ty: Any, value: Any) -> Any:
    """The address of an array's first element as ``i8*``."""
    return builder.bitcast(context.make_array(ty)(context, builder, value).data, _I8P)


def _clock_gettime(typingctx: Any, clock: Any, ts: Any) -> Any:
    """``clock_gettime(clock, ts)``; ``ts``: int64[2], seconds and nanoseconds."""
    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        fn = _cg.get_or_insert_function(builder.module, ir.FunctionType(_I32, [_I32, _I8P]),
                                        'clock_gettime')
        return builder.call(fn, [args[0], _data(context, builder, sig.args[1], args[1])])
    return types.int32(types.int32, ts), codegen


def _clock_nanosleep(typingctx: Any, clock: Any, flags: Any, ts: Any) -> Any:
    """``clock_nanosleep(clock, flags, ts, NULL)``; 0, or the error (EINTR: a signal)."""
    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        fn = _cg.get_or_insert_function(
            builder.module, ir.FunctionType(_I32, [_I32, _I32, _I8P, _I8P]), 'clock_nanosleep')
        return builder.call(fn, [args[0], args[1], _data(context, builder, sig.args[2], args[2]),
                                 ir.Constant(_I8P, None)])
    return types.int32(types.int32, types.int32, ts), codegen


def _futex_wake(typingctx: Any, words: Any, index: Any) -> Any:
    """Wake every thread in FUTEX_WAIT on the (low 32 bits of the) int64 ``words[index]``."""
    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        fn = _cg.get_or_insert_function(
            builder.module, ir.FunctionType(_I64, [_I64], var_arg=True), 'syscall')
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        word = builder.bitcast(_cg.get_item_pointer(context, builder, sig.args[0], ary,
                                                    [args[1]]), _I8P)
        return builder.call(fn, [ir.Constant(_I64, SYS_FUTEX), word,
                                 ir.Constant(_I32, FUTEX_WAKE), ir.Constant(_I32, 2**31 - 1)])
    return types.int64(words, types.intp), codegen


# An argument of :func:`extern`'s calls: ``ADDRESS`` is an array passed as the address of its
# first element; an integer type (a numba type) is passed as that C integer.
ADDRESS = 'address'


def extern(name: str, result: Any, params: tuple[Any, ...]) -> Any:
    """A numba intrinsic calling the C function ``name`` (resolved in the process when the
    compiled code loads: the C library, or a library loaded with
    ``llvmlite.binding.load_library_permanently``): ``result`` its numba integer type or
    ``types.void``, ``params`` each :data:`ADDRESS` or a numba integer type. One helper for
    every C call the loop makes, instead of one hand-written intrinsic each."""
    ll_params = [_I8P if p == ADDRESS else ir.IntType(p.bitwidth) for p in params]
    ll_result = ir.VoidType() if result == types.void else ir.IntType(result.bitwidth)

    def typer(typingctx: Any, *args: Any) -> Any:
        sig = result(*(a if p == ADDRESS else p for a, p in zip(args, params, strict=True)))

        def codegen(context: Any, builder: Any, sig: Any, llargs: Any) -> Any:
            fn = _cg.get_or_insert_function(builder.module, ir.FunctionType(ll_result,
                                                                             ll_params), name)
            values = [_data(context, builder, t, v) if p == ADDRESS else v
                      for p, t, v in zip(params, sig.args, llargs, strict=True)]
            called = builder.call(fn, values)
            return context.get_dummy_value() if result == types.void else called
        return sig, codegen
    return intrinsic(_of_arity(len(params), typer))


def _of_arity(n: int, typer: Any) -> Any:
    """``typer`` with exactly ``n`` named arguments after the typing context: numba types an
    intrinsic by its definition's signature and lowers a ``*args`` one as a tuple."""
    names = ', '.join(f'a{i}' for i in range(n))
    scope: dict[str, Any] = {'typer': typer}
    exec(f'def fixed(typingctx, {names}):\n    return typer(typingctx, {names})', scope)
    return scope['fixed']


# (typed Any: mypy would take the typing context for the first argument of each call)
clock_gettime: Any = intrinsic(_clock_gettime)
clock_nanosleep: Any = intrinsic(_clock_nanosleep)
futex_wake: Any = intrinsic(_futex_wake)
# poll(2) on one pollfd (int32[2]: fd, events | revents << 16), timeout [ms]; recv(2) and
# send(2) of a connected datagram socket (MSG_DONTWAIT: never block the loop in them).
POLLIN, MSG_DONTWAIT = 1, 0x40
poll: Any = extern('poll', types.int32, (ADDRESS, types.uint64, types.int32))
recv: Any = extern('recv', types.int64, (types.int32, ADDRESS, types.uint64, types.int32))
send: Any = extern('send', types.int64, (types.int32, ADDRESS, types.uint64, types.int32))


@njit(cache=True, inline='always')
def now_ns(ts: np.ndarray) -> int:
    """CLOCK_MONOTONIC [ns]; also an opaque call: no store moves across it."""
    clock_gettime(CLOCK_MONOTONIC, ts)
    return int(ts[0] * NS_PER_S + ts[1])


@njit(cache=True, inline='always')
def sleep_until(ts: np.ndarray, t_ns: int) -> None:
    """Sleep to the absolute CLOCK_MONOTONIC time ``t_ns`` [ns] (no GIL: compiled code)."""
    ts[0], ts[1] = t_ns // NS_PER_S, t_ns % NS_PER_S
    while clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ts) != 0:
        pass  # EINTR: a signal; sleep on to the same deadline


_libc = ctypes.CDLL(ctypes.util.find_library('c') or None, use_errno=True)


def lock_memory() -> str | None:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page of this process is paged out under the
    loop; or why not (RLIMIT_MEMLOCK too small, no CAP_IPC_LOCK)."""
    if _libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
        return None
    return f'mlockall refused ({os.strerror(ctypes.get_errno())}): pages may be paged out'


# sched_setattr(2): not wrapped by Python's os module (which has sched_setscheduler only).
SYS_SCHED_SETATTR = {'x86_64': 314, 'aarch64': 274}.get(platform.machine(), -1)
SCHED_OTHER = 0


class _SchedAttr(ctypes.Structure):
    """struct sched_attr, its first version (SCHED_ATTR_SIZE_VER0, 48 bytes)."""

    _fields_ = [('size', ctypes.c_uint32), ('sched_policy', ctypes.c_uint32),
                ('sched_flags', ctypes.c_uint64), ('sched_nice', ctypes.c_int32),
                ('sched_priority', ctypes.c_uint32), ('sched_runtime', ctypes.c_uint64),
                ('sched_deadline', ctypes.c_uint64), ('sched_period', ctypes.c_uint64)]


PR_SET_TIMERSLACK = 29  # <linux/prctl.h>


def request_timer_slack(slack_ns: int) -> str | None:
    """``prctl(PR_SET_TIMERSLACK, slack_ns)`` for the calling thread: how much later [ns] than
    asked the kernel may end its sleeps, to batch timer wake-ups. A normal thread's default is
    50 us, which each of the loop's wake-ups would add to its sample's latency (a SCHED_FIFO
    thread has none). No privilege needed. Or why not."""
    if _libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) == 0:
        return None
    return f'a timer slack of {slack_ns} ns was refused ({os.strerror(ctypes.get_errno())})'


def request_short_slice(slice_ns: int) -> str | None:
    """Ask the fair scheduler (EEVDF, Linux >= 6.12) for a slice of ``slice_ns`` [ns] for the
    calling thread under normal scheduling: a thread with a shorter slice than the running one
    preempts it when it wakes, instead of waiting for the rest of that one's slice (0.75-3 ms).
    No privilege needed. Or why not (an older kernel takes the value and ignores it)."""
    attr = _SchedAttr(size=ctypes.sizeof(_SchedAttr), sched_policy=SCHED_OTHER,
                      sched_runtime=slice_ns)
    if SYS_SCHED_SETATTR >= 0 and _libc.syscall(SYS_SCHED_SETATTR, 0, ctypes.byref(attr),
                                                0) == 0:
        return None
    return f'a short scheduler slice was refused ({os.strerror(ctypes.get_errno())})'
