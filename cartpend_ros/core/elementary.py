"""Elementary functions that the compiled loops can turn into vector instructions.

``np.tanh`` in a compiled loop is a call into the C library, one lane at a time: the loop over
the lanes around it stays scalar, and at 4 tanh per lane-step (Psi of the paper's controller)
it was the largest single cost of a batch step. :func:`tanh` here is straight-line arithmetic
(no call, no branch the compiler cannot turn into a select), so a loop over the lanes that
calls it runs 4 lanes per instruction (AVX2). Every caller, the batch kernel and the nodes'
one-lane steps alike, calls this one function, so a lane of a batch and a node still compute
the same bits.

Accuracy (``test/test_elementary.py``, against ``np.tanh`` in long double): at most 1.6 units
in the last place on 4.6 million points over [-25, 25], the C library's tanh at most 2.2 on the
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


# Cephes' sin and cos: x = y pi/4 + z (y an even integer), then the polynomial of sin or of cos
# on |z| <= pi/4 by the octant. pi/4 is in four parts (SLEEF's of pi, over 4; their sum is pi/4
# within 1.2e-41) of which the first three have at most 25 bits, so that their products with
# y are exact for y < 2^28. Beyond SIN_LIMIT :func:`sin` and :func:`cos` call the C library's.
_DP1, _DP2 = 0.25 * 3.1415926218032836914, 0.25 * 3.1786509424591713469e-08
_DP3, _DP4 = 0.25 * 1.2246467864107188502e-16, 0.25 * 1.2736634327021899816e-24
_S0, _S1, _S2 = 1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6
_S3, _S4, _S5 = -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1
_C0, _C1, _C2 = -1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7
_C3, _C4, _C5 = 2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2
_FOUR_OVER_PI = 1.27323954473516268615
SIN_LIMIT = 1048576.0
"""|x| up to which :func:`sin_reduced` and :func:`cos_reduced` are accurate (2^20)."""


@njit(cache=True, inline='always', error_model='numpy')
def _octant(a: float) -> tuple[float, float, float]:
    """For a >= 0: the reduced z (|z| <= pi/4), j in {0, 2} (2: the cosine's polynomial for
    sin) and the octant's sign flip (1.0 or 0.0) of sin, Cephes' way, in float arithmetic."""
    y = np.floor(a * _FOUR_OVER_PI)
    j = y - 8.0 * np.floor(y * 0.125)  # y mod 8
    odd = j - 2.0 * np.floor(j * 0.5)
    y = y + odd
    j = j + odd
    j = j - 8.0 * np.floor(j * 0.125)  # 0, 2, 4, 6 (8 -> 0)
    flip = 1.0 if j > 3.0 else 0.0
    j = j - 4.0 * flip
    z = (((a - y * _DP1) - y * _DP2) - y * _DP3) - y * _DP4
    return z, j, flip


@njit(cache=True, inline='always', error_model='numpy')
def _polys(z: float) -> tuple[float, float]:
    """sin(z) and cos(z) for |z| <= pi/4 (Cephes' polynomials)."""
    zz = z * z
    s = z + z * zz * (((((_S0 * zz + _S1) * zz + _S2) * zz + _S3) * zz + _S4) * zz + _S5)
    c = 1.0 - 0.5 * zz + zz * zz * (((((_C0 * zz + _C1) * zz + _C2) * zz + _C3) * zz + _C4)
                                    * zz + _C5)
    return s, c


@njit(cache=True, inline='always', error_model='numpy')
def sin_reduced(x: float) -> float:
    """sin(x) for |x| <= SIN_LIMIT in straight-line arithmetic (a loop over lanes vectorizes
    it); for other x use :func:`sin`."""
    z, j, flip = _octant(abs(x))
    s, c = _polys(z)
    r = c if j == 2.0 else s
    neg = (x < 0.0) != (flip != 0.0)
    return x if x == 0.0 else (-r if neg else r)  # sin(-0) = -0


@njit(cache=True, inline='always', error_model='numpy')
def cos_reduced(x: float) -> float:
    """cos(x) for |x| <= SIN_LIMIT in straight-line arithmetic; for other x :func:`cos`."""
    z, j, flip = _octant(abs(x))
    s, c = _polys(z)
    r = s if j == 2.0 else c
    neg = (flip != 0.0) != (j == 2.0)  # cos(a) = sin(a + pi/2): one octant further
    return -r if neg else r


@njit(cache=True, inline='always', error_model='numpy')
def sin(x: float) -> float:
    """sin(x): :func:`sin_reduced` where it is accurate, the C library's beyond (and for
    non-finite x)."""
    return sin_reduced(x) if abs(x) <= SIN_LIMIT else float(np.sin(x))


@njit(cache=True, inline='always', error_model='numpy')
def cos(x: float) -> float:
    """cos(x): :func:`cos_reduced` where it is accurate, the C library's beyond."""
    return cos_reduced(x) if abs(x) <= SIN_LIMIT else float(np.cos(x))
