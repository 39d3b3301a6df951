"""lambda_min(M) (core/eigen.py): Jacobi and Newton against numpy, lanes against one lane."""

from __future__ import annotations

import numpy as np
import pytest

from cartpend_ros.core.eigen import (
    jacobi_scratch_size,
    lambda_min_lanes,
    lambda_min_newton,
    lambda_min_sym,
    newton_scratch_rows,
)


def random_psd(rng: np.random.Generator, n: int, lo: float = -6.0) -> np.ndarray:
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    M = (Q * 10.0 ** rng.uniform(lo, 1, size=n)) @ Q.T
    return np.ascontiguousarray(0.5 * (M + M.T))


@pytest.mark.parametrize('n', range(1, 10))
def test_lambda_min_sym_matches_eigvalsh(n: int) -> None:
    rng = np.random.default_rng(n)
    work = np.empty(n * n)
    for _ in range(20):
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        lam = 10.0 ** rng.uniform(-3, 1, size=n)
        M = (Q * lam) @ Q.T
        M = 0.5 * (M + M.T)
        want = np.linalg.eigvalsh(M)[0]
        got = lambda_min_sym(np.ascontiguousarray(M.ravel()), n, work)
        assert got == pytest.approx(want, rel=1e-12)
    assert lambda_min_sym(np.zeros(n * n), n, work) == 0.0


def test_lambda_min_sym_rank_one_like_M() -> None:
    """Nearly rank-one matrices (as M is): the small eigenvalue to 1e-12 of ||M||."""
    rng = np.random.default_rng(0)
    work = np.empty(16)
    for _ in range(20):
        v = rng.normal(size=4)
        M = np.outer(v, v) + 1e-6 * np.eye(4)
        got = lambda_min_sym(M.ravel().copy(), 4, work)
        assert got == pytest.approx(np.linalg.eigvalsh(M)[0], abs=1e-12 * np.linalg.norm(M))


@pytest.mark.parametrize('n', range(1, 10))
def test_lambda_min_newton_matches_eigvalsh_from_any_lower_bound(n: int) -> None:
    rng = np.random.default_rng(100 + n)
    for _ in range(20):
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        lam = 10.0 ** rng.uniform(-6, 1, size=n)
        M = (Q * lam) @ Q.T
        M = np.ascontiguousarray(0.5 * (M + M.T)).ravel()
        want = np.linalg.eigvalsh(M.reshape(n, n))[0]
        # from 0, from just below, and from a 'bound' that is not one (rounding): Newton
        # falls back to a start at 0
        for lower in (0.0, 0.999 * want, 1.5 * want):
            got = lambda_min_newton(M, n, lower)
            assert got == pytest.approx(want, rel=1e-12, abs=1e-15 * np.abs(M).max())
    # singular: the Jacobi fallback
    assert lambda_min_newton(np.zeros(n * n), n, 0.0) == 0.0


@pytest.mark.parametrize('n', [1, 4, 9])
def test_lanes_are_each_lane_alone(n: int) -> None:
    """Lanes of different matrices, lower bounds (good, zero, wrong) and a singular M iterate
    together; each lane's value is bit for bit the one-lane answer."""
    rng = np.random.default_rng(7 + n)
    mats = [random_psd(rng, n) for _ in range(5)] + [np.zeros((n, n))]
    lows = [0.0, 0.999, 1.5, 0.5, 0.0, 0.0]
    nb = len(mats)
    MS = np.ascontiguousarray(np.stack([m.ravel() for m in mats], axis=1))
    lower = np.array([f * np.linalg.eigvalsh(m)[0] for f, m in zip(lows, mats, strict=True)])
    out = np.empty(nb)
    lambda_min_lanes(MS, 0, n, lower, out, np.empty((newton_scratch_rows(n), nb)),
                     np.empty(jacobi_scratch_size(n)))
    for b in range(nb):
        alone = lambda_min_newton(mats[b].ravel().copy(), n, float(lower[b]))
        assert out[b] == alone, b
        assert alone == pytest.approx(np.linalg.eigvalsh(mats[b])[0], rel=1e-12,
                                      abs=1e-15 * max(np.abs(mats[b]).max(), 1.0))
