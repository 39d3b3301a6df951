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


@njit(cache=True)
def psi_eval(kind: int, centers: F64, width: float, e: F64, out: F64) -> None:
    """Evaluate Psi(e) into ``out`` (n,)."""
    if kind == TANH:
        for i in range(4):
            out[i] = np.tanh(e[i])
    elif kind == LOGISTIC:
        for i in range(4):
            out[i] = 1.0 / (1.0 + np.exp(-e[i]))
    else:
        inv = 1.0 / (2.0 * width * width)
        for i in range(centers.shape[0]):
            d = 0.0
            for j in range(4):
                r = e[j] - centers[i, j]
                d += r * r
            out[i] = np.exp(-d * inv)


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
