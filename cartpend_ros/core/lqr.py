"""The LQR baseline: a linear-quadratic regulator with integral action on the nominal model.

The error system (9)/(11), e_dot = A e + B u, is augmented with q = integral of e_1 (the cart's
position error), so that a constant force error is rejected without a steady offset:

    z = [e_1, e_2, e_3, e_4, q],   z_dot = A_a z + B_a u,
    A_a = [[A, 0], [1 0 0 0, 0]],  B_a = [B; 0],

and u = -K z minimizes the integral of z^T Q z + R u^2, with K = R^-1 B_a^T P and P the
stabilizing solution of the continuous algebraic Riccati equation
A_a^T P + P A_a - P B_a R^-1 B_a^T P + Q = 0 (scipy's ``solve_continuous_are``). The gain is
designed on the nominal model only, like the ISMC's C; the plant's uncertainties and the
attack are what it then has to cope with.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from cartpend_ros.core.errors import DesignError

F64 = NDArray[np.float64]


class LqrDesign(NamedTuple):
    """An LQR design: the gain K (5,) of u = -K z, the Riccati solution P (5, 5) and the
    closed-loop poles of A_a - B_a K (5, complex)."""

    K: F64
    P: F64
    poles: NDArray[np.complex128]


def augmented_system(A: F64, B: F64) -> tuple[F64, F64]:
    """A_a (5, 5) and B_a (5,) of the error system with the integral of e_1 as a fifth state."""
    Aa = np.zeros((5, 5))
    Aa[:4, :4] = A
    Aa[4, 0] = 1.0
    Ba = np.zeros(5)
    Ba[:4] = B
    return Aa, Ba


def lqr_integral(A: F64, B: F64, Q: tuple[float, ...] | F64, R: float) -> LqrDesign:
    """LQR with integral action for the error system (A (4, 4), B (4,)).

    Parameters
    ----------
    A, B : the nominal error system (:func:`~cartpend_ros.core.model.error_system`).
    Q : (5,) the diagonal of the state weight: e_1 (1/m^2), e_2 (1/rad^2), e_3, e_4 and the
        integral q of e_1 (1/(m^2 s^2)); each >= 0.
    R : the control weight (1/N^2), > 0.

    Raises
    ------
    DesignError
        No stabilizing solution (the weights leave an unstable mode undetected or the
        Riccati solver fails).
    """
    from scipy.linalg import solve_continuous_are

    Aa, Ba = augmented_system(np.asarray(A, dtype=np.float64), np.asarray(B, dtype=np.float64))
    Qm = np.diag(np.asarray(Q, dtype=np.float64))
    try:
        P = solve_continuous_are(Aa, Ba.reshape(5, 1), Qm, np.array([[R]]))
    except (ValueError, np.linalg.LinAlgError) as exc:
        msg = f'LQR: no stabilizing Riccati solution for Q = {list(Q)}, R = {R}: {exc}'
        raise DesignError(msg) from None
    K = (Ba @ P) / R
    poles = np.linalg.eigvals(Aa - np.outer(Ba, K)).astype(np.complex128)
    if not np.all(np.isfinite(K)) or not np.all(poles.real < 0.0):
        msg = (f'LQR: Q = {list(Q)}, R = {R} give no stabilizing gain (closed-loop poles '
               f'{np.round(poles, 6).tolist()})')
        raise DesignError(msg)
    return LqrDesign(K, P, poles)
