"""The smallest eigenvalue lambda_min(M) of the symmetric matrix M of (17), at every step.

lambda_min(M_k) is the excitation level of the estimator (model.md section 4): Theorem 1 asks
eta lambda_min(M) > 1/4. :func:`lambda_min_lanes` computes it for many lanes at once (lanes on
the last axis, as :func:`~cartpend_ros.core.ismc.controller_lanes` holds M) by Newton's method
from a lower bound, with cyclic Jacobi (:func:`lambda_min_sym`) as the fallback; both are
compiled and work in the scratch they are given.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

F64 = NDArray[np.float64]


@njit(cache=True)
def _factor_rows(n: int) -> int:
    """Rows of :func:`_inverse_trace_lanes`'s scratch: the LDL^T factor (n^2), a column of
    L^-1 (n) and an accumulator (1)."""
    return n * n + n + 1


@njit(cache=True)
def newton_scratch_rows(n: int) -> int:
    """Rows of the scratch W (one column per lane) of :func:`lambda_min_lanes`: the
    factorization's, then five rows of per-lane iterates."""
    return _factor_rows(n) + 5


@njit(cache=True)
def jacobi_scratch_size(n: int) -> int:
    """Length of the scratch JW of :func:`lambda_min_lanes`: a copy of M and the rotations'
    work (n^2 each)."""
    return 2 * n * n


@njit(cache=True)
def lambda_min_sym(M: F64, n: int, work: F64) -> float:
    """Smallest eigenvalue of the symmetric n x n matrix ``M`` (flat, row-major).

    Cyclic Jacobi rotations on a copy in ``work`` (n*n), compiled and allocation-free so the
    excitation level lambda_min(M) can be reported at every step.
    """
    for i in range(n * n):
        work[i] = M[i]
    scale = 0.0
    for i in range(n * n):
        scale += work[i] * work[i]
    if scale == 0.0:
        return 0.0
    for _ in range(60):
        off = 0.0
        for p in range(n):
            for q in range(p + 1, n):
                off += work[p * n + q] * work[p * n + q]
        if off <= 1e-32 * scale:
            break
        for p in range(n):
            for q in range(p + 1, n):
                apq = work[p * n + q]
                if apq == 0.0:
                    continue
                app = work[p * n + p]
                aqq = work[q * n + q]
                theta = (aqq - app) / (2.0 * apq)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for r in range(n):
                    arp = work[r * n + p]
                    arq = work[r * n + q]
                    work[r * n + p] = c * arp - s * arq
                    work[r * n + q] = s * arp + c * arq
                for r in range(n):
                    apr = work[p * n + r]
                    aqr = work[q * n + r]
                    work[p * n + r] = c * apr - s * aqr
                    work[q * n + r] = s * apr + c * aqr
    m = work[0]
    for i in range(1, n):
        if work[i * n + i] < m:
            m = work[i * n + i]
    return float(m)


@njit(cache=True, error_model='numpy')
def _inverse_trace_lanes(MS: F64, o_M: int, n: int, LAM: F64, W: F64, TR: F64) -> None:
    """TR[b] = tr((M_b - LAM[b] I)^-1) for every lane b, from an LDL^T factorization of the
    lower triangle of M_b (rows o_M ... of MS, n x n row-major, lanes last) in W
    (:func:`_factor_rows`, nb); TR[b] = -1 where M_b - LAM[b] I is not positive definite."""
    nb = LAM.shape[0]
    col = n * n
    acc = n * n + n
    for b in range(nb):
        TR[b] = 0.0
    for i in range(n):
        for j in range(i + 1):
            for b in range(nb):
                W[i * n + j, b] = MS[o_M + i * n + j, b]
        for b in range(nb):
            W[i * n + i, b] -= LAM[b]
    # LDL^T in place: unit lower L below the diagonal, D on it; TR < 0 marks a d <= 0
    for j in range(n):
        for b in range(nb):
            W[acc, b] = W[j * n + j, b]
        for k in range(j):
            for b in range(nb):
                W[acc, b] -= W[j * n + k, b] * W[j * n + k, b] * W[k * n + k, b]
        for b in range(nb):
            d = W[acc, b]
            if not d > 0.0:
                TR[b] = -1.0
            W[j * n + j, b] = d
        for i in range(j + 1, n):
            for b in range(nb):
                W[acc, b] = W[i * n + j, b]
            for k in range(j):
                for b in range(nb):
                    W[acc, b] -= W[i * n + k, b] * W[j * n + k, b] * W[k * n + k, b]
            for b in range(nb):
                W[i * n + j, b] = W[acc, b] / W[j * n + j, b]
    # tr(A^-1) = sum_j sum_i (L^-1)_ij^2 / d_i, one column of L^-1 at a time
    for j in range(n):
        for i in range(j + 1, n):
            for b in range(nb):
                W[col + i, b] = -W[i * n + j, b]
            for k in range(j + 1, i):
                for b in range(nb):
                    W[col + i, b] -= W[i * n + k, b] * W[col + k, b]
        for b in range(nb):
            W[acc, b] = 1.0 / W[j * n + j, b]
        for i in range(j + 1, n):
            for b in range(nb):
                W[acc, b] += W[col + i, b] * W[col + i, b] / W[i * n + i, b]
        for b in range(nb):
            if TR[b] >= 0.0:
                TR[b] += W[acc, b]


@njit(cache=True, error_model='numpy')
def lambda_min_lanes(MS: F64, o_M: int, n: int, LOWER: F64, OUT: F64, W: F64, JW: F64
                     ) -> None:
    """Smallest eigenvalue of the symmetric positive semi-definite M_b of every lane (rows
    o_M ... of MS, lanes last) into OUT (nb,), by Newton's method on det(M - lam I) from a
    lower bound LOWER[b] <= lambda_min(M_b).

    From below, lam <- lam + 1 / tr((M - lam I)^-1) increases monotonically to lambda_min
    (every step is shorter than the distance to it), quadratically once close. The controller
    passes the previous step's value times the factor by which (17) can at most shrink M in
    one step: a guaranteed lower bound close below, so that few steps are needed. If
    M - LOWER I is not positive definite (rounding), Newton starts at 0; if M itself is not
    (singular M, the first steps), cyclic Jacobi (:func:`lambda_min_sym`) on JW
    (:func:`jacobi_scratch_size`) answers. The lanes iterate together, each exactly as it
    would alone (a finished lane is no longer updated). W: (:func:`newton_scratch_rows`, nb)
    scratch.
    """
    nb = LOWER.shape[0]
    base = _factor_rows(n)
    LAM = W[base]
    TR = W[base + 1]
    NXT = W[base + 2]
    T2 = W[base + 3]
    ST = W[base + 4]  # 0: iterating, 1: done
    for b in range(nb):
        LAM[b] = LOWER[b] if LOWER[b] > 0.0 else 0.0
    _inverse_trace_lanes(MS, o_M, n, LAM, W, TR)
    again = False
    for b in range(nb):
        if TR[b] < 0.0 and LAM[b] > 0.0:
            again = True
    if again:
        for b in range(nb):
            NXT[b] = 0.0 if (TR[b] < 0.0 and LAM[b] > 0.0) else LAM[b]
        _inverse_trace_lanes(MS, o_M, n, NXT, W, T2)
        for b in range(nb):
            if TR[b] < 0.0 and LAM[b] > 0.0:
                LAM[b] = 0.0
                TR[b] = T2[b]
    nn = n * n
    for b in range(nb):
        ST[b] = 0.0
        if TR[b] < 0.0:
            for i in range(nn):
                JW[i] = MS[o_M + i, b]
            OUT[b] = lambda_min_sym(JW[:nn], n, JW[nn:])
            ST[b] = 1.0
    for _ in range(100):
        running = False
        for b in range(nb):
            NXT[b] = LAM[b]
            if ST[b] == 0.0:
                nxt = LAM[b] + 1.0 / TR[b]
                if nxt - LAM[b] <= 1e-15 * nxt:
                    OUT[b] = nxt
                    ST[b] = 1.0
                else:
                    NXT[b] = nxt
                    running = True
        if not running:
            break
        _inverse_trace_lanes(MS, o_M, n, NXT, W, T2)
        for b in range(nb):
            if ST[b] == 0.0:
                if T2[b] < 0.0:  # rounding put nxt at or past lambda_min: as close as it gets
                    OUT[b] = NXT[b]
                    ST[b] = 1.0
                else:
                    LAM[b] = NXT[b]
                    TR[b] = T2[b]
    for b in range(nb):
        if ST[b] == 0.0:
            OUT[b] = LAM[b]


@njit(cache=True)
def lambda_min_newton(M: F64, n: int, lower: float) -> float:
    """:func:`lambda_min_lanes` of one flat n x n matrix ``M`` (n^2,) from the lower bound
    ``lower``."""
    nn = n * n
    MS = M[:nn].copy().reshape((nn, 1))
    out = np.empty(1)
    lambda_min_lanes(MS, 0, n, np.full(1, lower), out, np.empty((newton_scratch_rows(n), 1)),
                     np.empty(jacobi_scratch_size(n)))
    return float(out[0])
