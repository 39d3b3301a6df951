"""Run-table metrics accumulated while stepping: the sums, extremes and counts of docs/metrics.md,
per lane, so that a sweep need not keep any run table.

:func:`accumulate_lanes` is called by the loop (:func:`~cartpend_ros.core.loop.simulate_batch`
with ``settle_times``) once per step k with the values of row k of every lane, lanes last. It
keeps, in the rows of an accumulator ``ACC`` (:func:`acc_rows`, nb), what
:func:`~cartpend_ros.analysis.metrics.compute_metrics` reduces the table's columns to:

============================  ==================================================================
rows                          quantity (row k of the run table: e_k, tau_k ...)
============================  ==================================================================
``A_SUM + SUM_E2 + j``        sum_k e_j^2 (j = 0 ... 3: x, theta, x_dot, theta_dot)
``A_SUM + SUM_EA + j``        sum_k |e_j|
``A_SUM + SUM_E2S + j``       the same over the settled rows (k >= k_settle)
``A_SUM + SUM_EAS + j``       sum over the settled rows of |e_j|
``A_SUM + SUM_TAU2`` ...      sum tau^2, tau_cmd^2, sigma^2, |tau_k - tau_(k-1)|,
                              |tau_cmd,k - tau_cmd,(k-1)|, S^2, S^2 settled, ||W_hat - W||^2
                              (all, settled), (sigma_hat - sigma)^2 (all, settled), sigma^2
                              settled, lambda_min(M)
``A_MAX_E + j``, ``A_MAX_ES``  max_k |e_j| (all, settled); ``A_MAX_TAU`` max |tau|
``A_LAM_MIN``, ``A_LAM_MAX``  min and max of lambda_min(M_k)
``A_N_ACTIVE``, ``A_N_THM``   rows with the attack active; rows with eta lambda_min(M_k) > 1/4
``A_N_SAT``                   rows with the actuator in saturation
``A_N_BAD``                   rows with a non-finite value among those above
``A_PEAK/A_BAND/A_LAST + j``  settling time of e_x, e_theta (below)
``A_MAX_EU + j``              max |e_j| over the last fifth of the rows (ultimate bound, j < 2)
``A_TUBE_LAST + j``           the last row with |e_j| outside its tube (tube time, j < 2)
``A_FINAL_DR``, ``A_FINAL_W``  delta_r_hat and W_hat at the last row
============================  ==================================================================

Sums are compensated (Kahan; the compensation in the rows ``A_COMP + ...``): every summed term
is non-negative, so the sum is within a few units in the last place of the exact one, as is
numpy's pairwise sum of the same terms; every term is computed with the same operations as
``compute_metrics`` computes it (sigma_hat_k and ||W_hat_k - W||^2 with numpy's order of a
row's sum). Extremes, counts and final values are exact.

Settling time: with the band b = max(0.02 max_k |e_k|, floor) and k* the last row with
|e_k| > b, a running peak gives k* exactly in one pass. Whenever the peak grows at step k the
new peak is itself outside the new band (if above the floor), so k* is at or after the step
where the final peak is first reached, and from there on the band is the final one.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cartpend_ros.core.metric_rules import TUBE_RADIUS_THETA, TUBE_RADIUS_X

F64 = NDArray[np.float64]

# Summed quantities (Kahan sums): offsets from A_SUM (values) and A_COMP (compensations).
SUM_E2, SUM_EA, SUM_E2S, SUM_EAS = 0, 4, 8, 12
(SUM_TAU2, SUM_CMD2, SUM_SIG2, SUM_CHAT, SUM_CHAT_CMD, SUM_S2, SUM_S2S, SUM_W2, SUM_W2S,
 SUM_D2, SUM_D2S, SUM_SIG2S, SUM_LAM) = range(16, 29)
N_SUMS = 29

A_SUM = 0
A_COMP = A_SUM + N_SUMS
A_MAX_E = A_COMP + N_SUMS
A_MAX_ES = A_MAX_E + 4
A_MAX_TAU = A_MAX_ES + 4
(A_LAM_MIN, A_LAM_MAX, A_N_ACTIVE, A_N_THM, A_N_BAD, A_PREV_TAU, A_PREV_CMD,
 A_FINAL_DR) = range(A_MAX_TAU + 1, A_MAX_TAU + 9)
A_PEAK = A_FINAL_DR + 1  # 2 rows each: e_x, e_theta
A_BAND = A_PEAK + 2
A_LAST = A_BAND + 2
A_N_SAT = A_LAST + 2
A_MAX_EU = A_N_SAT + 1  # 2 rows: e_x, e_theta
A_TUBE_LAST = A_MAX_EU + 2  # 2 rows: e_x, e_theta
A_FINAL_W = A_TUBE_LAST + 2  # n rows


@njit(cache=True)
def acc_rows(n: int) -> int:
    """Rows of the accumulator for n weights."""
    return A_FINAL_W + n


@njit(cache=True)
def init_acc(ACC: F64, floor: float) -> None:
    """Reset the accumulator ``ACC`` (:func:`acc_rows`, nb) before step 0; ``floor`` is the
    smallest settling band."""
    ACC[:, :] = 0.0
    for b in range(ACC.shape[1]):
        ACC[A_LAM_MIN, b] = np.inf
        ACC[A_LAM_MAX, b] = -np.inf
        for j in range(2):
            ACC[A_BAND + j, b] = floor
            ACC[A_LAST + j, b] = -1.0
            ACC[A_TUBE_LAST + j, b] = -1.0


@njit(cache=True, inline='always')
def _add(ACC: F64, s: int, b: int, x: float) -> None:
    # Kahan: the compensation carries what the rounding of the sum lost
    y = x - ACC[A_COMP + s, b]
    t = ACC[A_SUM + s, b] + y
    ACC[A_COMP + s, b] = (t - ACC[A_SUM + s, b]) - y
    ACC[A_SUM + s, b] = t


@njit(cache=True)
def row_sum(v: F64, n: int) -> float:
    """sum(v[:n]) in numpy's order (its pairwise sum: sequential below 8 terms, else 8
    interleaved partial sums), as ``np.sum(A, axis=1)`` sums a row of n <= 128 columns."""
    if n < 8:
        acc = 0.0
        for i in range(n):
            acc += v[i]
        return acc
    r0, r1, r2, r3 = v[0], v[1], v[2], v[3]
    r4, r5, r6, r7 = v[4], v[5], v[6], v[7]
    i = 8
    while i < n - (n % 8):
        r0 += v[i]
        r1 += v[i + 1]
        r2 += v[i + 2]
        r3 += v[i + 3]
        r4 += v[i + 4]
        r5 += v[i + 5]
        r6 += v[i + 6]
        r7 += v[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += v[i]
        i += 1
    return float(res)


@njit(cache=True)
def row_sum_lanes(V: F64, o: int, n: int, OUT: F64, R: F64) -> None:
    """OUT[b] = :func:`row_sum` of rows o ... o + n - 1 of V (lanes last) for every lane b,
    lane by lane in vector instructions; R: (8, nb) scratch."""
    nb = OUT.shape[0]
    if n < 8:
        for b in range(nb):
            OUT[b] = 0.0
        for i in range(n):
            for b in range(nb):
                OUT[b] += V[o + i, b]
        return
    for j in range(8):
        for b in range(nb):
            R[j, b] = V[o + j, b]
    i = 8
    while i < n - (n % 8):
        for j in range(8):
            for b in range(nb):
                R[j, b] += V[o + i + j, b]
        i += 8
    for b in range(nb):
        OUT[b] = ((R[0, b] + R[1, b]) + (R[2, b] + R[3, b])) + ((R[4, b] + R[5, b])
                                                                 + (R[6, b] + R[7, b]))
    while i < n:
        for b in range(nb):
            OUT[b] += V[o + i, b]
        i += 1


@njit(cache=True)
def scratch_rows(n: int) -> int:
    """Rows of the scratch of :func:`accumulate_lanes` (one column per lane)."""
    return 2 * max(n, 1) + 8 + 4


@njit(cache=True)
def accumulate_lanes(k: int, n_steps: int, k_settle: int, E: F64, TAU: F64, CMD: F64,
                     SIG: F64, ACT: F64, SAT: F64, S: F64, DR: F64, LAM: F64, WH: F64,
                     o_w: int, PSI: F64, o_psi: int, n: int, WREF: F64, ETA: F64, fraction: float,
                     bound: float, with_lambda: bool, ACC: F64, T: F64) -> None:
    """Add row k of every lane to the accumulator ``ACC`` (see the module docstring).

    Parameters
    ----------
    k, n_steps : the step and the number of rows; ``k_settle`` the first settled row.
    E : e_k (4, nb); TAU, CMD, SIG, ACT, S, DR, LAM : tau_k, tau_cmd,k, sigma_k, attack
        active, S_k, delta_r_hat_k, lambda_min(M_k) (nb,) (LAM may be any row when not
        ``with_lambda``); SAT: 1 where the actuator saturated (nb,).
    WH, o_w : W_hat_k in rows o_w ... o_w + n - 1 of WH (the controller state, lanes last).
    PSI, o_psi : Psi_ctrl(e_k) in rows o_psi ... of PSI (the controller's scratch).
    WREF : the attacker's W (n, nb) (zeros when not comparable; the caller decides).
    ETA : eta of Theorem 1 (nb,); ``fraction`` the settling band's fraction of the peak,
        ``bound`` Theorem 1's 1/4. ``T`` scratch (:func:`scratch_rows`, nb).

    Every quantity is one pass over the lanes (vector instructions); the settled window and
    the last row are the same for every lane.
    """
    nb = ACC.shape[1]
    settled = k >= k_settle
    tail = k >= (4 * n_steps) // 5  # metric_rules.ultimate_start: the ultimate bound's rows
    m = max(n, 1)
    D2, PW, R, BAD = 0, m, 2 * m, 2 * m + 8
    WERR, DSIG = BAD + 1, BAD + 2
    for b in range(nb):
        T[BAD, b] = (TAU[b] + CMD[b] + SIG[b] + S[b] + ACT[b] + DR[b]) * 0.0
    for j in range(4):
        for b in range(nb):
            e = E[j, b]
            a = abs(e)
            T[BAD, b] += e * 0.0
            _add(ACC, SUM_E2 + j, b, e * e)
            _add(ACC, SUM_EA + j, b, a)
            mx = ACC[A_MAX_E + j, b]
            ACC[A_MAX_E + j, b] = a if a > mx else mx
        if settled:
            for b in range(nb):
                e = E[j, b]
                a = abs(e)
                _add(ACC, SUM_E2S + j, b, e * e)
                _add(ACC, SUM_EAS + j, b, a)
                mx = ACC[A_MAX_ES + j, b]
                ACC[A_MAX_ES + j, b] = a if a > mx else mx
        if j < 2:
            for b in range(nb):
                a = abs(E[j, b])
                if a > ACC[A_PEAK + j, b]:
                    ACC[A_PEAK + j, b] = a
                    # the band of the new peak, max(fraction peak, floor): the old band is
                    # max(fraction old peak, floor) <= it
                    ACC[A_BAND + j, b] = max(fraction * a, ACC[A_BAND + j, b])
                if a > ACC[A_BAND + j, b]:
                    ACC[A_LAST + j, b] = k
            radius = TUBE_RADIUS_X if j == 0 else TUBE_RADIUS_THETA
            for b in range(nb):
                a = abs(E[j, b])
                if a > radius:
                    ACC[A_TUBE_LAST + j, b] = k
                if tail:
                    mx = ACC[A_MAX_EU + j, b]
                    ACC[A_MAX_EU + j, b] = a if a > mx else mx
    for b in range(nb):
        tau = TAU[b]
        cmd = CMD[b]
        sig = SIG[b]
        _add(ACC, SUM_TAU2, b, tau * tau)
        _add(ACC, SUM_CMD2, b, cmd * cmd)
        _add(ACC, SUM_SIG2, b, sig * sig)
        _add(ACC, SUM_S2, b, S[b] * S[b])
        mx = ACC[A_MAX_TAU, b]
        ACC[A_MAX_TAU, b] = abs(tau) if abs(tau) > mx else mx
        ACC[A_N_ACTIVE, b] += 1.0 if ACT[b] != 0.0 else 0.0
        ACC[A_N_SAT, b] += 1.0 if SAT[b] != 0.0 else 0.0
    if k > 0:
        for b in range(nb):
            _add(ACC, SUM_CHAT, b, abs(TAU[b] - ACC[A_PREV_TAU, b]))
            _add(ACC, SUM_CHAT_CMD, b, abs(CMD[b] - ACC[A_PREV_CMD, b]))
    for b in range(nb):
        ACC[A_PREV_TAU, b] = TAU[b]
        ACC[A_PREV_CMD, b] = CMD[b]
    # ||W_hat_k - W|| and sigma_hat_k, summed in numpy's order of a row (norm(axis=1), sum)
    for i in range(n):
        for b in range(nb):
            w = WH[o_w + i, b]
            d = w - WREF[i, b]
            T[D2 + i, b] = d * d
            T[PW + i, b] = PSI[o_psi + i, b] * w
            T[BAD, b] += w * 0.0
    row_sum_lanes(T, D2, n, T[WERR], T[R:R + 8])
    row_sum_lanes(T, PW, n, T[DSIG], T[R:R + 8])
    for b in range(nb):
        werr = np.sqrt(T[WERR, b])
        T[WERR, b] = werr * werr
        T[DSIG, b] -= SIG[b]
        _add(ACC, SUM_W2, b, T[WERR, b])
        _add(ACC, SUM_D2, b, T[DSIG, b] * T[DSIG, b])
    if settled:
        for b in range(nb):
            _add(ACC, SUM_S2S, b, S[b] * S[b])
            _add(ACC, SUM_W2S, b, T[WERR, b])
            _add(ACC, SUM_D2S, b, T[DSIG, b] * T[DSIG, b])
            _add(ACC, SUM_SIG2S, b, SIG[b] * SIG[b])
    if with_lambda:
        for b in range(nb):
            lam = LAM[b]
            T[BAD, b] += lam * 0.0
            _add(ACC, SUM_LAM, b, lam)
            lo = ACC[A_LAM_MIN, b]
            ACC[A_LAM_MIN, b] = lam if lam < lo else lo
            hi = ACC[A_LAM_MAX, b]
            ACC[A_LAM_MAX, b] = lam if lam > hi else hi
            ACC[A_N_THM, b] += 1.0 if ETA[b] * lam > bound else 0.0
    for b in range(nb):
        ACC[A_N_BAD, b] += 0.0 if T[BAD, b] == 0.0 else 1.0  # NaN: a value is not finite
    if k == n_steps - 1:
        for b in range(nb):
            ACC[A_FINAL_DR, b] = DR[b]
        for i in range(n):
            for b in range(nb):
                ACC[A_FINAL_W + i, b] = WH[o_w + i, b]
