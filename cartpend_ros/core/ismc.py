"""Adaptive integral sliding-mode controller with the filtered weight estimator (Section 3).

One compiled step, :func:`controller_lanes`, advances controllers from t_(k-1) to t_k exactly
as model.md section 6 prescribes and computes u_k: the offline and batch loops call it for their
lanes, the ``ismc_controller`` node through :func:`controller_step` (one lane). Equations (paper
numbering):

- sliding surface (26): S = L e - L e(t0) - L I, I = integral of (A + B C) e;
- control (25), (29), (30): u = tau_1 + tau_2 + tau_3, tau_1 = C e, tau_2 = -Psi(e) W_hat,
  tau_3 = -c_1 z - c_2 sign(z), z = (L B) S (scalar input), sign(0) = 0; with the adaptive
  switching gain (36) delta_r_hat replaces c_2; an optional boundary layer beta > 0 replaces
  sign(z) by sat(z / beta);
- filters (12)-(14): xi de_f/dt + e_f = e, xi dtau_f/dt + tau_f = u, xi dY_f/dt + Y_f = Y,
  Y = B Psi(e). Because B is constant, Y_f = B psi_f with psi_f the filtered Psi (n,): the
  same linear filter, applied once to Psi instead of to each of the 4 n entries of Y;
- auxiliaries (17)-(18): dM/dt = -chi M + Y_f^T Y_f, dN/dt = -chi N + Y_f^T ((e - e_f)/xi -
  A e_f - B tau_f);
- adaptive law (24): dW_hat/dt = -Phi (eta (M W_hat - N) - (L B Psi)^T S); Corollary 2 (43):
  the same with eta = 0; switching gain (37): d delta_r_hat/dt = r (|z| - alpha delta_r_hat),
  (44): alpha = 0. Corollary 2 is one choice (``weight_law: gradient``): (43), tau_3 of (36)
  and (44) together.

Options that bound the loop under saturation and long attacks (not in the paper; 0 = off, the
paper's law): ``w_leakage`` sigma adds -sigma Phi W_hat to dW_hat/dt (in the implicit step);
``w_bound`` projects W_hat onto the ball ||W_hat|| <= w_bound after each step; ``delta_r_max``
clips delta_r_hat; ``force_limit`` F saturates tau_cmd to [-F, F] (:func:`command_lane`) and
conditions the integral of (26) and tau_f on the saturated command (anti-windup).

The discretization (model.md section 6, normative) is Tustin for the e and Psi filters, the
exact hold for tau_f, and the trapezoid rule for I, M, N, W_hat and delta_r_hat (the last two
are linear in the unknown, so the implicit step is a small linear solve). ``euler`` replaces
every update by forward Euler, to study a naive digital implementation.

All quantities are in error coordinates: u excludes the feed-forward T (tau_cmd = T + u). The
excitation level lambda_min(M) is computed by :mod:`cartpend_ros.core.eigen`.

Baselines (``control``), computed by the same step so that every study compares like with like
(the estimator runs in all of them; only u differs):

- ``state_feedback``: u = C e (tau_1 alone);
- ``lqr``: u = -K [e; q], q the trapezoid integral of e_1, K from :mod:`cartpend_ros.core.lqr`;
- ``smc``: conventional sliding-mode control, the ISMC without the integral term: S = L e,
  tau_1 = -(L B)^-1 L A e (the equivalent control of S_dot = 0 on the nominal model), tau_2
  and tau_3 as in (25).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cartpend_ros.core.activations import Activation, make_activation, psi_lanes
from cartpend_ros.core.eigen import jacobi_scratch_size, lambda_min_lanes, newton_scratch_rows
from cartpend_ros.core.model import error_system
from cartpend_ros.core.params import CONTROLS, Experiment, n_features

F64 = NDArray[np.float64]

# Controller parameter vector (cp) layout.
P_L, P_C, P_A, P_B, P_ABC, P_KEQ, P_KLQR = 0, 4, 8, 24, 28, 44, 48
(P_LB, P_C1, P_C2, P_XI, P_CHI, P_ETA, P_BETA, P_R, P_ALPHA, P_CTRL, P_COMP, P_FF, P_ADAPT,
 P_EULER, P_DT, P_BTB, P_N, P_RHO, P_TA, P_TB, P_WBOUND, P_LEAK, P_FLIM, P_DRMAX,
 P_MKEEP, P_MGAIN, P_PHI) = range(53, 80)

# Control laws (the slot P_CTRL), codes in the order of params.CONTROLS.
CTRL_ISMC, CTRL_SF, CTRL_LQR, CTRL_SMC = (CONTROLS.index(c) for c in
                                          ('ismc', 'state_feedback', 'lqr', 'smc'))

P_STRUCTURAL = (P_N, P_EULER, P_CTRL, P_COMP, P_ADAPT)
"""The slots of cp that :func:`controller_lanes` reads from its first lane for every lane (the
feature count and the variant flags): the lanes of one call must agree on them, and
:func:`~cartpend_ros.core.loop.simulate_batch` groups experiments by them."""

# Controller state vector (cs) layout: the fixed slots S_*, then from S_TAIL the blocks that
# depend on n, in this order: BLK_PSI_PREV Psi(e_(k-1)) (n), BLK_PSIF psi_f (n), BLK_N N (n),
# BLK_FW f_(k-1) the right side of (24) (n), BLK_W W_hat (n), BLK_FN F^N_(k-1) (n), BLK_M M
# (n x n, row-major), BLK_FM F^M_(k-1) (n x n); :func:`state_block` says where each begins.
S_EPREV, S_EF, S_E0, S_TAUF, S_I = 0, 4, 8, 12, 13
S_DR, S_UPREV, S_GPREV, S_K, S_LAM, S_Q, S_DEF = 17, 18, 19, 20, 21, 22, 23
S_TAIL = 24
BLK_PSI_PREV, BLK_PSIF, BLK_N, BLK_FW, BLK_W, BLK_FN, BLK_M, BLK_FM = range(8)

# Output vector layout.
O_U, O_TAU1, O_TAU2, O_TAU3, O_S, O_Z, O_DR, O_LMIN = range(8)
N_OUT = O_LMIN + 1

SC_PSI = 0  # first scratch row of controller_lanes: Psi(e_k) of the step, (n, nb)


@njit(cache=True)
def state_block(n: int, block: int) -> int:
    """Index of the first entry of ``block`` (``BLK_W``, ``BLK_M`` ...) in the controller state
    vector for n features; ``state_block(n, BLK_FM + 1)`` is the length of the vector."""
    if block <= BLK_M:
        return S_TAIL + block * n
    return S_TAIL + BLK_M * n + (block - BLK_M) * n * n


def state_size(n: int) -> int:
    """Length of the controller state vector for n features."""
    return int(state_block(n, BLK_FM + 1))


class ControllerSetup(NamedTuple):
    """Everything :func:`controller_step` needs besides the state: packed parameters ``cp``,
    the controller's activation, the initial state ``cs0`` and the feature count ``n``."""

    cp: F64
    act: Activation
    cs0: F64
    n: int


def pack_controller(exp: Experiment) -> ControllerSetup:
    """Pack the controller parameters of ``exp`` (nominal model, gains, variant flags)."""
    c = exp.ismc_controller
    A, B = error_system(exp.robot)
    L = np.asarray(c.L, dtype=np.float64)
    C = np.asarray(c.C, dtype=np.float64)
    n = n_features(c.psi, c.rbf_centers)
    dt = exp.dt_ns / 1e9
    gradient = c.weight_law == 'gradient'
    h = dt / (2.0 * c.xi)
    cp = np.zeros(P_PHI + n)
    cp[P_L:P_L + 4] = L
    cp[P_C:P_C + 4] = C
    cp[P_A:P_A + 16] = A.ravel()
    cp[P_B:P_B + 4] = B
    cp[P_ABC:P_ABC + 16] = (A + np.outer(B, C)).ravel()
    cp[P_LB] = float(L @ B)
    cp[P_C1] = c.c1
    cp[P_C2] = c.c2
    cp[P_XI] = c.xi
    cp[P_CHI] = c.chi
    cp[P_ETA] = 0.0 if gradient else c.eta  # (43) is (24) with eta = 0
    cp[P_BETA] = c.boundary_layer
    cp[P_R] = c.r
    cp[P_ALPHA] = 0.0 if gradient else c.alpha  # (44) is (37) with alpha = 0
    cp[P_CTRL] = float(CONTROLS.index(c.control))
    LA = L @ A
    cp[P_KEQ:P_KEQ + 4] = -LA / cp[P_LB] if cp[P_LB] != 0.0 else 0.0
    if c.control == 'lqr':
        from cartpend_ros.core.lqr import lqr_integral

        cp[P_KLQR:P_KLQR + 5] = lqr_integral(A, B, c.lqr_Q, c.lqr_R).K
    cp[P_COMP] = 1.0 if c.compensation else 0.0
    cp[P_FF] = 1.0 if c.feedforward else 0.0
    cp[P_ADAPT] = 1.0 if (c.switching == 'adaptive' or gradient) else 0.0  # (36) in Cor. 2
    cp[P_EULER] = 1.0 if c.discretization == 'euler' else 0.0
    cp[P_DT] = dt
    cp[P_BTB] = float(B @ B)
    cp[P_N] = float(n)
    cp[P_RHO] = np.exp(-dt / c.xi)
    cp[P_TA] = (1.0 - h) / (1.0 + h)
    cp[P_TB] = h / (1.0 + h)
    cp[P_WBOUND] = c.w_bound
    cp[P_LEAK] = c.w_leakage
    cp[P_FLIM] = c.force_limit
    cp[P_DRMAX] = c.delta_r_max
    hc = 0.5 * c.chi * dt  # the trapezoid step of (17)-(18): M_k = (keep M + dt/2 F) gain
    cp[P_MKEEP] = 1.0 - hc
    cp[P_MGAIN] = 1.0 / (1.0 + hc)
    cp[P_PHI:P_PHI + n] = c.Phi
    cs0 = np.zeros(state_size(n))
    w_hat_view(cs0, n)[:] = c.W_hat0
    act = make_activation(c.psi, c.rbf_centers, c.rbf_width)
    return ControllerSetup(cp, act, cs0, n)


@njit(cache=True, error_model='numpy')
def controller_lanes(k: int, E: F64, CP: F64, kind: int, CENT: F64, WIDTH: F64, CS: F64,
                     SC: F64, OUT: F64, LW: F64, with_lambda: bool) -> None:
    """Advance ``nb`` controllers (lanes) to step ``k`` at once and compute their u_k.

    The one implementation of the controller: :func:`controller_step` is this with one lane.
    Every array has the lanes on its last axis, so each equation below is a loop over the lanes
    that the compiler turns into vector instructions (the experiments of a batch step in
    lockstep); each lane's arithmetic is the same whatever the number of lanes, so a lane of
    a batch is bit for bit the experiment run alone.

    Parameters
    ----------
    k : step index; k = 0 initializes (e(t0) = e_0, all filters and M, N zero).
    E : (4, nb) tracking errors e_k = [x - x_d, theta - theta_d, x_dot - x_dot_d,
        theta_dot - theta_dot_d].
    CP : (P_PHI + n, nb) packed parameters (:func:`pack_controller`), one column per lane; the
        slots :data:`P_STRUCTURAL` (n and the variant flags) are read from the first lane and
        must be the same in every lane.
    kind, CENT, WIDTH : the activation Psi: its kind, (nb, n, 4) centres and (nb,) widths.
    CS : (state_size(n), nb) states, updated in place.
    SC : (lane_scratch_rows(n), nb) scratch.
    OUT : (N_OUT, nb) outputs [u, tau_1, tau_2, tau_3, S, z, delta_r_hat, lambda_min(M)] (N,
        except S, z in the units of L e and lambda_min in those of M).
    LW : (jacobi_scratch_size(n),) scratch for lambda_min (its Jacobi fallback).
    with_lambda : compute lambda_min(M_k) (else OUT[O_LMIN] is NaN).
    """
    nb = E.shape[1]
    n = int(CP[P_N, 0])
    euler = CP[P_EULER, 0] != 0.0
    law = int(CP[P_CTRL, 0])
    comp = CP[P_COMP, 0] != 0.0
    adapt = CP[P_ADAPT, 0] != 0.0
    o_psi_prev = state_block(n, BLK_PSI_PREV)
    o_psif = state_block(n, BLK_PSIF)
    o_N = state_block(n, BLK_N)
    o_fw = state_block(n, BLK_FW)
    o_W = state_block(n, BLK_W)
    o_FN = state_block(n, BLK_FN)
    o_M = state_block(n, BLK_M)
    o_FM = state_block(n, BLK_FM)
    c_psi = SC_PSI
    c_rhs, c_A, c_btv, c_S, c_low, c_lam = _scratch_rows(n)

    psi_lanes(kind, CENT, WIDTH, E, SC, c_psi)

    if k == 0:
        for i in range(4):
            for b in range(nb):
                CS[S_E0 + i, b] = E[i, b]
                CS[S_EF + i, b] = 0.0
                CS[S_I + i, b] = 0.0
        for b in range(nb):
            CS[S_TAUF, b] = 0.0
            CS[S_Q, b] = 0.0
        for i in range(n):
            for b in range(nb):
                CS[o_psif + i, b] = 0.0
                CS[o_N + i, b] = 0.0
                CS[o_FN + i, b] = 0.0
        for i in range(n * n):
            for b in range(nb):
                CS[o_M + i, b] = 0.0
                CS[o_FM + i, b] = 0.0
    else:
        # --- filters (12)-(14) and the integral of (26) ---
        if euler:
            for i in range(4):
                for b in range(nb):
                    g = CP[P_DT, b] / CP[P_XI, b]
                    CS[S_EF + i, b] += g * (CS[S_EPREV + i, b] - CS[S_EF + i, b])
            for i in range(n):
                for b in range(nb):
                    g = CP[P_DT, b] / CP[P_XI, b]
                    CS[o_psif + i, b] += g * (CS[o_psi_prev + i, b] - CS[o_psif + i, b])
            for b in range(nb):
                g = CP[P_DT, b] / CP[P_XI, b]
                CS[S_TAUF, b] += g * (CS[S_UPREV, b] - CS[S_TAUF, b])
            for i in range(4):
                for b in range(nb):
                    SC[c_S, b] = 0.0
                for j in range(4):
                    for b in range(nb):
                        SC[c_S, b] += CP[P_ABC + 4 * i + j, b] * CS[S_EPREV + j, b]
                for b in range(nb):
                    CS[S_I + i, b] += CP[P_DT, b] * SC[c_S, b]
                    if CP[P_FLIM, b] > 0.0:  # anti-windup: the deficit of u_(k-1), held
                        CS[S_I + i, b] += CP[P_DT, b] * CP[P_B + i, b] * CS[S_DEF, b]
            for b in range(nb):
                CS[S_Q, b] += CP[P_DT, b] * CS[S_EPREV, b]
        else:
            for i in range(4):
                for b in range(nb):
                    CS[S_EF + i, b] = (CP[P_TA, b] * CS[S_EF + i, b]
                                       + CP[P_TB, b] * (CS[S_EPREV + i, b] + E[i, b]))
            for i in range(n):
                for b in range(nb):
                    CS[o_psif + i, b] = (CP[P_TA, b] * CS[o_psif + i, b]
                                         + CP[P_TB, b] * (CS[o_psi_prev + i, b]
                                                          + SC[c_psi + i, b]))
            for b in range(nb):
                rho = CP[P_RHO, b]
                CS[S_TAUF, b] = rho * CS[S_TAUF, b] + (1.0 - rho) * CS[S_UPREV, b]
            for i in range(4):
                for b in range(nb):
                    SC[c_S, b] = 0.0
                for j in range(4):
                    for b in range(nb):
                        SC[c_S, b] += CP[P_ABC + 4 * i + j, b] * (CS[S_EPREV + j, b] + E[j, b])
                for b in range(nb):
                    CS[S_I + i, b] += 0.5 * CP[P_DT, b] * SC[c_S, b]
                    if CP[P_FLIM, b] > 0.0:  # anti-windup: the deficit of u_(k-1), held
                        CS[S_I + i, b] += CP[P_DT, b] * CP[P_B + i, b] * CS[S_DEF, b]
            for b in range(nb):
                CS[S_Q, b] += 0.5 * CP[P_DT, b] * (CS[S_EPREV, b] + E[0, b])
        # --- auxiliaries (17)-(18) ---
        # F^M = Y_f^T Y_f = |B|^2 psi_f psi_f^T, F^N = Y_f^T v = psi_f (B^T v),
        # v = (e - e_f)/xi - A e_f - B tau_f.
        for b in range(nb):
            SC[c_btv, b] = 0.0
        for i in range(4):
            for b in range(nb):
                SC[c_S, b] = 0.0
            for j in range(4):
                for b in range(nb):
                    SC[c_S, b] += CP[P_A + 4 * i + j, b] * CS[S_EF + j, b]
            for b in range(nb):
                vi = ((E[i, b] - CS[S_EF + i, b]) / CP[P_XI, b] - SC[c_S, b]
                      - CP[P_B + i, b] * CS[S_TAUF, b])
                SC[c_btv, b] += CP[P_B + i, b] * vi
        if euler:
            for i in range(n):
                for b in range(nb):
                    CS[o_N + i, b] += CP[P_DT, b] * (-CP[P_CHI, b] * CS[o_N + i, b]
                                                     + CS[o_FN + i, b])
                    CS[o_FN + i, b] = CS[o_psif + i, b] * SC[c_btv, b]
                for j in range(n):
                    ij = i * n + j
                    for b in range(nb):
                        CS[o_M + ij, b] += CP[P_DT, b] * (-CP[P_CHI, b] * CS[o_M + ij, b]
                                                          + CS[o_FM + ij, b])
                        CS[o_FM + ij, b] = CP[P_BTB, b] * CS[o_psif + i, b] * CS[o_psif + j, b]
        else:
            for i in range(n):
                for b in range(nb):
                    fn = CS[o_psif + i, b] * SC[c_btv, b]
                    CS[o_N + i, b] = (CP[P_MKEEP, b] * CS[o_N + i, b] + 0.5 * CP[P_DT, b]
                                      * (CS[o_FN + i, b] + fn)) * CP[P_MGAIN, b]
                    CS[o_FN + i, b] = fn
                for j in range(n):
                    ij = i * n + j
                    for b in range(nb):
                        fm = CP[P_BTB, b] * CS[o_psif + i, b] * CS[o_psif + j, b]
                        CS[o_M + ij, b] = (CP[P_MKEEP, b] * CS[o_M + ij, b] + 0.5 * CP[P_DT, b]
                                           * (CS[o_FM + ij, b] + fm)) * CP[P_MGAIN, b]
                        CS[o_FM + ij, b] = fm

    # --- sliding surface (26); the conventional SMC's S = L e has no integral term ---
    for b in range(nb):
        SC[c_S, b] = 0.0
    if law == CTRL_SMC:
        for i in range(4):
            for b in range(nb):
                SC[c_S, b] += CP[P_L + i, b] * E[i, b]
    else:
        for i in range(4):
            for b in range(nb):
                SC[c_S, b] += CP[P_L + i, b] * (E[i, b] - CS[S_E0 + i, b] - CS[S_I + i, b])

    if k > 0:
        # --- adaptive law (24) / (43), trapezoid: (I + dt/2 eta Phi M) W = W_prev + dt/2 (...)
        if euler:
            for i in range(n):
                for b in range(nb):
                    CS[o_W + i, b] += CP[P_DT, b] * CS[o_fw + i, b]
            for b in range(nb):
                CS[S_DR, b] += CP[P_DT, b] * CS[S_GPREV, b]
        else:
            for i in range(n):
                for b in range(nb):
                    hd = 0.5 * CP[P_DT, b]
                    phi = CP[P_PHI + i, b]
                    SC[c_rhs + i, b] = CS[o_W + i, b] + hd * (
                        CS[o_fw + i, b] + CP[P_ETA, b] * phi * CS[o_N + i, b]
                        + phi * CP[P_LB, b] * SC[c_psi + i, b] * SC[c_S, b])
                for j in range(n):
                    for b in range(nb):
                        SC[c_A + i * n + j, b] = (0.5 * CP[P_DT, b] * CP[P_ETA, b]
                                                  * CP[P_PHI + i, b] * CS[o_M + i * n + j, b])
                for b in range(nb):
                    SC[c_A + i * n + i, b] += 1.0 + (0.5 * CP[P_DT, b] * CP[P_LEAK, b]
                                                     * CP[P_PHI + i, b])
            # Gaussian elimination without pivoting: A = I + dt/2 eta Phi M is Phi times the
            # positive definite Phi^-1 + dt/2 eta M, for which it is stable (and with eta = 0,
            # A = I and W = rhs exactly).
            # (the multipliers f of a row into the free row c_btv first, then each entry over
            # the lanes: vector instructions, each lane's operations unchanged)
            for col in range(n):
                for r in range(col + 1, n):
                    for b in range(nb):
                        SC[c_btv, b] = SC[c_A + r * n + col, b] / SC[c_A + col * n + col, b]
                    for j in range(col, n):
                        for b in range(nb):
                            SC[c_A + r * n + j, b] -= SC[c_btv, b] * SC[c_A + col * n + j, b]
                    for b in range(nb):
                        SC[c_rhs + r, b] -= SC[c_btv, b] * SC[c_rhs + col, b]
            for r in range(n - 1, -1, -1):
                for j in range(r + 1, n):
                    for b in range(nb):
                        SC[c_rhs + r, b] -= SC[c_A + r * n + j, b] * SC[c_rhs + j, b]
                for b in range(nb):
                    SC[c_rhs + r, b] = SC[c_rhs + r, b] / SC[c_A + r * n + r, b]
            for i in range(n):
                for b in range(nb):
                    CS[o_W + i, b] = SC[c_rhs + i, b]
            for b in range(nb):
                hd = 0.5 * CP[P_DT, b]
                z = CP[P_LB, b] * SC[c_S, b]
                CS[S_DR, b] = ((CS[S_DR, b] + hd * (CS[S_GPREV, b] + CP[P_R, b] * abs(z)))
                               / (1.0 + hd * CP[P_R, b] * CP[P_ALPHA, b]))
        bounded = False  # the options off in every lane (the paper's law): nothing to bound
        for b in range(nb):
            if CP[P_WBOUND, b] > 0.0 or CP[P_DRMAX, b] > 0.0:
                bounded = True
        if bounded:
            _bound_estimates(CP, CS, SC[c_low], o_W, n)

    # right sides at step k, kept for the next trapezoid step
    for i in range(n):
        for b in range(nb):
            SC[c_rhs + i, b] = 0.0
        for j in range(n):
            for b in range(nb):
                SC[c_rhs + i, b] += CS[o_M + i * n + j, b] * CS[o_W + j, b]
        for b in range(nb):
            phi = CP[P_PHI + i, b]
            CS[o_fw + i, b] = -phi * (CP[P_ETA, b] * (SC[c_rhs + i, b] - CS[o_N + i, b])
                                      - CP[P_LB, b] * SC[c_psi + i, b] * SC[c_S, b])
            if CP[P_LEAK, b] > 0.0:  # sigma-modification
                CS[o_fw + i, b] -= phi * CP[P_LEAK, b] * CS[o_W + i, b]
    for b in range(nb):
        z = CP[P_LB, b] * SC[c_S, b]
        CS[S_GPREV, b] = CP[P_R, b] * (abs(z) - CP[P_ALPHA, b] * CS[S_DR, b])

    # --- control (25), (29), (30) / (36); tau_1 of the baselines (core/lqr.py, smc) ---
    for b in range(nb):
        OUT[O_TAU1, b] = 0.0
        OUT[O_TAU2, b] = 0.0
        OUT[O_TAU3, b] = 0.0
    if law == CTRL_LQR:  # u = -K [e; q]
        for i in range(4):
            for b in range(nb):
                OUT[O_TAU1, b] -= CP[P_KLQR + i, b] * E[i, b]
        for b in range(nb):
            OUT[O_TAU1, b] -= CP[P_KLQR + 4, b] * CS[S_Q, b]
    elif law == CTRL_SMC:  # the equivalent control -(L B)^-1 L A e of S = L e
        for i in range(4):
            for b in range(nb):
                OUT[O_TAU1, b] += CP[P_KEQ + i, b] * E[i, b]
    else:
        for i in range(4):
            for b in range(nb):
                OUT[O_TAU1, b] += CP[P_C + i, b] * E[i, b]
    if law in (CTRL_ISMC, CTRL_SMC):
        if comp:
            for i in range(n):
                for b in range(nb):
                    OUT[O_TAU2, b] -= SC[c_psi + i, b] * CS[o_W + i, b]
        for b in range(nb):
            z = CP[P_LB, b] * SC[c_S, b]
            gain = CS[S_DR, b] if adapt else CP[P_C2, b]
            beta = CP[P_BETA, b]
            if beta > 0.0:
                q = z / beta
                sw = 1.0 if q > 1.0 else (-1.0 if q < -1.0 else q)
            else:
                sw = 1.0 if z > 0.0 else (-1.0 if z < 0.0 else 0.0)
            OUT[O_TAU3, b] = -CP[P_C1, b] * z - gain * sw
    for b in range(nb):
        u = OUT[O_TAU1, b] + OUT[O_TAU2, b] + OUT[O_TAU3, b]
        OUT[O_U, b] = u
        OUT[O_S, b] = SC[c_S, b]
        OUT[O_Z, b] = CP[P_LB, b] * SC[c_S, b]
        OUT[O_DR, b] = CS[S_DR, b]
        CS[S_UPREV, b] = u
        CS[S_K, b] = k
    for i in range(4):
        for b in range(nb):
            CS[S_EPREV + i, b] = E[i, b]
    for i in range(n):
        for b in range(nb):
            CS[o_psi_prev + i, b] = SC[c_psi + i, b]
    if with_lambda and k > 0:
        # (17) shrinks M by at most the factor g per step, so g lambda_min(M_(k-1)) is a lower
        # bound for Newton (1 - 1e-9: a margin for the rounding of M)
        for b in range(nb):
            hc = 0.5 * CP[P_CHI, b] * CP[P_DT, b]
            g = (1.0 - 2.0 * hc) if euler else (1.0 - hc) / (1.0 + hc)
            SC[c_low, b] = g * (1.0 - 1e-9) * CS[S_LAM, b]
        lambda_min_lanes(CS, o_M, n, SC[c_low], OUT[O_LMIN], SC[c_lam:], LW)
        for b in range(nb):
            CS[S_LAM, b] = OUT[O_LMIN, b]
    elif with_lambda:
        for b in range(nb):
            CS[S_LAM, b] = 0.0
            OUT[O_LMIN, b] = 0.0  # M_0 = 0
    else:
        for b in range(nb):
            OUT[O_LMIN, b] = np.nan


@njit(cache=True)
def _bound_estimates(CP: F64, CS: F64, R: F64, o_W: int, n: int) -> None:
    """The options that bound the estimates after their step: W_hat projected onto the ball
    ||W_hat|| <= w_bound, delta_r_hat clipped to delta_r_max (0: off); ``R`` a scratch row."""
    nb = CS.shape[1]
    for b in range(nb):
        R[b] = 0.0
    for i in range(n):
        for b in range(nb):
            R[b] += CS[o_W + i, b] * CS[o_W + i, b]
    for b in range(nb):
        wb = CP[P_WBOUND, b]
        if wb > 0.0 and R[b] > wb * wb:
            f = wb / np.sqrt(R[b])
            for i in range(n):
                CS[o_W + i, b] *= f
        dm = CP[P_DRMAX, b]
        if dm > 0.0 and CS[S_DR, b] > dm:
            CS[S_DR, b] = dm


@njit(cache=True, inline='always')
def command_lane(b: int, T: float, CP: F64, CS: F64, OUT: F64) -> float:
    """tau_cmd of lane ``b`` after :func:`controller_lanes`: T + u_k (feed-forward) or u_k; with
    a known force limit F > 0, sat(.) to [-F, F], and the saturated command in error
    coordinates is what tau_f filters and the integral of (26) is conditioned on from the next
    step (anti-windup: I gets dt B (u_sat - u) per step, so that S does not integrate the force
    the actuator cannot deliver)."""
    u = OUT[O_U, b]
    ff = CP[P_FF, b] != 0.0
    cmd = (T + u) if ff else u
    f = CP[P_FLIM, b]
    if f > 0.0:
        if cmd > f or cmd < -f:
            cmd = f if cmd > f else -f
            usat = (cmd - T) if ff else cmd
        else:
            usat = u
        CS[S_DEF, b] = usat - u
        CS[S_UPREV, b] = usat
    return float(cmd)


@njit(cache=True)
def controller_step(k: int, e: F64, cp: F64, kind: int, centers: F64, width: float,
                    cs: F64, scratch: F64, out: F64, with_lambda: bool) -> None:
    """Advance the controller to step ``k`` given the error e_k (4,), and compute u_k:
    :func:`controller_lanes` with one lane.

    ``cp`` packed parameters (:func:`pack_controller`), ``kind, centers, width`` the
    activation, ``cs`` the state (:func:`state_size`, updated in place), ``scratch`` at least
    :func:`scratch_size` floats, ``out`` (N_OUT,) the outputs of :func:`controller_lanes`.
    """
    n = int(cp[P_N])
    ns = cs.shape[0]
    nsc = lane_scratch_rows(n)
    cent = centers.reshape((1, centers.shape[0], centers.shape[1]))
    width1 = np.full(1, width)
    controller_lanes(k, e.reshape((4, 1)), cp.reshape((cp.shape[0], 1)), kind, cent, width1,
                     cs.reshape((ns, 1)), scratch[:nsc].reshape((nsc, 1)),
                     out.reshape((out.shape[0], 1)), scratch[nsc:nsc + jacobi_scratch_size(n)],
                     with_lambda)


@njit(cache=True)
def _scratch_rows(n: int) -> tuple[int, int, int, int, int, int]:
    """First rows of the blocks of the scratch ``SC`` of :func:`controller_lanes`, after
    Psi(e_k) (n rows at SC_PSI): the right side of the W_hat solve (n), its matrix (n^2),
    B^T v, S_k and Newton's lower bound (one row each), then the scratch of lambda_min_lanes
    (newton_scratch_rows(n))."""
    c_rhs = SC_PSI + n
    c_A = c_rhs + n
    c_btv = c_A + n * n
    c_S = c_btv + 1
    c_low = c_S + 1
    c_lam = c_low + 1
    return c_rhs, c_A, c_btv, c_S, c_low, c_lam


@njit(cache=True)
def lane_scratch_rows(n: int) -> int:
    """Rows of the scratch ``SC`` of :func:`controller_lanes` (one column per lane)."""
    return _scratch_rows(n)[-1] + newton_scratch_rows(n)


@njit(cache=True)
def scratch_size(n: int) -> int:
    """Length of the scratch array :func:`controller_step` needs (one lane and lambda_min)."""
    return lane_scratch_rows(n) + jacobi_scratch_size(n)


def w_hat_view(cs: F64, n: int) -> F64:
    """The W_hat block (n,) of a controller state vector (a view)."""
    o = int(state_block(n, BLK_W))
    return cs[o:o + n]


def m_view(cs: F64, n: int) -> F64:
    """The M block (n, n) of a controller state vector (a view)."""
    o = int(state_block(n, BLK_M))
    return cs[o:o + n * n].reshape(n, n)


def n_view(cs: F64, n: int) -> F64:
    """The N block (n,) of a controller state vector (a view)."""
    o = int(state_block(n, BLK_N))
    return cs[o:o + n]
