"""Elementary functions that the compiled loops can turn into vector instructions.

``np.tanh`` in a compiled loop is a call into the C library, one lane at a time: the loop over
the lanes around it stays scalar, and at 4 tanh per lane-step (Psi of the paper's controller)
it was the largest single cost of a batch step. :func:`tanh` here is straight-line arithmetic
(no call, no branch the compiler cannot turn into a select), so a loop over the lanes that
calls it runs 4 lanes per instruction (AVX2). Every caller, the batch kernel and the nodes'
one-lane steps alike, calls this one function, so a lane of a batch and a node still compute
the same bits.

Accuracy (``test/test_elementary.py``, against ``np.tanh`` in long double): at most 1.6 units
in the last place on 5 million points over [-25, 25], the C library's tanh at most 2.2 on the
same points; exact at +-0 (its sign kept), +-inf (+-1), NaN (NaN), subnormals (x) and for
|x| > 19.1 (+-1, as in the C library).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

# Cephes' tanh (S. L. Moshier): tanh(x) = x + x^3 P(x^2) / Q(x^2) for |x| < 0.625, and
# 1 - 2 / (exp(2 |x|) + 1) above it.
_TP0, _TP1, _TP2 = -9.64399179425052238628e-1, -9.92877231001918586564e1, -1.61468768441708447952e3
_TQ0, _TQ1, _TQ2 = 1.12811678491632931402e2, 2.23548839060100448583e3, 4.84406305325125486048e3
# Cephes' exp: exp(r) = (Q(r^2) + r P(r^2)) / (Q(r^2) - r P(r^2)) for |r| <= ln(2) / 2, after
# y = p ln 2 + r with ln 2 in two parts (p ln2_hi exact).
_EP0, _EP1, _EP2 = 1.26177193074810590878e-4, 3.02994407707441961300e-2, 9.99999999999999999910e-1
_EQ0, _EQ1 = 3.00198505138664455042e-6, 2.52448340349684104192e-3
_EQ2, _EQ3 = 2.27265548208155028766e-1, 2.00000000000000000009e0
_LN2_HI, _LN2_LO = 6.93145751953125e-1, 1.42860682030941723212e-6
_LOG2E = 1.4426950408889634073599
_SATURATE = 20.0  # tanh(x) rounds to 1 for x > 19.06; 2 x stays where exp is finite
_EXP_SHIFT = 6755399441055744.0 + 1023.0  # 1.5 * 2^52 + the exponent bias


def _float_bits_codegen(typingctx, x):  # type: ignore[no-untyped-def]
    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], ir.IntType(64))
    return types.int64(types.float64), codegen


def _bits_float_codegen(typingctx, i):  # type: ignore[no-untyped-def]
    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.int64), codegen


_float_bits = cast(Callable[[float], int], intrinsic(_float_bits_codegen))
"""The 64 bits of a float64 as an int64 (a reinterpretation, no conversion; compiled code
only)."""
_bits_float = cast(Callable[[int], float], intrinsic(_bits_float_codegen))
"""The float64 whose 64 bits are the int64 given (compiled code only)."""


@njit(cache=True, inline='always', error_model='numpy')
def tanh(x: float) -> float:
    """tanh(x), in arithmetic a loop over lanes can vectorize (see the module).

    Both of Cephes' branches are computed and one is selected, and the two divisions become
    one: with exp(2 |x|) = 2^p (q + r P) / (q - r P), 2 / (exp(2 |x|) + 1) is
    2 (q - r P) / (2^p (q + r P) + q - r P). 2^p (an integer 0 <= p <= 58) is made from its
    bits: the low bits of p + 1.5 * 2^52 + 1023 are p + 1023, shifted into the exponent.
    """
    a = abs(x)
    y = 2.0 * (a if a < _SATURATE else _SATURATE)  # NaN -> 40, NaN again below
    p = np.floor(_LOG2E * y + 0.5)
    r = (y - p * _LN2_HI) - p * _LN2_LO
    rr = r * r
    rp = r * ((_EP0 * rr + _EP1) * rr + _EP2)
    q = ((_EQ0 * rr + _EQ1) * rr + _EQ2) * rr + _EQ3
    two_p = _bits_float(_float_bits(p + _EXP_SHIFT) << 52)
    x2 = x * x
    big = a >= 0.625
    num = 2.0 * (q - rp) if big else x2 * ((_TP0 * x2 + _TP1) * x2 + _TP2)
    den = (two_p * (q + rp) + (q - rp)) if big else ((x2 + _TQ0) * x2 + _TQ1) * x2 + _TQ2
    f = num / den
    if big:
        t = 1.0 - f
        return -t if x < 0.0 else t
    return x if x == 0.0 else x + x * f  # tanh(-0) = -0
