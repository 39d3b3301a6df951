"""Hidden-layer activations Psi(e) of the attack model (4) and its estimate (10) (model.md 3).

Psi maps the error e (4,) to a row of n features:

- ``tanh`` (paper preset): Psi_i = tanh(e_i), n = 4;
- ``logistic``: Psi_i = 1 / (1 + exp(-e_i)), n = 4;
- ``rbf``: Psi_i = exp(-||e - c_i||^2 / (2 b^2)), n centres c_i in R^4, width b.

The controller and the attacker each have their own (a mismatched Psi is a real experiment).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from cartpend_ros.core.elementary import tanh
from cartpend_ros.core.params import ACTIVATIONS, n_features

F64 = NDArray[np.float64]

PSI_CODES = {name: code for code, name in enumerate(ACTIVATIONS)}
TANH = PSI_CODES['tanh']
LOGISTIC = PSI_CODES['logistic']
RBF = PSI_CODES['rbf']


class Activation(NamedTuple):
    """A compiled-friendly activation: ``kind`` code, ``centers`` (n, 4), ``width`` b."""

    kind: int
    centers: F64
    width: float

    @property
    def n(self) -> int:
        """Number of features."""
        return 4 if self.kind != RBF else int(self.centers.shape[0])


def make_activation(psi: str, rbf_centers: tuple[float, ...] = (), rbf_width: float = 1.0
                    ) -> Activation:
    """Build an :class:`Activation` from experiment parameters (``psi``, flat centres, width)."""
    kind = PSI_CODES[psi]
    if kind == RBF:
        centers = np.asarray(rbf_centers, dtype=np.float64).reshape(-1, 4)
    else:
        centers = np.zeros((n_features(psi, rbf_centers), 4))
    return Activation(kind, np.ascontiguousarray(centers), float(rbf_width))


@njit(cache=True, error_model='numpy')
def psi_lanes(kind: int, CENT: F64, WIDTH: F64, E: F64, OUT: F64, o: int) -> None:
    """Psi(e) of every lane b into rows o ... o + n - 1 of ``OUT`` (lanes last) from E (4, nb);
    CENT (nb, n, 4), WIDTH (nb,) per lane. The one implementation: :func:`psi_eval` is this
    with one lane. tanh is :func:`~cartpend_ros.core.elementary.tanh`, which vectorizes."""
    nb = E.shape[1]
    if kind == TANH:
        for i in range(4):
            for b in range(nb):
                OUT[o + i, b] = tanh(E[i, b])
    elif kind == LOGISTIC:
        for i in range(4):
            for b in range(nb):
                OUT[o + i, b] = 1.0 / (1.0 + np.exp(-E[i, b]))
    else:
        for b in range(nb):
            inv = 1.0 / (2.0 * WIDTH[b] * WIDTH[b])
            for i in range(CENT.shape[1]):
                d = 0.0
                for j in range(4):
                    r = E[j, b] - CENT[b, i, j]
                    d += r * r
                OUT[o + i, b] = np.exp(-d * inv)


@njit(cache=True)
def psi_eval(kind: int, centers: F64, width: float, e: F64, out: F64) -> None:
    """Evaluate Psi(e) into ``out`` (n,): :func:`psi_lanes` with one lane."""
    psi_lanes(kind, centers.reshape((1, centers.shape[0], centers.shape[1])), np.full(1, width),
              e.reshape((4, 1)), out.reshape((out.shape[0], 1)), 0)


def psi_rows(act: Activation, E: F64) -> F64:
    """Psi of every row of ``E`` (m, 4) -> (m, n), with the compiled :func:`psi_eval`."""
    E = np.ascontiguousarray(E, dtype=np.float64)
    out = np.empty((E.shape[0], act.n))
    _psi_rows(act.kind, act.centers, act.width, E, out)
    return out


@njit(cache=True)
def _psi_rows(kind: int, centers: F64, width: float, E: F64, out: F64) -> None:
    for k in range(E.shape[0]):
        psi_eval(kind, centers, width, E[k], out[k])
