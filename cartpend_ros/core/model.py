"""Cart-pendulum plant: linearized model (2), error system (9), nonlinear model (1), RK4 step.

State vector (index, name, unit):

=====  =========  ======
0      x          m       cart position
1      theta      rad     pendulum angle, 0 = hanging straight down (restoring gravity)
2      x_dot      m/s
3      theta_dot  rad/s
=====  =========  ======

The matrices are computed once per experiment in Python (:func:`linear_matrices`,
:func:`error_system`); the right-hand sides and the RK4 zero-order-hold step are numba-compiled
functions on flat arrays, the one implementation used by the offline loop, the batch loop and
the plant node. Plant coefficients are packed by :func:`plant_coefficients`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cartpend_ros.core.elementary import SIN_LIMIT, cos_reduced, sin_reduced
from cartpend_ros.core.errors import InputError
from cartpend_ros.core.params import PLANT_MODELS, RobotParams

F64 = NDArray[np.float64]

MODEL_CODES = {name: code for code, name in enumerate(PLANT_MODELS)}
LINEAR = MODEL_CODES['linear']
NONLINEAR = MODEL_CODES['nonlinear']


class LinearModel(NamedTuple):
    """The linearized model (2), D q_ddot + V q_dot + G q + omega = E tau.

    ``D`` is the scalar determinant of the mass matrix at rest ``M0`` (2x2); E (2,), V (2, 2),
    G (2, 2); all in the scaled units of (2) (multiplied through by adj(M0)).
    """

    D: float
    E: F64
    V: F64
    G: F64
    M0: F64


def linear_matrices(p: RobotParams, delta_cm: float = 0.0, delta_cM: float = 0.0) -> LinearModel:
    """Matrices of (2) for parameters ``p`` (plus optional damping uncertainties).

    Erratum: the paper prints G_12 = -M_p l^2 g, which is dimensionally inconsistent; the
    linearization of (1) gives G_12 = -M_p^2 l^2 g, implemented here (model.md section 1).

    Raises
    ------
    InputError
        The parameters are so large that a power overflows (Python's ``**`` raises where a
        product would give inf).
    """
    c_m = p.c_m + delta_cm
    c_M = p.c_M + delta_cM
    try:
        J = p.I + p.M_p * p.l**2  # pendulum inertia about the pivot, kg m^2
        D = (p.m_c + p.M_p) * p.I + p.M_p * p.m_c * p.l**2
        G12 = -(p.M_p**2) * p.l**2 * p.g
    except OverflowError:
        msg = (f'robot.M_p = {p.M_p:g} with robot.l = {p.l:g} is too large: the matrices '
               'of (2) overflow')
        raise InputError(msg) from None
    E = np.array([J, -p.M_p * p.l])
    V = np.array([[c_m * J, -c_M * p.M_p * p.l],
                  [-c_m * p.M_p * p.l, c_M * (p.m_c + p.M_p)]])
    G = np.array([[0.0, G12],
                  [0.0, (p.M_p + p.m_c) * p.M_p * p.g * p.l]])
    M0 = np.array([[p.m_c + p.M_p, p.M_p * p.l], [p.M_p * p.l, J]])
    return LinearModel(D, E, V, G, M0)


def _state_space(lm: LinearModel) -> tuple[F64, F64]:
    """A (4, 4) and B (4,) of (2) in state form: A = [[0, I2], [-G/D, -V/D]], B = [0, 0, E/D]."""
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2:, :2] = -lm.G / lm.D
    A[2:, 2:] = -lm.V / lm.D
    B = np.zeros(4)
    B[2:] = lm.E / lm.D
    return A, B


def error_system(p: RobotParams) -> tuple[F64, F64]:
    """A (4, 4) and B (4,) of the error system (9)/(11) with the nominal parameters.

    A = [[0, I2], [-G/D, -V/D]], B = [0, 0, E/D].
    """
    return _state_space(linear_matrices(p))


# Packed plant coefficients: index -> meaning. The linear model uses A, B and the disturbance
# input; the nonlinear model uses the physical parameters.
_NC = 32


def plant_coefficients(p: RobotParams, delta_cm: float = 0.0, delta_cM: float = 0.0) -> F64:
    """Flat coefficient vector (32,) for :func:`rk4_step`.

    Layout: [0:16] A (row-major) and [16:20] B of the plant's own linear model (with the
    uncertainties), [20] 1/D; [21:28] m_c, M_p, c_m + delta_cm, c_M + delta_cM, l, I, g.
    """
    lm = linear_matrices(p, delta_cm, delta_cM)
    A, B = _state_space(lm)
    c = np.zeros(_NC)
    c[0:16] = A.ravel()
    c[16:20] = B
    c[20] = 1.0 / lm.D
    c[21:28] = [p.m_c, p.M_p, p.c_m + delta_cm, p.c_M + delta_cM, p.l, p.I, p.g]
    return c


@njit(cache=True, error_model='numpy')
def deriv_lanes(model: int, C: F64, X: F64, TAU: F64, W1: F64, W2: F64, OUT: F64) -> None:
    """Right-hand side dx/dt of the plant for ``nb`` lanes at once, written into OUT (4, nb).

    ``model`` is :data:`LINEAR` (2) or :data:`NONLINEAR` (1); C (32, nb) the coefficients of
    :func:`plant_coefficients`, one column per lane; X (4, nb) the states; TAU (nb,) the force
    on the cart (N); (W1, W2) (nb,) the disturbance vector omega of (2). The linear model
    applies it as in (2), q_ddot = (E tau - V q_dot - G q - omega)/D; the nonlinear model
    applies the generalized forces omega_g = M0 omega / D that correspond to it (model.md
    section 1). Each lane's arithmetic does not depend on the number of lanes.
    """
    nb = X.shape[1]
    for b in range(nb):
        OUT[0, b] = X[2, b]
        OUT[1, b] = X[3, b]
    if model == LINEAR:
        for i in range(2):
            r = 2 + i
            for b in range(nb):
                w = W1[b] if i == 0 else W2[b]
                OUT[r, b] = (C[4 * r, b] * X[0, b] + C[4 * r + 1, b] * X[1, b]
                             + C[4 * r + 2, b] * X[2, b] + C[4 * r + 3, b] * X[3, b]
                             + C[16 + r, b] * TAU[b] - w * C[20, b])
    else:
        # sin and cos of theta into OUT's rows 2 and 3 first (vector instructions; the C
        # library's beyond SIN_LIMIT), the same bits as core.elementary's sin and cos
        for b in range(nb):
            OUT[2, b] = sin_reduced(X[1, b])
            OUT[3, b] = cos_reduced(X[1, b])
        for b in range(nb):
            if not abs(X[1, b]) <= SIN_LIMIT:
                OUT[2, b] = np.sin(X[1, b])
                OUT[3, b] = np.cos(X[1, b])
        for b in range(nb):
            m_c = C[21, b]
            M_p = C[22, b]
            c_m = C[23, b]
            c_M = C[24, b]
            l = C[25, b]
            J0 = C[26, b]
            g = C[27, b]
            invD = C[20, b]
            w1 = W1[b]
            w2 = W2[b]
            J = J0 + M_p * l * l
            # omega_g = M0 omega / D, M0 the mass matrix at rest.
            wg1 = ((m_c + M_p) * w1 + M_p * l * w2) * invD
            wg2 = (M_p * l * w1 + J * w2) * invD
            s = OUT[2, b]
            co = OUT[3, b]
            m11 = m_c + M_p
            m12 = M_p * l * co
            m22 = J
            r1 = TAU[b] - wg1 - c_m * X[2, b] + M_p * l * X[3, b] * X[3, b] * s
            r2 = -wg2 - c_M * X[3, b] - M_p * g * l * s
            det = m11 * m22 - m12 * m12
            OUT[2, b] = (m22 * r1 - m12 * r2) / det
            OUT[3, b] = (m11 * r2 - m12 * r1) / det


@njit(cache=True, error_model='numpy')
def rk4_lanes(model: int, C: F64, X: F64, TAU: F64, W1: F64, W2: F64, dt: float,
              substeps: int, K: F64) -> None:
    """Advance the states X (4, nb) in place over ``dt`` with classic RK4, input and
    disturbance held (zero-order hold of model.md section 6 step 5), every lane at once.

    C, TAU, W1, W2 as in :func:`deriv_lanes`; K (20, nb) scratch. The one implementation of
    the integrator: :func:`rk4_step` is this with one lane.
    """
    nb = X.shape[1]
    h = dt / substeps
    k1 = K[0:4]
    k2 = K[4:8]
    k3 = K[8:12]
    k4 = K[12:16]
    tmp = K[16:20]
    for _ in range(substeps):
        deriv_lanes(model, C, X, TAU, W1, W2, k1)
        for i in range(4):
            for b in range(nb):
                tmp[i, b] = X[i, b] + 0.5 * h * k1[i, b]
        deriv_lanes(model, C, tmp, TAU, W1, W2, k2)
        for i in range(4):
            for b in range(nb):
                tmp[i, b] = X[i, b] + 0.5 * h * k2[i, b]
        deriv_lanes(model, C, tmp, TAU, W1, W2, k3)
        for i in range(4):
            for b in range(nb):
                tmp[i, b] = X[i, b] + h * k3[i, b]
        deriv_lanes(model, C, tmp, TAU, W1, W2, k4)
        for i in range(4):
            for b in range(nb):
                X[i, b] = X[i, b] + (h / 6.0) * (k1[i, b] + 2.0 * k2[i, b] + 2.0 * k3[i, b]
                                                 + k4[i, b])


@njit(cache=True)
def deriv(model: int, c: F64, x: F64, tau: float, w1: float, w2: float, out: F64) -> None:
    """dx/dt of one plant into ``out`` (4,): :func:`deriv_lanes` with one lane."""
    deriv_lanes(model, c.reshape((c.shape[0], 1)), x.reshape((4, 1)), np.full(1, tau),
                np.full(1, w1), np.full(1, w2), out.reshape((4, 1)))


@njit(cache=True)
def rk4_step(model: int, c: F64, x: F64, tau: float, w1: float, w2: float, dt: float,
             substeps: int, K: F64) -> None:
    """Advance one plant's ``x`` (4,) in place over ``dt``: :func:`rk4_lanes` with one lane;
    ``K`` is (20,) scratch."""
    rk4_lanes(model, c.reshape((c.shape[0], 1)), x.reshape((4, 1)), np.full(1, tau),
              np.full(1, w1), np.full(1, w2), dt, substeps, K.reshape((20, 1)))


def rhs(model: str, c: F64, x: F64, tau: float, omega: tuple[float, float] = (0.0, 0.0)) -> F64:
    """Convenience wrapper of :func:`deriv` returning dx/dt (4,) (tests, Jacobians)."""
    out = np.zeros(4)
    deriv(MODEL_CODES[model], c, np.ascontiguousarray(x, dtype=np.float64), float(tau),
          float(omega[0]), float(omega[1]), out)
    return out
