"""exp and tanh as the plant's own compiled functions: the same bits in every lane. No rclpy.

Why not libm's: a call to libm's ``exp`` or ``tanh`` inside the loop over the lanes of
:func:`~ehs_plant_sim.dynamics.rk4_lanes` stops LLVM from vectorising that loop (numba has
no vector math library here), and the rig plant's friction calls both four times a step. These
are written of IEEE operations only (+, *, /, floor, a bit cast), which LLVM vectorises and
which give the same bits in a vector lane as in scalar code; no kept library offers that for
numba. They are Cephes' (S. L. Moshier's) rational approximations, range reduction included:

- :func:`exp`: within 2 ulp of libm's over [-708, 709]; below -708 it is exp(-708)
  (3.3e-308, where libm's falls through the subnormals to 0), above 709 it is exp(709);
- :func:`tanh`: within 2 ulp of libm's everywhere (tests/test_plant_dynamics.py checks both
  over the ranges the plant uses and beyond).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

_LOG2E = 1.4426950408889634
# ln 2 split in two (Cephes' C1 + C2), so that k * C1 is exact for the k that occur.
_LN2_HI = 6.93145751953125e-1
_LN2_LO = 1.42860682030941723212e-6
_EXP_LOW, _EXP_HIGH = -708.0, 709.0
_TANH_SMALL = 0.625  # below: the odd rational; above: 1 - 2 / (exp(2|x|) + 1)
_TANH_ONE = 350.0    # tanh is 1 to the last bit long before this [-]


@intrinsic
def _two_to_intrinsic(typingctx: Any, k: Any) -> Any:
    """2.0 ** k for an int64 k in [-1022, 1023], as the bits of that double (no libm call)."""
    sig = types.float64(types.int64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        i64 = ir.IntType(64)
        biased = builder.add(args[0], ir.Constant(i64, 1023))
        return builder.bitcast(builder.shl(biased, ir.Constant(i64, 52)), ir.DoubleType())

    return sig, codegen


_two_to: Any = _two_to_intrinsic  # (typed as what numba makes of it: called with one int)


@njit(cache=True, inline='always', error_model='numpy')
def exp(x: float) -> float:
    """e ** x (Cephes' exp: x = k ln2 + r, |r| <= ln2 / 2, e^r = 1 + 2 r P / (Q - r P))."""
    x = min(max(x, _EXP_LOW), _EXP_HIGH)
    k = math.floor(x * _LOG2E + 0.5)
    r = x - k * _LN2_HI - k * _LN2_LO
    rr = r * r
    p = r * ((1.26177193074810590878e-4 * rr + 3.02994407707441961300e-2) * rr
             + 9.99999999999999999910e-1)
    q = (((3.00198505138664455042e-6 * rr + 2.52448340349684104192e-3) * rr
          + 2.27265548208155028766e-1) * rr + 2.00000000000000000009e0)
    scale: float = _two_to(np.int64(k))
    return (1.0 + 2.0 * (p / (q - p))) * scale


@njit(cache=True, inline='always', error_model='numpy')
def tanh(x: float) -> float:
    """tanh x (Cephes' tanh: x + x^3 P(x^2) / Q(x^2) below 0.625, else 1 - 2 / (e^(2|x|) + 1)).

    Both branches are computed and one selected, so that the lanes' loop has no branch."""
    a = abs(x)
    z = x * x
    small = a < _TANH_SMALL
    # (each branch's one division made once, on the operands the branch selects)
    num = (((-9.64399179425052238628e-1 * z - 9.92877231001918586564e1) * z
            - 1.61468768441708447952e3) if small else 2.0)
    den = ((((z + 1.12811678491632931402e2) * z + 2.23548839060100448583e3) * z
            + 4.84406305325125486048e3) if small else exp(2.0 * min(a, _TANH_ONE)) + 1.0)
    q = num / den
    large = 1.0 - q
    return x + x * z * q if small else (large if x >= 0.0 else -large)
