"""The vectorizable tanh, sin and cos of the core (core/elementary.py) against long double, and
the same bits whether a loop runs them one lane at a time or many lanes per instruction."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from cartpend_ros.core import elementary
from cartpend_ros.core.activations import TANH, make_activation, psi_lanes, psi_rows

LONG = np.finfo(np.longdouble).nmant >= 63  # x86's 80-bit long double


def points() -> np.ndarray:
    rng = np.random.default_rng(20261224)
    return np.concatenate([
        rng.uniform(-25.0, 25.0, 1_000_000),
        rng.uniform(-1.0, 1.0, 1_000_000),
        rng.standard_normal(1_000_000) * 0.01,
        rng.uniform(0.5, 3.0, 1_000_000),  # around the switch of branches at 0.625
        np.linspace(0.6, 0.65, 200_001),
        np.logspace(-320.0, 1.4, 200_000),
        -np.logspace(-320.0, 1.4, 200_000),
    ])


def tanh_core(x: np.ndarray) -> np.ndarray:
    """Psi of the tanh activation over every x, 4 at a time as the rows of (m, 4): the core's
    one-lane path (psi_eval)."""
    m = -(-x.size // 4)
    E = np.zeros(4 * m)
    E[:x.size] = x
    return psi_rows(make_activation('tanh'), E.reshape(m, 4)).ravel()[:x.size]


def ulps(got: np.ndarray, x: np.ndarray) -> np.ndarray:
    exact = np.tanh(x.astype(np.longdouble))
    return np.abs(got.astype(np.longdouble) - exact) / np.spacing(np.abs(exact.astype(np.float64)))


@pytest.mark.skipif(not LONG, reason='needs an 80-bit long double for the reference')
def test_tanh_is_within_two_units_in_the_last_place() -> None:
    x = points()
    err = ulps(tanh_core(x), x)
    assert err.max() <= 2.0, f'{err.max():.3f} ulp at x = {x[np.argmax(err)]!r}'
    assert np.mean(err > 0.5) < 0.1  # mostly correctly rounded (5.7 % are not, measured)


def test_tanh_special_values() -> None:
    x = np.array([0.0, -0.0, np.inf, -np.inf, 5e-324, -5e-324, 1e-300, -1e-300, 19.1, -19.1,
                  30.0, -30.0, 1e300, -1e300, np.nan, 0.0])
    got = tanh_core(x)
    np.testing.assert_array_equal(got[:-2], [0.0, -0.0, 1.0, -1.0, 5e-324, -5e-324, 1e-300,
                                             -1e-300, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    assert not np.signbit(got[0]) and np.signbit(got[1])
    assert np.isnan(got[-2])
    # odd: tanh(-x) = -tanh(x) bit for bit
    y = points()[:400_000]
    np.testing.assert_array_equal(tanh_core(-y), -tanh_core(y))


def test_tanh_is_monotone_across_its_branches() -> None:
    x = np.linspace(0.5, 0.75, 200_001)
    assert np.all(np.diff(tanh_core(x)) >= 0.0)


@pytest.mark.parametrize('lanes', [1, 3, 4, 7, 64, 257])
def test_many_lanes_give_the_bits_of_one(lanes: int) -> None:
    """The loop over the lanes runs in vector instructions with a scalar tail: every lane's
    tanh is the bits of the one-lane call (what a node computes)."""
    x = points()[::97][:4 * lanes * 50]
    E = x[:4 * lanes * (x.size // (4 * lanes))].reshape(-1, 4, lanes)
    one = tanh_core(np.ascontiguousarray(E.transpose(0, 2, 1)).ravel()).reshape(-1, lanes, 4)
    cent = np.zeros((lanes, 4, 4))
    width = np.ones(lanes)
    for k in range(E.shape[0]):
        out = np.empty((4, lanes))
        psi_lanes(TANH, cent, width, np.ascontiguousarray(E[k]), out, 0)
        np.testing.assert_array_equal(out, one[k].T)


@njit(cache=True, error_model='numpy')
def _sin_cos(x: np.ndarray, s: np.ndarray, c: np.ndarray) -> None:
    for i in range(x.shape[0]):
        s[i] = elementary.sin(x[i])
        c[i] = elementary.cos(x[i])


@njit(cache=True, error_model='numpy')
def _sin_cos_reduced(x: np.ndarray, s: np.ndarray, c: np.ndarray) -> None:
    for i in range(x.shape[0]):  # no call in the loop: vector instructions
        s[i] = elementary.sin_reduced(x[i])
        c[i] = elementary.cos_reduced(x[i])


def sin_points() -> np.ndarray:
    rng = np.random.default_rng(20261224)
    return np.concatenate([
        rng.uniform(-10.0, 10.0, 1_000_000),
        rng.uniform(-1e3, 1e3, 500_000),
        rng.uniform(-elementary.SIN_LIMIT, elementary.SIN_LIMIT, 500_000),
        rng.standard_normal(500_000) * 0.01,
        np.arange(-4000, 4001) * (np.pi / 4),  # next to the zeros of sin and cos
        np.logspace(-320.0, 0.0, 20_000),
        -np.logspace(-320.0, 0.0, 20_000),
    ])


def sin_cos(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s, c = np.empty_like(x), np.empty_like(x)
    _sin_cos(x, s, c)
    return s, c


@pytest.mark.skipif(not LONG, reason='needs an 80-bit long double for the reference')
def test_sin_cos_are_within_two_units_in_the_last_place() -> None:
    """Also next to the zeros at multiples of pi/4, where a reduction by a short pi/4 loses
    the relative accuracy (Cephes' three parts gave 1e5 ulp there)."""
    x = sin_points()
    s, c = sin_cos(x)
    for got, ref in ((s, np.sin), (c, np.cos)):
        exact = ref(x.astype(np.longdouble))
        err = np.abs(got.astype(np.longdouble) - exact) / np.spacing(
            np.abs(exact.astype(np.float64)))
        assert err.max() <= 2.0, f'{ref.__name__}: {err.max():.3f} ulp at {x[np.argmax(err)]!r}'


def test_sin_cos_special_values_and_the_library_beyond_the_limit() -> None:
    x = np.array([0.0, -0.0, 5e-324, -1e-300, np.inf, -np.inf, np.nan,
                  np.nextafter(elementary.SIN_LIMIT, np.inf), -3e7, 1e300])
    s, c = sin_cos(x)
    np.testing.assert_array_equal(s[:4], [0.0, -0.0, 5e-324, -1e-300])
    assert not np.signbit(s[0]) and np.signbit(s[1])
    np.testing.assert_array_equal(c[:4], 1.0)
    assert np.all(np.isnan(s[4:7])) and np.all(np.isnan(c[4:7]))
    np.testing.assert_array_equal(s[7:], np.sin(x[7:]))  # the C library's, beyond the limit
    np.testing.assert_array_equal(c[7:], np.cos(x[7:]))


def test_sin_cos_in_vector_loops_are_the_one_lane_bits() -> None:
    x = sin_points()[::7]
    x = x[np.abs(x) <= elementary.SIN_LIMIT]
    s, c = np.empty_like(x), np.empty_like(x)
    _sin_cos_reduced(x, s, c)
    s1, c1 = sin_cos(x)
    np.testing.assert_array_equal(s, s1)
    np.testing.assert_array_equal(c, c1)
    np.testing.assert_array_equal(sin_cos(-x)[0], -s1)  # odd
    np.testing.assert_array_equal(sin_cos(-x)[1], c1)  # even


def test_disturbance_lanes_are_each_lanes_disturbance() -> None:
    """The batch's w_d of every lane (the sines in vector instructions, the C library's past
    the limit) is the bits of the one-lane ``disturbance`` the plant node calls."""
    from cartpend_ros.core.signals import (
        DIST_NOISE,
        DIST_NONE,
        DIST_PAPER,
        DIST_SINE,
        disturbance,
        disturbance_lanes,
    )

    rng = np.random.default_rng(3)
    nb = 37
    kinds = np.array([DIST_PAPER, DIST_SINE, DIST_NOISE, DIST_NONE] * 10)[:nb]
    DP = np.column_stack([kinds.astype(float), rng.uniform(-2, 2, nb), rng.uniform(0, 5, nb)])
    E1 = rng.standard_normal(nb) * np.where(np.arange(nb) % 5 == 0, 1e7, 1.0)  # past the limit
    ND = rng.standard_normal((nb, 50))
    for k, t in ((0, 0.0), (7, 0.007), (49, 12.5), (50, 1e3)):
        WD = np.empty(nb)
        disturbance_lanes(k, t, DP, E1, ND, WD)
        one = [disturbance(DP[b], t, E1[b], ND[b, k] if k < 50 else 0.0) for b in range(nb)]
        np.testing.assert_array_equal(WD, one)


def test_nonlinear_plant_lanes_are_each_lanes_bits() -> None:
    from cartpend_ros.core.model import NONLINEAR, deriv_lanes, plant_coefficients
    from cartpend_ros.core.params import RobotParams

    c = plant_coefficients(RobotParams())
    nb = 41
    rng = np.random.default_rng(4)
    X = rng.standard_normal((4, nb))
    X[1, ::6] *= 1e8  # angles past the limit: the C library's sin and cos
    TAU, W = rng.standard_normal(nb), rng.standard_normal(nb)
    C = np.ascontiguousarray(np.repeat(c[:, None], nb, axis=1))
    OUT = np.empty((4, nb))
    deriv_lanes(NONLINEAR, C, X, TAU, W, W, OUT)
    for b in range(nb):
        one = np.empty((4, 1))
        deriv_lanes(NONLINEAR, C[:, b:b + 1].copy(), X[:, b:b + 1].copy(), TAU[b:b + 1].copy(),
                    W[b:b + 1].copy(), W[b:b + 1].copy(), one)
        np.testing.assert_array_equal(OUT[:, b], one[:, 0])
