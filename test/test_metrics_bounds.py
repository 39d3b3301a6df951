"""The ultimate bound and the tube time (issue 16) on synthetic run tables with known answers.

Their streamed counterparts (core.streaming, sweep.streamed) equal these on simulated runs:
test_streaming.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cartpend_ros.analysis import metrics as M  # noqa: N812
from cartpend_ros.core.metric_rules import TUBE_RADIUS_THETA, TUBE_RADIUS_X, ultimate_start
from cartpend_ros.core.params import Experiment

DT = 0.001


def table(e_x: np.ndarray, e_theta: np.ndarray | None = None, t0: float = 0.0
          ) -> dict[str, np.ndarray]:
    """Zero reference, the given errors, zero forces and weights."""
    n = e_x.size
    t = t0 + np.arange(n) * DT
    cols: dict[str, np.ndarray] = {'t': t}
    errors = (e_x, np.zeros(n) if e_theta is None else e_theta, np.zeros(n), np.zeros(n))
    for s, e in zip(('x', 'theta', 'x_dot', 'theta_dot'), errors, strict=True):
        cols[s] = np.asarray(e, dtype=np.float64)
        cols[f'{s}_ref'] = np.zeros(n)
    for c in ('effort_cmd', 'effort', 'attack', 'sliding_surface'):
        cols[c] = np.zeros(n)
    return cols


def metrics(cols: dict[str, np.ndarray]) -> dict[str, float]:
    return M.compute_metrics(cols, Experiment(name='t').replace(dt=DT,
                                                                duration=cols['t'].size * DT))


@pytest.mark.parametrize(('n', 'start'), [(1, 0), (2, 1), (5, 4), (7, 5), (10, 8), (11, 8),
                                          (1503, 1202), (50_000, 40_000)])
def test_the_ultimate_window_is_the_last_fifth_of_the_rows(n: int, start: int) -> None:
    assert ultimate_start(n) == start
    assert n - start == math.ceil(n / 5)


def test_known_answers() -> None:
    n = 1000  # window k >= 800
    e_x = np.where(np.arange(n) < 400, 0.3, 0.01)
    e_x[799] = 0.9  # just before the window: not in the bound, but outside the tube
    e_x[850] = -0.2  # in the window: the bound (its magnitude) and the last exit of the tube
    e_theta = np.full(n, -0.02)  # always in its tube
    m = metrics(table(e_x, e_theta))
    assert m['e_x_ultimate_bound'] == 0.2
    assert m['e_theta_ultimate_bound'] == 0.02
    assert m['e_x_tube_time'] == pytest.approx(0.851, abs=1e-12)  # t_{850+1} - t_0
    assert m['e_theta_tube_time'] == 0.0
    keys = list(m)
    at = keys.index('e_theta_settling_time')
    assert keys[at + 1:at + 5] == ['e_x_ultimate_bound', 'e_x_tube_time',
                                   'e_theta_ultimate_bound', 'e_theta_tube_time']


def test_the_tube_is_closed_and_relative_to_t0() -> None:
    n = 100
    e_x = np.full(n, 0.001)
    e_x[:10] = TUBE_RADIUS_X  # on the radius: inside
    e_theta = np.full(n, 0.0)
    e_theta[:31] = np.nextafter(TUBE_RADIUS_THETA, 1.0)  # just outside up to row 30
    m = metrics(table(e_x, e_theta, t0=5.0))
    assert m['e_x_tube_time'] == 0.0
    assert m['e_theta_tube_time'] == pytest.approx(0.031, abs=1e-12)


def test_outside_at_the_end_or_not_finite_is_nan() -> None:
    n = 500
    e_x = np.zeros(n)
    e_x[-1] = 0.06  # leaves the tube at the last row: never entered to stay
    m = metrics(table(e_x))
    assert math.isnan(m['e_x_tube_time'])
    assert m['e_x_ultimate_bound'] == 0.06
    e_x = np.zeros(n)
    e_x[450] = np.nan
    m = metrics(table(e_x))
    assert math.isnan(m['e_x_tube_time']) and math.isnan(m['e_x_ultimate_bound'])
    e_x[450], e_x[10] = 0.0, np.inf  # before the window: the bound is still defined
    m = metrics(table(e_x))
    assert math.isnan(m['e_x_tube_time']) and m['e_x_ultimate_bound'] == 0.0


def test_a_one_row_table() -> None:
    m = metrics(table(np.array([0.5]), np.array([0.01])))
    assert m['e_x_ultimate_bound'] == 0.5 and math.isnan(m['e_x_tube_time'])
    assert m['e_theta_ultimate_bound'] == 0.01 and m['e_theta_tube_time'] == 0.0


def test_tube_time_helper() -> None:
    t = np.arange(6) * 0.5
    assert M.tube_time(t, np.array([1.0, 1.0, 0.1, 0.1, 0.1, 0.1]), 0.5) == 1.0
    assert M.tube_time(t, np.zeros(6), 0.5) == 0.0
    assert math.isnan(M.tube_time(t, np.array([0.0] * 5 + [1.0]), 0.5))
    assert math.isnan(M.tube_time(t[:0], np.zeros(0), 0.5))
