"""Adaptive integral sliding-mode controller with the filtered weight estimator (Section 3).

One compiled step, :func:`controller_step`, advances the controller from t_(k-1) to t_k exactly
as model.md section 6 prescribes and computes u_k; the offline loop, the batch loop and the
``ismc_controller`` node all call it. Equations (paper numbering):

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
  (44): alpha = 0.

The discretization (model.md section 6, normative) is Tustin for the e and Psi filters, the
exact hold for tau_f, and the trapezoid rule for I, M, N, W_hat and delta_r_hat (the last two
are linear in the unknown, so the implicit step is a small linear solve). ``euler`` replaces
every update by forward Euler, to study a naive digital implementation.

All quantities are in error coordinates: u excludes the feed-forward T (tau_cmd = T + u).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cartpend_ros.core.activations import Activation, make_activation, psi_eval
from cartpend_ros.core.model import error_system
from cartpend_ros.core.params import Experiment, n_features

F64 = NDArray[np.float64]

# Controller parameter vector (cp) layout.
P_L, P_C, P_A, P_B, P_ABC = 0, 4, 8, 24, 28
(P_LB, P_C1, P_C2, P_XI, P_CHI, P_ETA, P_BETA, P_R, P_ALPHA, P_SF, P_COMP, P_FF, P_ADAPT,
 P_EULER, P_DT, P_BTB, P_N, P_RHO, P_TA, P_TB, P_PHI) = range(44, 65)

# Controller state vector (cs) layout; the n-dependent blocks follow at S_TAIL.
S_EPREV, S_EF, S_E0, S_TAUF, S_I = 0, 4, 8, 12, 13
S_DR, S_UPREV, S_GPREV, S_K = 17, 18, 19, 20
S_TAIL = 21

# Output vector layout.
O_U, O_TAU1, O_TAU2, O_TAU3, O_S, O_Z, O_DR, O_LMIN = range(8)
N_OUT = 8


def state_size(n: int) -> int:
    """Length of the controller state vector for n features."""
    return S_TAIL + 6 * n + 2 * n * n


class ControllerSetup(NamedTuple):
    """Everything :func:`controller_step` needs besides the state: packed parameters ``cp``,
    the controller's activation, the initial state ``cs0`` and the scratch size."""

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
    cp[P_SF] = 1.0 if c.control == 'state_feedback' else 0.0
    cp[P_COMP] = 1.0 if c.compensation else 0.0
    cp[P_FF] = 1.0 if c.feedforward else 0.0
    cp[P_ADAPT] = 1.0 if c.switching == 'adaptive' else 0.0
    cp[P_EULER] = 1.0 if c.discretization == 'euler' else 0.0
    cp[P_DT] = dt
    cp[P_BTB] = float(B @ B)
    cp[P_N] = float(n)
    cp[P_RHO] = np.exp(-dt / c.xi)
    cp[P_TA] = (1.0 - h) / (1.0 + h)
    cp[P_TB] = h / (1.0 + h)
    cp[P_PHI:P_PHI + n] = c.Phi
    cs0 = np.zeros(state_size(n))
    o = S_TAIL + 4 * n  # W_hat block, see _blocks
    cs0[o:o + n] = c.W_hat0
    act = make_activation(c.psi, c.rbf_centers, c.rbf_width)
    return ControllerSetup(cp, act, cs0, n)


@njit(cache=True)
def _sw(z: float, beta: float) -> float:
    """sign(z) with sign(0) = 0, or sat(z / beta) inside a boundary layer beta > 0."""
    if beta > 0.0:
        s = z / beta
        return 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    return 1.0 if z > 0.0 else (-1.0 if z < 0.0 else 0.0)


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


@njit(cache=True)
def _solve(Amat: F64, b: F64, n: int) -> None:
    """Solve Amat x = b in place (x into b) by Gaussian elimination with partial pivoting."""
    for col in range(n):
        piv = col
        big = abs(Amat[col * n + col])
        for r in range(col + 1, n):
            v = abs(Amat[r * n + col])
            if v > big:
                big = v
                piv = r
        if piv != col:
            for j in range(n):
                tmp = Amat[col * n + j]
                Amat[col * n + j] = Amat[piv * n + j]
                Amat[piv * n + j] = tmp
            tmp = b[col]
            b[col] = b[piv]
            b[piv] = tmp
        d = Amat[col * n + col]
        for r in range(col + 1, n):
            f = Amat[r * n + col] / d
            if f != 0.0:
                for j in range(col, n):
                    Amat[r * n + j] -= f * Amat[col * n + j]
                b[r] -= f * b[col]
    for r in range(n - 1, -1, -1):
        s = b[r]
        for j in range(r + 1, n):
            s -= Amat[r * n + j] * b[j]
        b[r] = s / Amat[r * n + r]


@njit(cache=True)
def controller_step(k: int, e: F64, cp: F64, kind: int, centers: F64, width: float,
                    cs: F64, scratch: F64, out: F64, with_lambda: bool) -> None:
    """Advance the controller to step ``k`` given the error e_k (4,), and compute u_k.

    Parameters
    ----------
    k : step index; k = 0 initializes (e(t0) = e_0, all filters and M, N zero).
    e : tracking error e_k = [x - x_d, theta - theta_d, x_dot - x_dot_d, theta_dot - theta_dot_d].
    cp : packed parameters (:func:`pack_controller`).
    kind, centers, width : the controller's activation Psi.
    cs : state vector (:func:`state_size`), updated in place.
    scratch : work array of at least 4 n + 3 n^2 + 8 floats.
    out : (8,) outputs [u, tau_1, tau_2, tau_3, S, z, delta_r_hat, lambda_min(M)] (N, except S,
        z in the units of L e and lambda_min in those of M).
    with_lambda : compute lambda_min(M_k) (else out[7] is left NaN).
    """
    n = int(cp[P_N])
    dt = cp[P_DT]
    xi = cp[P_XI]
    chi = cp[P_CHI]
    eta = cp[P_ETA]
    LB = cp[P_LB]
    euler = cp[P_EULER] != 0.0
    # n-dependent blocks of the state
    o_psi_prev = S_TAIL
    o_psif = o_psi_prev + n
    o_N = o_psif + n
    o_fw = o_N + n
    o_W = o_fw + n
    o_FN = o_W + n
    o_M = o_FN + n
    o_FM = o_M + n * n
    # scratch blocks
    psi = scratch[0:n]
    FN = scratch[n:2 * n]
    rhs = scratch[2 * n:3 * n]
    v = scratch[3 * n:3 * n + 4]
    FM = scratch[3 * n + 4:3 * n + 4 + n * n]
    Amat = scratch[3 * n + 4 + n * n:3 * n + 4 + 2 * n * n]
    work = scratch[3 * n + 4 + 2 * n * n:3 * n + 4 + 3 * n * n]

    psi_eval(kind, centers, width, e, psi)

    if k == 0:
        for i in range(4):
            cs[S_E0 + i] = e[i]
            cs[S_EF + i] = 0.0
            cs[S_I + i] = 0.0
        cs[S_TAUF] = 0.0
        for i in range(n):
            cs[o_psif + i] = 0.0
            cs[o_N + i] = 0.0
            cs[o_FN + i] = 0.0
        for i in range(n * n):
            cs[o_M + i] = 0.0
            cs[o_FM + i] = 0.0
    else:
        # --- filters (12)-(14) and the integral of (26) ---
        if euler:
            g = dt / xi
            for i in range(4):
                cs[S_EF + i] += g * (cs[S_EPREV + i] - cs[S_EF + i])
            for i in range(n):
                cs[o_psif + i] += g * (cs[o_psi_prev + i] - cs[o_psif + i])
            cs[S_TAUF] += g * (cs[S_UPREV] - cs[S_TAUF])
            for i in range(4):
                s = 0.0
                for j in range(4):
                    s += cp[P_ABC + 4 * i + j] * cs[S_EPREV + j]
                cs[S_I + i] += dt * s
        else:
            ta = cp[P_TA]
            tb = cp[P_TB]
            for i in range(4):
                cs[S_EF + i] = ta * cs[S_EF + i] + tb * (cs[S_EPREV + i] + e[i])
            for i in range(n):
                cs[o_psif + i] = ta * cs[o_psif + i] + tb * (cs[o_psi_prev + i] + psi[i])
            rho = cp[P_RHO]
            cs[S_TAUF] = rho * cs[S_TAUF] + (1.0 - rho) * cs[S_UPREV]
            for i in range(4):
                s = 0.0
                for j in range(4):
                    s += cp[P_ABC + 4 * i + j] * (cs[S_EPREV + j] + e[j])
                cs[S_I + i] += 0.5 * dt * s
        # --- auxiliaries (17)-(18) ---
        # F^M = Y_f^T Y_f = |B|^2 psi_f psi_f^T, F^N = Y_f^T v = psi_f (B^T v),
        # v = (e - e_f)/xi - A e_f - B tau_f.
        btv = 0.0
        for i in range(4):
            s = 0.0
            for j in range(4):
                s += cp[P_A + 4 * i + j] * cs[S_EF + j]
            v[i] = (e[i] - cs[S_EF + i]) / xi - s - cp[P_B + i] * cs[S_TAUF]
            btv += cp[P_B + i] * v[i]
        btb = cp[P_BTB]
        for i in range(n):
            FN[i] = cs[o_psif + i] * btv
            for j in range(n):
                FM[i * n + j] = btb * cs[o_psif + i] * cs[o_psif + j]
        if euler:
            for i in range(n * n):
                cs[o_M + i] += dt * (-chi * cs[o_M + i] + cs[o_FM + i])
            for i in range(n):
                cs[o_N + i] += dt * (-chi * cs[o_N + i] + cs[o_FN + i])
        else:
            a0 = 1.0 - 0.5 * chi * dt
            a1 = 1.0 / (1.0 + 0.5 * chi * dt)
            for i in range(n * n):
                cs[o_M + i] = (a0 * cs[o_M + i] + 0.5 * dt * (cs[o_FM + i] + FM[i])) * a1
            for i in range(n):
                cs[o_N + i] = (a0 * cs[o_N + i] + 0.5 * dt * (cs[o_FN + i] + FN[i])) * a1
        for i in range(n * n):
            cs[o_FM + i] = FM[i]
        for i in range(n):
            cs[o_FN + i] = FN[i]

    # --- sliding surface (26) ---
    S = 0.0
    for i in range(4):
        S += cp[P_L + i] * (e[i] - cs[S_E0 + i] - cs[S_I + i])
    z = LB * S

    if k > 0:
        # --- adaptive law (24) / (43), trapezoid: (I + dt/2 eta Phi M) W = W_prev + dt/2 (...)
        if euler:
            for i in range(n):
                cs[o_W + i] += dt * cs[o_fw + i]
            cs[S_DR] += dt * cs[S_GPREV]
        else:
            for i in range(n):
                phi = cp[P_PHI + i]
                rhs[i] = cs[o_W + i] + 0.5 * dt * (cs[o_fw + i] + eta * phi * cs[o_N + i]
                                                   + phi * LB * psi[i] * S)
                for j in range(n):
                    Amat[i * n + j] = 0.5 * dt * eta * phi * cs[o_M + i * n + j]
                Amat[i * n + i] += 1.0
            if eta != 0.0:
                _solve(Amat, rhs, n)
            for i in range(n):
                cs[o_W + i] = rhs[i]
            r = cp[P_R]
            cs[S_DR] = ((cs[S_DR] + 0.5 * dt * (cs[S_GPREV] + r * abs(z)))
                        / (1.0 + 0.5 * dt * r * cp[P_ALPHA]))

    # right sides at step k, kept for the next trapezoid step
    for i in range(n):
        mw = 0.0
        for j in range(n):
            mw += cs[o_M + i * n + j] * cs[o_W + j]
        phi = cp[P_PHI + i]
        cs[o_fw + i] = -phi * (eta * (mw - cs[o_N + i]) - LB * psi[i] * S)
    cs[S_GPREV] = cp[P_R] * (abs(z) - cp[P_ALPHA] * cs[S_DR])

    # --- control (25), (29), (30) / (36) ---
    tau1 = 0.0
    for i in range(4):
        tau1 += cp[P_C + i] * e[i]
    tau2 = 0.0
    tau3 = 0.0
    if cp[P_SF] == 0.0:
        if cp[P_COMP] != 0.0:
            for i in range(n):
                tau2 -= psi[i] * cs[o_W + i]
        gain = cs[S_DR] if cp[P_ADAPT] != 0.0 else cp[P_C2]
        tau3 = -cp[P_C1] * z - gain * _sw(z, cp[P_BETA])
    u = tau1 + tau2 + tau3

    for i in range(4):
        cs[S_EPREV + i] = e[i]
    for i in range(n):
        cs[o_psi_prev + i] = psi[i]
    cs[S_UPREV] = u
    cs[S_K] = k

    out[O_U] = u
    out[O_TAU1] = tau1
    out[O_TAU2] = tau2
    out[O_TAU3] = tau3
    out[O_S] = S
    out[O_Z] = z
    out[O_DR] = cs[S_DR]
    out[O_LMIN] = lambda_min_sym(cs[o_M:o_M + n * n], n, work) if with_lambda else np.nan


def scratch_size(n: int) -> int:
    """Length of the scratch array :func:`controller_step` needs."""
    return 3 * n + 4 + 3 * n * n


def w_hat_view(cs: F64, n: int) -> F64:
    """The W_hat block (n,) of a controller state vector (a view)."""
    o = S_TAIL + 4 * n
    return cs[o:o + n]


def m_view(cs: F64, n: int) -> F64:
    """The M block (n, n) of a controller state vector (a view)."""
    o = S_TAIL + 6 * n
    return cs[o:o + n * n].reshape(n, n)


def n_view(cs: F64, n: int) -> F64:
    """The N block (n,) of a controller state vector (a view)."""
    o = S_TAIL + 2 * n
    return cs[o:o + n]
