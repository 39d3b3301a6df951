"""The vectorizable tanh of the core (core/elementary.py) against tanh in long double, and the
same bits whether a loop runs it one lane at a time or many lanes per instruction."""

from __future__ import annotations

import numpy as np
import pytest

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
