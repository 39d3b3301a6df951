"""ISMC controller step (Section 3, model.md section 4 and 6) against hand computations in numpy.

``RefController`` below is an independent, plain-numpy reading of model.md section 6 (the
forward-Euler option: every update x_k = x_(k-1) + dt f_(k-1)); every variant of
``ismc_controller`` is run through the compiled :func:`controller_step` and through it.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from cartpend_ros.core import attacks, model, signals
from cartpend_ros.core.ismc import (
    BLK_FM,
    BLK_M,
    BLK_W,
    N_OUT,
    O_DR,
    O_LMIN,
    O_S,
    O_TAU1,
    O_TAU2,
    O_TAU3,
    O_U,
    O_Z,
    controller_step,
    m_view,
    n_view,
    pack_controller,
    scratch_size,
    state_block,
    state_size,
    w_hat_view,
)
from cartpend_ros.core.loop import simulate
from cartpend_ros.core.params import Experiment

PAPER = Experiment(name='paper')


def with_ctrl(exp: Experiment, **kw: Any) -> Experiment:
    return replace(exp, ismc_controller=replace(exp.ismc_controller, **kw))


def AB() -> tuple[np.ndarray, np.ndarray]:
    """A, B of (9) by hand (model.md section 1-2), paper parameters."""
    m_c, M_p, c_m, c_M, l, I, g = 18.04, 4.06, 44.84, 0.0015, 0.2, 0.14, 9.81
    J = M_p * l**2 + I
    D = (m_c + M_p) * I + M_p * m_c * l**2
    E = np.array([J, -M_p * l])
    V = np.array([[c_m * J, -c_M * M_p * l], [-c_m * M_p * l, c_M * (m_c + M_p)]])
    G = np.array([[0.0, -(M_p**2) * l**2 * g], [0.0, (M_p + m_c) * M_p * g * l]])
    A = np.zeros((4, 4))
    A[:2, 2:] = np.eye(2)
    A[2:, :2] = -G / D
    A[2:, 2:] = -V / D
    return A, np.concatenate([[0.0, 0.0], E / D])


class Compiled:
    """The compiled controller_step driven from Python."""

    def __init__(self, exp: Experiment) -> None:
        self.setup = pack_controller(exp)
        self.n = self.setup.n
        self.cs = self.setup.cs0.copy()
        self.scratch = np.empty(scratch_size(self.n))
        self.out = np.empty(N_OUT)

    def step(self, k: int, e: np.ndarray) -> np.ndarray:
        a = self.setup.act
        controller_step(k, np.asarray(e, dtype=np.float64), self.setup.cp, a.kind, a.centers,
                        a.width, self.cs, self.scratch, self.out, True)
        return self.out.copy()

    @property
    def W_hat(self) -> np.ndarray:
        return w_hat_view(self.cs, self.n).copy()

    @property
    def M(self) -> np.ndarray:
        return m_view(self.cs, self.n).copy()

    @property
    def N(self) -> np.ndarray:
        return n_view(self.cs, self.n).copy()


def psi_numpy(c: Any, e: np.ndarray) -> np.ndarray:
    if c.psi == 'tanh':
        return np.tanh(e)
    if c.psi == 'logistic':
        return 1.0 / (1.0 + np.exp(-e))
    centers = np.asarray(c.rbf_centers).reshape(-1, 4)
    return np.exp(-np.sum((e - centers) ** 2, axis=1) / (2.0 * c.rbf_width**2))


class RefController:
    """model.md section 6 in plain numpy, one step at a time."""

    def __init__(self, exp: Experiment) -> None:
        c = exp.ismc_controller
        self.c = c
        self.A, self.B = AB()
        self.L = np.array(c.L)
        self.C = np.array(c.C)
        self.LB = float(self.L @ self.B)
        self.ABC = self.A + np.outer(self.B, self.C)
        self.dt = exp.dt_ns / 1e9
        self.gradient = c.weight_law == 'gradient'
        self.eta = 0.0 if self.gradient else c.eta
        self.alpha = 0.0 if self.gradient else c.alpha
        self.Phi = np.array(c.Phi)
        self.W = np.array(c.W_hat0, dtype=float)
        self.n = len(self.W)
        self.dr = 0.0

    def f_W(self, psi: np.ndarray, S: float) -> np.ndarray:
        """Right side of (24) (eta = 0: (43))."""
        return -self.Phi * (self.eta * (self.M @ self.W - self.N) - self.LB * psi * S)

    def step(self, k: int, e: np.ndarray) -> dict[str, float]:
        c, dt, xi, chi = self.c, self.dt, self.c.xi, self.c.chi
        A, B = self.A, self.B
        psi = psi_numpy(c, e)
        euler = c.discretization == 'euler'
        if k == 0:
            self.e0 = e.copy()
            self.ef = np.zeros(4)
            self.psif = np.zeros(self.n)
            self.tauf = 0.0
            self.I = np.zeros(4)
            self.M = np.zeros((self.n, self.n))
            self.N = np.zeros(self.n)
            self.FM = np.zeros((self.n, self.n))
            self.FN = np.zeros(self.n)
            self.q = 0.0
        else:
            if euler:
                self.ef = self.ef + dt / xi * (self.e_prev - self.ef)
                self.psif = self.psif + dt / xi * (self.psi_prev - self.psif)
                self.tauf = self.tauf + dt / xi * (self.u_prev - self.tauf)
                self.I = self.I + dt * self.ABC @ self.e_prev
                self.q = self.q + dt * self.e_prev[0]
            else:
                h = dt / (2 * xi)
                a, b = (1 - h) / (1 + h), h / (1 + h)
                self.ef = a * self.ef + b * (self.e_prev + e)
                self.psif = a * self.psif + b * (self.psi_prev + psi)
                rho = np.exp(-dt / xi)
                self.tauf = rho * self.tauf + (1 - rho) * self.u_prev
                self.I = self.I + dt / 2 * self.ABC @ (self.e_prev + e)
                self.q = self.q + dt / 2 * (self.e_prev[0] + e[0])
            Yf = np.outer(B, self.psif)  # Y_f = B psi_f, 4 x n
            FM = Yf.T @ Yf
            FN = Yf.T @ ((e - self.ef) / xi - A @ self.ef - B * self.tauf)
            if euler:
                self.M = self.M + dt * (-chi * self.M + self.FM)
                self.N = self.N + dt * (-chi * self.N + self.FN)
            else:
                a0, a1 = 1 - chi * dt / 2, 1 + chi * dt / 2
                self.M = (a0 * self.M + dt / 2 * (self.FM + FM)) / a1
                self.N = (a0 * self.N + dt / 2 * (self.FN + FN)) / a1
            self.FM, self.FN = FM, FN
        if c.control == 'smc':  # conventional: S = L e, no integral term
            S = float(self.L @ e)
        else:
            S = float(self.L @ (e - self.e0) - self.L @ self.I)
        z = self.LB * S
        if k > 0:
            if euler:
                self.W = self.W + dt * self.f_prev
                self.dr = self.dr + dt * self.g_prev
            else:
                lhs = np.eye(self.n) + dt / 2 * self.eta * np.diag(self.Phi) @ self.M
                r = self.W + dt / 2 * (self.f_prev + self.eta * self.Phi * self.N
                                       + self.Phi * self.LB * psi * S)
                self.W = np.linalg.solve(lhs, r)
                self.dr = ((self.dr + dt / 2 * (self.g_prev + c.r * abs(z)))
                           / (1 + dt / 2 * c.r * self.alpha))
        self.f_prev = self.f_W(psi, S)
        self.g_prev = c.r * (abs(z) - self.alpha * self.dr)
        tau1 = float(self.C @ e)
        if c.control == 'smc':  # the equivalent control of S_dot = 0
            tau1 = -float(self.L @ A @ e) / self.LB
        if c.control == 'lqr':
            from scipy.linalg import solve_continuous_are

            Aa = np.zeros((5, 5))
            Aa[:4, :4], Aa[4, 0] = A, 1.0
            Ba = np.concatenate([B, [0.0]])
            P = solve_continuous_are(Aa, Ba[:, None], np.diag(c.lqr_Q), np.array([[c.lqr_R]]))
            K = Ba @ P / c.lqr_R
            tau1 = -float(K[:4] @ e) - K[4] * self.q
        tau2 = tau3 = 0.0
        if c.control in ('ismc', 'smc'):
            tau2 = -float(psi @ self.W) if c.compensation else 0.0
            gain = self.dr if (c.switching == 'adaptive' or self.gradient) else c.c2
            beta = c.boundary_layer
            sw = float(np.clip(z / beta, -1, 1)) if beta > 0 else float(np.sign(z))
            tau3 = -c.c1 * z - gain * sw
        u = tau1 + tau2 + tau3
        self.e_prev, self.psi_prev, self.u_prev = e.copy(), psi, u
        lmin = float(np.linalg.eigvalsh(self.M)[0])
        return {'u': u, 'tau1': tau1, 'tau2': tau2, 'tau3': tau3, 'S': S, 'z': z,
                'dr': self.dr, 'lmin': lmin}


def error_sequence(n_steps: int, seed: int = 3) -> np.ndarray:
    """A smooth pseudo-random error trajectory starting at the paper's e(0)."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(scale=0.01, size=(n_steps, 4))
    steps[0] = 0.0
    return np.array([0.5, 0.7, 0.3, -0.1]) + np.cumsum(steps, axis=0)


RBF9 = tuple(float(v) for v in np.linspace(-1.0, 1.0, 36))
VARIANTS: dict[str, dict[str, Any]] = {
    'paper': {},
    'state_feedback': {'control': 'state_feedback'},
    'lqr': {'control': 'lqr'},
    'lqr_euler': {'control': 'lqr', 'discretization': 'euler', 'lqr_R': 0.5},
    'smc': {'control': 'smc'},
    'smc_adaptive_layer': {'control': 'smc', 'switching': 'adaptive', 'r': 50.0,
                           'boundary_layer': 2e-5},
    'no_compensation': {'compensation': False},
    'no_feedforward': {'feedforward': False},
    'adaptive_switching': {'switching': 'adaptive', 'r': 50.0, 'alpha': 0.3},
    'gradient': {'weight_law': 'gradient', 'r': 50.0},
    'gradient_adaptive': {'weight_law': 'gradient', 'switching': 'adaptive', 'r': 50.0},
    'boundary_layer': {'boundary_layer': 2e-5},
    'euler': {'discretization': 'euler'},
    'euler_adaptive': {'discretization': 'euler', 'switching': 'adaptive', 'r': 50.0},
    'logistic': {'psi': 'logistic'},
    'rbf9': {'psi': 'rbf', 'rbf_centers': RBF9, 'rbf_width': 0.7, 'Phi': (25.0,) * 9,
             'W_hat0': tuple(0.01 * i for i in range(9))},
    'chi0_eta_phi': {'chi': 0.0, 'eta': 40.0, 'Phi': (25.0, 200.0, 5.0, 1000.0)},
}


@pytest.mark.parametrize('name', list(VARIANTS))
def test_controller_step_matches_numpy_reference(name: str) -> None:
    exp = with_ctrl(PAPER, **VARIANTS[name])
    comp, ref = Compiled(exp), RefController(exp)
    E = error_sequence(300)
    if exp.ismc_controller.control == 'smc':  # S = L e: start on the surface, so z crosses 0
        E = E - E[0]
    seen_sign = set()
    for k, e in enumerate(E):
        got = comp.step(k, e)
        want = ref.step(k, e)
        for key, o in [('u', O_U), ('tau1', O_TAU1), ('tau2', O_TAU2), ('tau3', O_TAU3),
                       ('S', O_S), ('z', O_Z), ('dr', O_DR)]:
            assert got[o] == pytest.approx(want[key], rel=1e-10, abs=1e-14), (k, key)
        assert got[O_LMIN] == pytest.approx(want['lmin'], rel=1e-9, abs=1e-15), k
        seen_sign.add(np.sign(want['z']))
    np.testing.assert_allclose(comp.W_hat, ref.W, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(comp.M, ref.M, rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(comp.N, ref.N, rtol=1e-10, atol=1e-14)
    assert seen_sign >= {-1.0, 1.0}  # both branches of the switching term were taken
    w0 = np.array(exp.ismc_controller.W_hat0)
    assert np.any(np.abs(ref.W - w0) > 1e-9)  # the estimator moved


def test_paper_step_by_hand_k0_k1() -> None:
    """Every term of model.md section 6 written out for k = 0 and k = 1 of the paper preset."""
    exp = PAPER
    c = exp.ismc_controller
    A, B = AB()
    L, C, Phi = np.array(c.L), np.array(c.C), np.array(c.Phi)
    LB = L @ B
    dt, xi, chi, eta = 1e-3, 0.01, 1.0, 1.6
    comp = Compiled(exp)
    e0 = np.array([0.5, 0.7, 0.3, -0.1])
    e1 = np.array([0.52, 0.69, 0.25, -0.3])

    # k = 0: every filter, I, M, N zero; S = L e0 - L e0 - 0 = 0, so z = 0 and sign(0) = 0.
    out0 = comp.step(0, e0)
    psi0 = np.tanh(e0)
    assert out0[O_S] == 0.0
    assert out0[O_Z] == 0.0
    assert out0[O_TAU3] == 0.0  # -c1 * 0 - c2 * sign(0) with sign(0) = 0
    assert out0[O_TAU2] == 0.0  # W_hat(0) = 0
    assert out0[O_TAU1] == pytest.approx(C @ e0, rel=1e-15)
    assert out0[O_U] == pytest.approx(C @ e0, rel=1e-15)
    assert out0[O_LMIN] == 0.0
    np.testing.assert_array_equal(comp.M, 0.0)
    np.testing.assert_array_equal(comp.N, 0.0)
    u0 = C @ e0

    # k = 1
    out1 = comp.step(1, e1)
    psi1 = np.tanh(e1)
    h = dt / (2 * xi)
    a, b = (1 - h) / (1 + h), h / (1 + h)
    ef1 = b * (e0 + e1)  # Tustin from e_f,0 = 0
    psif1 = b * (psi0 + psi1)
    assert a == pytest.approx(0.95 / 1.05)
    tauf1 = (1 - np.exp(-0.1)) * u0  # exact hold of u_0 from tau_f,0 = 0
    I1 = dt / 2 * (A + np.outer(B, C)) @ (e0 + e1)
    Yf1 = np.outer(B, psif1)
    FM1 = Yf1.T @ Yf1
    FN1 = Yf1.T @ ((e1 - ef1) / xi - A @ ef1 - B * tauf1)
    M1 = (dt / 2 * FM1) / (1 + chi * dt / 2)  # F^M_0 = 0 (psi_f,0 = 0)
    N1 = (dt / 2 * FN1) / (1 + chi * dt / 2)
    np.testing.assert_allclose(comp.M, M1, rtol=1e-12)
    np.testing.assert_allclose(comp.N, N1, rtol=1e-12)
    S1 = L @ e1 - L @ e0 - L @ I1
    assert out1[O_S] == pytest.approx(S1, rel=1e-12)
    z1 = LB * S1
    assert out1[O_Z] == pytest.approx(z1, rel=1e-12)
    # f_0 = -Phi (eta (M_0 W_0 - N_0) - (LB psi_0)^T S_0) = 0 (all zero at k = 0)
    lhs = np.eye(4) + dt / 2 * eta * np.diag(Phi) @ M1
    rhs = dt / 2 * (eta * Phi * N1 + Phi * LB * psi1 * S1)
    W1 = np.linalg.solve(lhs, rhs)
    np.testing.assert_allclose(comp.W_hat, W1, rtol=1e-12)
    # the solve matters: W1 is not the explicit right-hand side
    assert not np.allclose(W1, rhs, rtol=1e-9, atol=0)
    assert out1[O_TAU1] == pytest.approx(C @ e1, rel=1e-14)
    assert out1[O_TAU2] == pytest.approx(-psi1 @ W1, rel=1e-12)
    assert out1[O_TAU3] == pytest.approx(-0.25 * z1 - 1.7 * np.sign(z1), rel=1e-12)
    assert out1[O_U] == pytest.approx(C @ e1 - psi1 @ W1 - 0.25 * z1 - 1.7 * np.sign(z1),
                                      rel=1e-12)
    assert out1[O_LMIN] == pytest.approx(np.linalg.eigvalsh(M1)[0], abs=1e-18)


def test_boundary_layer_saturation() -> None:
    """sat(z / beta) inside the layer, sign(z) outside (and sign(0) = 0 at k = 0)."""
    e0 = np.array([0.5, 0.7, 0.3, -0.1])
    e1 = e0 + np.array([0.1, 0.0, 0.0, 0.0])
    for beta in (1e-6, 1.0):
        exp = with_ctrl(PAPER, boundary_layer=beta, compensation=False)
        comp = Compiled(exp)
        assert comp.step(0, e0)[O_TAU3] == 0.0
        out = comp.step(1, e1)
        z = out[O_Z]
        assert 1e-6 < abs(z) < 1.0
        sat = np.clip(z / beta, -1.0, 1.0)
        assert out[O_TAU3] == pytest.approx(-0.25 * z - 1.7 * sat, rel=1e-14)
    # the inner case is linear in z, not the sign
    assert abs(out[O_TAU3]) < 1e-3


def test_state_feedback_is_C_e() -> None:
    exp = with_ctrl(PAPER, control='state_feedback')
    comp = Compiled(exp)
    C = exp.ismc_controller.C
    for k, e in enumerate(error_sequence(50)):
        out = comp.step(k, e)
        s = 0.0
        for i in range(4):
            s += C[i] * e[i]
        assert out[O_U] == s
        assert out[O_TAU2] == 0.0
        assert out[O_TAU3] == 0.0
    assert np.any(comp.W_hat != 0.0)  # the estimator still runs


def test_no_compensation_drops_tau2_but_estimator_moves() -> None:
    exp = with_ctrl(PAPER, compensation=False)
    comp = Compiled(exp)
    for k, e in enumerate(error_sequence(200)):
        out = comp.step(k, e)
        assert out[O_TAU2] == 0.0
        assert out[O_U] == out[O_TAU1] + out[O_TAU3]
    assert np.all(np.abs(comp.W_hat) > 1e-6)
    res = simulate(exp, 2.0)
    assert np.all(res.columns['tau_2'] == 0.0)
    assert np.abs(res.columns['w_hat_1'][-1]) > 1e-4


def test_gradient_law_is_corollary_2() -> None:
    """(43)-(44): dW/dt = +Phi (LB Psi)^T S and d delta/dt = r |z| (no eta, no alpha)."""
    exp = with_ctrl(PAPER, weight_law='gradient', switching='adaptive', r=3.0, alpha=0.5)
    comp = Compiled(exp)
    c = exp.ismc_controller
    LB = float(np.array(c.L) @ AB()[1])
    E = error_sequence(100)
    W = np.zeros(4)
    dr = 0.0
    prev = None
    for k, e in enumerate(E):
        out = comp.step(k, e)
        psi, S = np.tanh(e), out[O_S]
        fw, gd = np.array(c.Phi) * LB * psi * S, c.r * abs(out[O_Z])
        if prev is not None:
            W = W + 0.5e-3 * (prev[0] + fw)
            dr = dr + 0.5e-3 * (prev[1] + gd)
        prev = (fw, gd)
        assert out[O_DR] == pytest.approx(dr, rel=1e-11, abs=1e-300)
    np.testing.assert_allclose(comp.W_hat, W, rtol=1e-11)
    assert dr > 0.0


@pytest.mark.parametrize('n', [1, 4, 9])
def test_state_blocks_tile_the_state_vector(n: int) -> None:
    """The n-dependent blocks follow each other from S_TAIL without gap or overlap, n long
    (n^2 for M and F^M), and the views and the initial W_hat use them."""
    starts = [state_block(n, b) for b in range(BLK_FM + 2)]
    lengths = np.diff(starts)
    assert list(lengths) == [n] * BLK_M + [n * n, n * n]
    assert starts[-1] == state_size(n)
    W0 = tuple(0.1 * (i + 1) for i in range(n))
    centres = tuple(float(v) for v in np.linspace(-1.0, 1.0, 4 * n))
    setup = pack_controller(with_ctrl(PAPER, psi='rbf', rbf_centers=centres, Phi=(25.0,) * n,
                                      W_hat0=W0))
    cs = setup.cs0.copy()
    assert setup.n == n
    assert tuple(w_hat_view(cs, n)) == W0
    assert np.count_nonzero(cs) == n  # nothing else is initialised to non-zero
    cs[:] = np.arange(cs.shape[0])
    assert w_hat_view(cs, n)[0] == state_block(n, BLK_W)
    assert m_view(cs, n)[0, 0] == state_block(n, BLK_M)
    assert m_view(cs, n).shape == (n, n)


def _lambda_along_run(exp: Experiment, t_end: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(lambda_min the controller reports, eigvalsh of its M, max ||M||) along a run."""
    ctrl = pack_controller(exp)
    pc = model.plant_coefficients(exp.robot)
    rp = signals.pack_reference(exp.reference)
    x, r = np.array(exp.e0, dtype=float), np.zeros(4)
    cs, sc, co = ctrl.cs0.copy(), np.empty(scratch_size(ctrl.n)), np.empty(N_OUT)
    K = np.empty(20)
    dt = exp.dt_ns / 1e9
    got, want, norm = [], [], 0.0
    for k in range(exp.n_steps(t_end)):
        t = k * exp.dt_ns / 1e9
        e = x - r
        T = signals.reference_input(rp, t)
        controller_step(k, e, ctrl.cp, ctrl.act.kind, ctrl.act.centers, ctrl.act.width, cs, sc,
                        co, True)
        M = m_view(cs, ctrl.n)
        got.append(co[O_LMIN])
        want.append(np.linalg.eigvalsh(0.5 * (M + M.T))[0])
        norm = max(norm, float(np.linalg.norm(M)))
        model.rk4_step(model.LINEAR, pc, x, T + co[O_U], 0.0, 0.0, dt, 1, K)
        model.rk4_step(model.LINEAR, pc, r, T, 0.0, 0.0, dt, 1, K)
    return np.array(got), np.array(want), norm


@pytest.mark.parametrize('discretization', ['trapezoid', 'euler'])
def test_warm_started_lambda_min_is_the_eigenvalue_at_every_step(discretization: str) -> None:
    """The controller's lambda_min(M_k), Newton from the previous value shrunk by the most (17)
    can shrink M in a step, equals numpy's eigvalsh of M_k to rounding at every step."""
    exp = with_ctrl(PAPER, discretization=discretization)
    got, want, norm = _lambda_along_run(exp, 3.0)
    assert got[0] == 0.0
    assert np.max(np.abs(got - want)) <= 1e-14 * norm


def test_lambda_min_bound_along_paper_run() -> None:
    """lambda_min(M) <= ||B||^2 / chi (model.md section 4): Theorem 1's condition cannot hold."""
    res = simulate(PAPER, 20.0, record=['lambda_min_M'])
    lam = res.columns['lambda_min_M']
    B = AB()[1]
    bound = B @ B / PAPER.ismc_controller.chi
    assert lam[0] == 0.0
    assert np.all(np.isfinite(lam))
    assert np.all(lam >= -1e-15)
    assert np.max(lam) <= bound * (1 + 1e-12)
    assert np.max(lam) > 0.0
    assert PAPER.ismc_controller.eta * np.max(lam) < 0.25  # eta lambda_min(M) > 1/4 fails


def _identity_residual(exp: Experiment, t_end: float) -> dict[float, float]:
    """Run the loop of model.md section 6 with the step functions, return ||MW - N|| / ||MW||
    every second (the compiled loop records only the run-table columns, not M and N)."""
    ctrl = pack_controller(exp)
    att = attacks.pack_attack(exp)
    pc = model.plant_coefficients(exp.robot)
    rp = signals.pack_reference(exp.reference)
    dp = signals.pack_disturbance(exp.plant.disturbance)
    x, r = np.array(exp.e0, dtype=float), np.zeros(4)
    cs, sc, co = ctrl.cs0.copy(), np.empty(scratch_size(ctrl.n)), np.empty(N_OUT)
    ast, apsi, ao = att.as0.copy(), np.empty(att.act.n), np.empty(2)
    s = [np.empty(20)]  # RK4 scratch
    W = np.array(exp.fdi_attacker.attack.W)
    dt = exp.dt_ns / 1e9
    per_s = round(1.0 / dt)
    out = {}
    for k in range(exp.n_steps(t_end) + 1):
        t = k * exp.dt_ns / 1e9
        e = x - r
        T = signals.reference_input(rp, t)
        controller_step(k, e, ctrl.cp, ctrl.act.kind, ctrl.act.centers, ctrl.act.width, cs, sc,
                        co, False)
        tau_cmd = T + co[O_U]
        attacks.attack_step(k, e, tau_cmd, 0.0, att.ap, att.act.kind, att.act.centers,
                            att.act.width, ast, apsi, ao)
        wd = signals.disturbance(dp, t, e[0], 0.0)
        if k % per_s == 0 and k > 0:
            MW = m_view(cs, ctrl.n) @ W
            out[round(t)] = float(np.linalg.norm(MW - n_view(cs, ctrl.n)) / np.linalg.norm(MW))
        model.rk4_step(model.MODEL_CODES[exp.plant.model], pc, x, tau_cmd + ao[0], wd, wd, dt,
                       exp.plant.substeps, *s)
        model.rk4_step(model.LINEAR, pc, r, T, 0.0, 0.0, dt, 1, *s)
    return out


def test_estimator_identity_N_equals_M_W() -> None:
    """On disturbance-free data N = M W once e_f(0) = 0 has decayed (trapezoid), and forward
    Euler at dt / xi = 0.1 breaks it (model.md section 6)."""
    exp = replace(PAPER, plant=replace(PAPER.plant,
                                       disturbance=replace(PAPER.plant.disturbance, type='none')))
    trap = _identity_residual(exp, 20.0)
    assert trap[1] > 0.1  # the initial-condition term of N (eq. (21) omits it)
    assert max(v for t, v in trap.items() if t >= 15) < 1e-3
    assert trap[20] < trap[10] < trap[5]
    euler = _identity_residual(with_ctrl(exp, discretization='euler'), 20.0)
    assert min(v for t, v in euler.items() if t >= 5) > 0.3
