"""Where the batch kernel finds each recorded column of a row, and the writing of a row.

:func:`~cartpend_ros.core.loop._run_lanes` records the columns ``sel`` (positions in a row of
:func:`~cartpend_ros.core.columns.table_columns`) of each step: :func:`column_sources` says,
once per call, where each comes from (a kind ``K_*`` and an index), and :func:`write_row`
copies them for every lane, one column at a time over the lanes.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cartpend_ros.core.columns import (
    COL_ATTACK,
    COL_EFFORT,
    COL_EFFORT_CMD,
    COL_REFERENCE,
    COL_SLIDING_SURFACE,
    COL_STATE,
    COL_T,
    COL_W_HAT,
    EXTRA_ATTACK_ACTIVE,
    EXTRA_DELTA_R_HAT,
    EXTRA_EFFORT_APPLIED,
    EXTRA_LAMBDA_MIN,
    EXTRA_MEASURED,
    EXTRA_RECEIVED,
    EXTRA_REFERENCE_INPUT,
    EXTRA_SATURATED,
    EXTRA_TAU_1,
    EXTRA_TAU_2,
    EXTRA_TAU_3,
    N_EXTRA,
)
from cartpend_ros.core.detection import N_DOUT
from cartpend_ros.core.ismc import O_DR, O_LMIN, O_S, O_TAU1, O_TAU2, O_TAU3

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

# Where the loop finds a recorded column: the time, a row of the plant state X or of the
# reference state R, of the controller's outputs or state, or one of its per-lane arrays.
# K_DET: the detector's output of the step (core/detection.py).
(K_T, K_X, K_R, K_OUT, K_CS, K_CMD, K_TAU, K_SIG, K_TT, K_ACT, K_Y, K_APP, K_SAT, K_YC,
 K_DET) = range(15)


@njit(cache=True)
def column_sources(n: int, o_w: int, sel: I64, sense: bool, satt: bool, act: bool
                   ) -> tuple[I64, I64]:
    """(kind, index) of each recorded column ``sel``: K_* and the row of its source. ``o_w``
    is where W_hat begins in the controller state; ``sense``, ``satt`` and ``act`` say whether
    the sensors, a sensor attack and the actuator model are on (else y_k = x_k, y_c,k = y_k
    and the applied force is tau)."""
    c_x = COL_W_HAT + n  # the columns after the weights
    nsel = sel.shape[0]
    kind = np.empty(c_x + N_EXTRA + N_DOUT, dtype=np.int64)
    index = np.zeros(c_x + N_EXTRA + N_DOUT, dtype=np.int64)
    kind[COL_T] = K_T
    for i in range(4):
        kind[COL_STATE[i]] = K_X
        index[COL_STATE[i]] = i
        kind[COL_REFERENCE[i]] = K_R
        index[COL_REFERENCE[i]] = i
    kind[COL_EFFORT_CMD] = K_CMD
    kind[COL_EFFORT] = K_TAU
    kind[COL_ATTACK] = K_SIG
    kind[COL_SLIDING_SURFACE] = K_OUT
    index[COL_SLIDING_SURFACE] = O_S
    for i in range(n):
        kind[COL_W_HAT + i] = K_CS
        index[COL_W_HAT + i] = o_w + i
    kind[c_x + EXTRA_REFERENCE_INPUT] = K_TT
    kind[c_x + EXTRA_ATTACK_ACTIVE] = K_ACT
    kind[c_x + EXTRA_EFFORT_APPLIED] = K_APP if act else K_TAU
    kind[c_x + EXTRA_SATURATED] = K_SAT
    for i in range(4):
        kind[c_x + EXTRA_MEASURED[i]] = K_Y if sense else K_X
        index[c_x + EXTRA_MEASURED[i]] = i
        kind[c_x + EXTRA_RECEIVED[i]] = K_YC if satt else (K_Y if sense else K_X)
        index[c_x + EXTRA_RECEIVED[i]] = i
    for x, o in ((EXTRA_DELTA_R_HAT, O_DR), (EXTRA_LAMBDA_MIN, O_LMIN), (EXTRA_TAU_1, O_TAU1),
                 (EXTRA_TAU_2, O_TAU2), (EXTRA_TAU_3, O_TAU3)):
        kind[c_x + x] = K_OUT
        index[c_x + x] = o
    for j in range(N_DOUT):
        kind[c_x + N_EXTRA + j] = K_DET
        index[c_x + N_EXTRA + j] = j
    SRC = np.empty(nsel, dtype=np.int64)
    IDX = np.empty(nsel, dtype=np.int64)
    for j in range(nsel):
        SRC[j] = kind[sel[j]]
        IDX[j] = index[sel[j]]
    return SRC, IDX


@njit(cache=True, inline='always')
def write_row(OUT: F64, k: int, SRC: I64, IDX: I64, t: float, X: F64, R: F64, COUT: F64,
              CS: F64, Y: F64, YC: F64, DOUT: F64, CMD: F64, TAU: F64, SIG: F64, TT: F64,
              APP: F64, SAT: F64, ACT: F64) -> None:
    """Row k of every lane b into OUT[b, k] from the sources :func:`column_sources` gave.
    One loop per source array, written out: one loop over an array selected per column
    measured 3-4 % slower with the default columns (100 x 10 s, alternating runs)."""
    nb = X.shape[1]
    nsel = SRC.shape[0]
    for j in range(nsel):
        kd = SRC[j]
        ix = IDX[j]
        if kd == K_T:
            for b in range(nb):
                OUT[b, k, j] = t
        elif kd == K_X:
            for b in range(nb):
                OUT[b, k, j] = X[ix, b]
        elif kd == K_R:
            for b in range(nb):
                OUT[b, k, j] = R[ix, b]
        elif kd == K_OUT:
            for b in range(nb):
                OUT[b, k, j] = COUT[ix, b]
        elif kd == K_CS:
            for b in range(nb):
                OUT[b, k, j] = CS[ix, b]
        elif kd == K_Y:
            for b in range(nb):
                OUT[b, k, j] = Y[ix, b]
        elif kd == K_YC:
            for b in range(nb):
                OUT[b, k, j] = YC[ix, b]
        elif kd == K_DET:
            for b in range(nb):
                OUT[b, k, j] = DOUT[b, ix]
        else:
            L = CMD if kd == K_CMD else (TAU if kd == K_TAU else (
                SIG if kd == K_SIG else (TT if kd == K_TT else (
                    APP if kd == K_APP else (SAT if kd == K_SAT else ACT)))))
            for b in range(nb):
                OUT[b, k, j] = L[b]
