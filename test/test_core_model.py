"""Plant model (model.md section 1-2): matrices of (2), error system (9), nonlinear model (1), RK4.

The matrices are recomputed here by hand from the formulas of model.md section 1 (not from the
code under test), and the linear model is checked to be the linearization of the nonlinear one.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cartpend_ros.core.errors import InputError
from cartpend_ros.core.model import (
    LINEAR,
    NONLINEAR,
    error_system,
    linear_matrices,
    plant_coefficients,
    rhs,
    rk4_step,
)
from cartpend_ros.core.params import ControllerParams, RobotParams

# Paper parameters (Table 1, Section 4), written out so the test does not read the defaults.
M_C, M_P, C_M, C_MM, L_P, I_P, G = 18.04, 4.06, 44.84, 0.0015, 0.2, 0.14, 9.81


def hand_matrices() -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """D, E, V, G of (2) from model.md section 1, with the G12 erratum -M_p^2 l^2 g."""
    J = M_P * L_P**2 + I_P
    D = (M_C + M_P) * I_P + M_P * M_C * L_P**2
    E = np.array([J, -M_P * L_P])
    V = np.array([[C_M * J, -C_MM * M_P * L_P], [-C_M * M_P * L_P, C_MM * (M_C + M_P)]])
    Gm = np.array([[0.0, -(M_P**2) * L_P**2 * G], [0.0, (M_P + M_C) * M_P * G * L_P]])
    return D, E, V, Gm


def plant_AB(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return c[0:16].reshape(4, 4), c[16:20]


def test_paper_parameters_are_the_defaults() -> None:
    p = RobotParams()
    assert (p.m_c, p.M_p, p.c_m, p.c_M, p.l, p.I, p.g) == (M_C, M_P, C_M, C_MM, L_P, I_P, G)


def test_linear_matrices_by_hand() -> None:
    D, E, V, Gm = hand_matrices()
    lm = linear_matrices(RobotParams())
    # D = (m_c + M_p) I + M_p m_c l^2 = 22.1 * 0.14 + 4.06 * 18.04 * 0.04
    d_hand, d_code = D, lm.D
    assert d_hand == pytest.approx(3.094 + 2.929696, rel=1e-15)
    assert d_code == pytest.approx(6.023696, rel=1e-14)
    np.testing.assert_allclose(lm.E, E, rtol=1e-15)
    np.testing.assert_allclose(lm.V, V, rtol=1e-15)
    np.testing.assert_allclose(lm.G, Gm, rtol=1e-15)
    # the erratum: G12 = -M_p^2 l^2 g = -6.468..., not the printed -M_p l^2 g = -1.593...
    assert lm.G[0, 1] == pytest.approx(-6.4681646, abs=1e-7)
    assert lm.G[0, 1] != pytest.approx(-M_P * L_P**2 * G)
    np.testing.assert_allclose(lm.M0, [[M_C + M_P, M_P * L_P], [M_P * L_P, I_P + M_P * L_P**2]])
    # D is the determinant of the mass matrix at rest, and (2) is (1) multiplied by adj(M0)
    assert np.linalg.det(lm.M0) == pytest.approx(D, rel=1e-13)


def test_uncertainties_enter_only_the_damping() -> None:
    base = linear_matrices(RobotParams())
    pert = linear_matrices(RobotParams(), delta_cm=2.0, delta_cM=0.5)
    J = M_P * L_P**2 + I_P
    V2 = np.array([[(C_M + 2.0) * J, -(C_MM + 0.5) * M_P * L_P],
                   [-(C_M + 2.0) * M_P * L_P, (C_MM + 0.5) * (M_C + M_P)]])
    np.testing.assert_allclose(pert.V, V2, rtol=1e-15)
    assert pert.D == base.D
    np.testing.assert_array_equal(pert.E, base.E)
    np.testing.assert_array_equal(pert.G, base.G)


def test_error_system_structure() -> None:
    D, E, V, Gm = hand_matrices()
    A, B = error_system(RobotParams())
    assert A.shape == (4, 4)
    assert B.shape == (4,)
    np.testing.assert_array_equal(A[:2, :2], np.zeros((2, 2)))
    np.testing.assert_array_equal(A[:2, 2:], np.eye(2))
    np.testing.assert_allclose(A[2:, :2], -Gm / D, rtol=1e-14)
    np.testing.assert_allclose(A[2:, 2:], -V / D, rtol=1e-14)
    np.testing.assert_array_equal(B[:2], [0.0, 0.0])
    np.testing.assert_allclose(B[2:], E / D, rtol=1e-14)
    # the plant's packed model with no uncertainty is the controller's nominal model
    Ap, Bp = plant_AB(plant_coefficients(RobotParams()))
    np.testing.assert_array_equal(Ap, A)
    np.testing.assert_array_equal(Bp, B)
    # uncertainties change the plant's packed model, never the nominal error system
    Ap2, _ = plant_AB(plant_coefficients(RobotParams(), 1.0, 0.1))
    assert not np.array_equal(Ap2, A)
    np.testing.assert_array_equal(Ap2[:2], A[:2])


def _jacobian(model: str, c: np.ndarray, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    x0 = np.zeros(4)
    J = np.empty((4, 4))
    for j in range(4):
        d = np.zeros(4)
        d[j] = h
        J[:, j] = (rhs(model, c, x0 + d, 0.0) - rhs(model, c, x0 - d, 0.0)) / (2 * h)
    Bn = (rhs(model, c, x0, h) - rhs(model, c, x0, -h)) / (2 * h)
    return J, Bn


@pytest.mark.parametrize('deltas', [(0.0, 0.0), (3.0, 0.2)])
def test_nonlinear_model_linearizes_to_the_linear_model(deltas: tuple[float, float]) -> None:
    c = plant_coefficients(RobotParams(), *deltas)
    A, B = plant_AB(c)
    Jn, Bn = _jacobian('nonlinear', c)
    np.testing.assert_allclose(Jn, A, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(Bn, B, rtol=1e-7, atol=1e-12)
    # and the linear right-hand side is exactly A x + B tau
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.normal(size=4)
        tau = float(rng.normal())
        np.testing.assert_allclose(rhs('linear', c, x, tau), A @ x + B * tau, rtol=1e-13,
                                   atol=1e-15)


def test_nonlinear_model_at_rest_is_an_equilibrium_and_restoring() -> None:
    c = plant_coefficients(RobotParams())
    np.testing.assert_array_equal(rhs('nonlinear', c, np.zeros(4), 0.0), np.zeros(4))
    # theta = 0 hangs down: a positive angle is pulled back (theta_ddot < 0)
    assert rhs('nonlinear', c, np.array([0.0, 0.3, 0.0, 0.0]), 0.0)[3] < 0.0
    # large angles: the nonlinear model departs from the linear one
    x = np.array([0.0, 1.2, 0.0, 0.5])
    assert not np.allclose(rhs('nonlinear', c, x, 0.0), rhs('linear', c, x, 0.0), rtol=1e-2)


def test_disturbance_mapping_identical_at_rest() -> None:
    """Both models respond to the same omega identically at rest (model.md section 1)."""
    c = plant_coefficients(RobotParams())
    D, _, _, _ = hand_matrices()
    for omega in [(1.0, 1.0), (0.02, -0.3), (-2.0, 0.0), (0.0, 5.0)]:
        lin = rhs('linear', c, np.zeros(4), 0.0, omega)
        non = rhs('nonlinear', c, np.zeros(4), 0.0, omega)
        np.testing.assert_allclose(non, lin, rtol=1e-13, atol=1e-16)
        np.testing.assert_allclose(lin[2:], -np.asarray(omega) / D, rtol=1e-14)
    # feeding omega itself into (1) would push theta_ddot about 21 times harder
    M0 = linear_matrices(RobotParams()).M0
    raw = np.linalg.solve(M0, np.array([1.0, 1.0]))
    assert raw[1] / (1.0 / D) == pytest.approx(21.3, abs=0.1)


def test_rk4_matches_solve_ivp_on_the_linear_plant() -> None:
    c = plant_coefficients(RobotParams(), 1.5, 0.01)
    A, B = plant_AB(c)
    D = linear_matrices(RobotParams()).D
    tau, w = 3.0, (0.4, -0.2)
    x0 = np.array([0.5, 0.7, 0.3, -0.1])
    x = x0.copy()
    s = [np.empty(20)]  # RK4 scratch
    dt = 1e-3
    for _ in range(1000):
        rk4_step(LINEAR, c, x, tau, w[0], w[1], dt, 1, *s)
    wv = np.array([0.0, 0.0, w[0], w[1]]) / D
    sol = solve_ivp(lambda t, y: A @ y + B * tau - wv, (0.0, 1.0), x0, method='DOP853',
                    rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(x, sol.y[:, -1], rtol=0, atol=1e-10)


def test_rk4_nonlinear_matches_solve_ivp() -> None:
    c = plant_coefficients(RobotParams())
    x0 = np.array([0.0, 1.0, 0.5, -0.5])
    x = x0.copy()
    s = [np.empty(20)]  # RK4 scratch
    for _ in range(1000):
        rk4_step(NONLINEAR, c, x, 2.0, 0.1, 0.1, 1e-3, 1, *s)
    sol = solve_ivp(lambda t, y: rhs('nonlinear', c, y, 2.0, (0.1, 0.1)), (0.0, 1.0), x0,
                    method='DOP853', rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(x, sol.y[:, -1], rtol=0, atol=1e-9)


def test_rk4_substeps_are_steps_of_dt_over_substeps() -> None:
    c = plant_coefficients(RobotParams())
    s = [np.empty(20)]  # RK4 scratch
    a = np.array([0.5, 0.7, 0.3, -0.1])
    b = a.copy()
    rk4_step(NONLINEAR, c, a, 1.0, 0.0, 0.0, 0.01, 4, *s)
    for _ in range(4):
        rk4_step(NONLINEAR, c, b, 1.0, 0.0, 0.0, 0.0025, 1, *s)
    np.testing.assert_array_equal(a, b)


def test_paper_caveats_LB_and_slow_pole() -> None:
    """model.md section 4 caveats: LB ~ 2.6e-4; A + B C has a pole near -0.028."""
    A, B = error_system(RobotParams())
    cp = ControllerParams()
    L = np.array(cp.L)
    C = np.array(cp.C)
    lb = float(L @ B)
    assert lb == pytest.approx(2.6e-4, rel=0.02)
    eig = np.linalg.eigvals(A + np.outer(B, C))
    assert np.all(eig.real < 0.0)
    slow = eig[np.argmin(np.abs(eig + 0.028))]
    assert abs(slow.imag) < 1e-12
    assert slow.real == pytest.approx(-0.028, abs=0.001)
    # the bound of the excitation level: ||B||^2 / chi ~ 0.021
    btb = float(B @ B)
    assert btb == pytest.approx(0.021, abs=0.0005)


def test_parameters_that_overflow_the_model_are_an_input_error() -> None:
    with pytest.raises(InputError, match=r'robot.M_p = 1.34\d*e\+154 .* too large'):
        linear_matrices(RobotParams(M_p=1.3407807929942597e154))
