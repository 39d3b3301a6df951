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

# Newton steps of _lambda_min4_lanes taken for every lane at once (straight-line code over the
# lanes, in vector instructions); a lane that needs more goes on alone, with the same steps.
FAST_STEPS = 2
MAX_STEPS = 100  # Newton steps after the start, as in lambda_min_lanes
# Newton stops at a step below 1e-15 of lambda or STEP_TOL tr(M) (>= lambda_max(M)): the
# rounding of M's entries limits any method to about 1e-16 ||M|| (eigvalsh too), and below
# it the steps are rounding noise (a 1e-15 relative test alone then ran to 100 steps when
# lambda_min << ||M||, as along a paper run, where lambda_min / lambda_max is about 1e-4)
STEP_TOL = 1e-16


@njit(cache=True)
def _factor_rows(n: int) -> int:
    """Rows of :func:`_inverse_trace_lanes`'s scratch: the LDL^T factor (n^2), a column of
    L^-1 (n) and an accumulator (1)."""
    return n * n + n + 1


@njit(cache=True)
def newton_scratch_rows(n: int) -> int:
    """Rows of the scratch W (one column per lane) of :func:`lambda_min_lanes`: the
    factorization's, then six rows of per-lane iterates."""
    return _factor_rows(n) + 6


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
    if n == 4:
        _lambda_min4_lanes(MS, o_M, LOWER, OUT, W, JW)
        return
    nb = LOWER.shape[0]
    base = _factor_rows(n)
    LAM = W[base]
    TR = W[base + 1]
    NXT = W[base + 2]
    T2 = W[base + 3]
    ST = W[base + 4]  # 0: iterating, 1: done
    TOL = W[base + 5]
    for b in range(nb):
        LAM[b] = LOWER[b] if LOWER[b] > 0.0 else 0.0
        TOL[b] = 0.0
    for i in range(n):
        for b in range(nb):
            TOL[b] += MS[o_M + i * n + i, b]
    for b in range(nb):
        TOL[b] *= STEP_TOL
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
                if nxt - LAM[b] <= 1e-15 * nxt + TOL[b]:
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


@njit(cache=True, inline='always', error_model='numpy')
def _tr4(a00: float, a10: float, a11: float, a20: float, a21: float, a22: float, a30: float,
         a31: float, a32: float, a33: float, lam: float) -> float:
    """:func:`_inverse_trace_lanes` of one 4 x 4 lane in registers: tr((M - lam I)^-1) from
    the lower triangle a_ij of M by LDL^T (the reciprocals of the pivots taken once, four
    divisions); -1 where M - lam I is not positive definite."""
    d0 = a00 - lam
    r0 = 1.0 / d0
    l10 = a10 * r0
    l20 = a20 * r0
    l30 = a30 * r0
    d1 = (a11 - lam) - l10 * l10 * d0
    r1 = 1.0 / d1
    l21 = (a21 - l20 * l10 * d0) * r1
    l31 = (a31 - l30 * l10 * d0) * r1
    d2 = ((a22 - lam) - l20 * l20 * d0) - l21 * l21 * d1
    r2 = 1.0 / d2
    l32 = ((a32 - l30 * l20 * d0) - l31 * l21 * d1) * r2
    d3 = (((a33 - lam) - l30 * l30 * d0) - l31 * l31 * d1) - l32 * l32 * d2
    r3 = 1.0 / d3
    # one column of L^-1 at a time: tr = sum_j (1/d_j + sum_i c_i^2 / d_i)
    c1 = -l10
    c2 = -l20 - l21 * c1
    c3 = (-l30 - l31 * c1) - l32 * c2
    acc0 = ((r0 + c1 * c1 * r1) + c2 * c2 * r2) + c3 * c3 * r3
    c2 = -l21
    c3 = -l31 - l32 * c2
    acc1 = (r1 + c2 * c2 * r2) + c3 * c3 * r3
    c3 = -l32
    acc2 = r2 + c3 * c3 * r3
    tr = ((acc0 + acc1) + acc2) + r3
    ok = (d0 > 0.0) & (d1 > 0.0) & (d2 > 0.0) & (d3 > 0.0)
    return tr if ok else -1.0


@njit(cache=True, inline='always', error_model='numpy')
def _step4(a00: float, a10: float, a11: float, a20: float, a21: float, a22: float, a30: float,
           a31: float, a32: float, a33: float, tol: float, lam: float, tr: float, st: float,
           out: float) -> tuple[float, float, float, float]:
    """One Newton step of a lane of :func:`_lambda_min4_lanes` (st 0: iterating), taken
    whatever st is and kept only while iterating; returns (lam, tr, st, out)."""
    nxt = lam + 1.0 / tr
    t2 = _tr4(a00, a10, a11, a20, a21, a22, a30, a31, a32, a33, nxt)
    fin = (nxt - lam <= 1e-15 * nxt + tol) | (t2 < 0.0)
    run = st == 0.0
    out = nxt if (run & fin) else out
    st = 1.0 if (run & fin) else st
    keep = run & (not fin)
    lam = nxt if keep else lam
    tr = t2 if keep else tr
    return lam, tr, st, out


@njit(cache=True, error_model='numpy')
def _lambda_min4_lanes(MS: F64, o_M: int, LOWER: F64, OUT: F64, W: F64, JW: F64) -> None:
    """:func:`lambda_min_lanes` for n = 4, each lane with exactly its steps (the same bits):
    the start and the first ``FAST_STEPS`` Newton steps of every lane in one pass over the
    lanes (the matrix and the iterate in registers, a finished lane's later steps discarded),
    then, lane by lane, what a lane still needs (more steps, the restart from 0, Jacobi)."""
    nb = LOWER.shape[0]
    base = _factor_rows(4)
    LAM = W[base]
    TR = W[base + 1]
    ST = W[base + 4]  # 0: iterating, 1: done, 2: M - LOWER I not positive definite
    for b in range(nb):
        a00 = MS[o_M, b]
        a10 = MS[o_M + 4, b]
        a11 = MS[o_M + 5, b]
        a20 = MS[o_M + 8, b]
        a21 = MS[o_M + 9, b]
        a22 = MS[o_M + 10, b]
        a30 = MS[o_M + 12, b]
        a31 = MS[o_M + 13, b]
        a32 = MS[o_M + 14, b]
        a33 = MS[o_M + 15, b]
        tol = STEP_TOL * (((a00 + a11) + a22) + a33)
        lam = LOWER[b] if LOWER[b] > 0.0 else 0.0
        tr = _tr4(a00, a10, a11, a20, a21, a22, a30, a31, a32, a33, lam)
        st = 0.0 if tr >= 0.0 else 2.0
        out = 0.0
        # FAST_STEPS = 2 steps, written out (straight-line code vectorizes)
        lam, tr, st, out = _step4(a00, a10, a11, a20, a21, a22, a30, a31, a32, a33, tol, lam,
                                  tr, st, out)
        lam, tr, st, out = _step4(a00, a10, a11, a20, a21, a22, a30, a31, a32, a33, tol, lam,
                                  tr, st, out)
        LAM[b] = lam
        TR[b] = tr
        ST[b] = st
        OUT[b] = out
    for b in range(nb):
        if ST[b] == 1.0:
            continue
        a00 = MS[o_M, b]
        a10 = MS[o_M + 4, b]
        a11 = MS[o_M + 5, b]
        a20 = MS[o_M + 8, b]
        a21 = MS[o_M + 9, b]
        a22 = MS[o_M + 10, b]
        a30 = MS[o_M + 12, b]
        a31 = MS[o_M + 13, b]
        a32 = MS[o_M + 14, b]
        a33 = MS[o_M + 15, b]
        tol = STEP_TOL * (((a00 + a11) + a22) + a33)
        lam = LAM[b]
        tr = TR[b]
        steps = MAX_STEPS - FAST_STEPS
        if ST[b] == 2.0:
            steps = MAX_STEPS
            if lam > 0.0:  # rounding: the bound is not below lambda_min; start at 0
                lam = 0.0
                tr = _tr4(a00, a10, a11, a20, a21, a22, a30, a31, a32, a33, lam)
            if tr < 0.0:  # M itself is not positive definite: Jacobi
                for i in range(16):
                    JW[i] = MS[o_M + i, b]
                OUT[b] = lambda_min_sym(JW[:16], 4, JW[16:])
                continue
        done = False
        for _ in range(steps):
            nxt = lam + 1.0 / tr
            if nxt - lam <= 1e-15 * nxt + tol:
                OUT[b] = nxt
                done = True
                break
            t2 = _tr4(a00, a10, a11, a20, a21, a22, a30, a31, a32, a33, nxt)
            if t2 < 0.0:
                OUT[b] = nxt
                done = True
                break
            lam = nxt
            tr = t2
        if not done:
            OUT[b] = lam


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
