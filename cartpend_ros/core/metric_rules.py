"""The rules of docs/metrics.md that the run-table metrics and the metrics streamed by the loop
share: the settling band, the settled window and Theorem 1's bound (numba-free, so the analysis
side imports them without the compiled core)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

SETTLE_FRACTION = 0.02
"""Settling band, as a fraction of the peak |e| of the run."""

SETTLE_FLOOR = 1e-3
"""Smallest settling band, in the error's own unit (m or rad)."""

THEOREM1_BOUND = 0.25
"""Theorem 1 asks for eta lambda_min(M) > 1/4."""

TUBE_RADIUS_X = 0.05
"""Radius of the tube of e_x, m: the tube time is when |e_x| enters it to stay until the end."""

TUBE_RADIUS_THETA = 0.05
"""Radius of the tube of e_theta, rad (about 2.9 degrees)."""

ULTIMATE_TAIL = 0.2
"""The ultimate bound is max |e| over the last fifth of the rows (:func:`ultimate_start`)."""


def ultimate_start(n_steps: int) -> int:
    """First row of the ultimate-bound window: floor(4 n / 5), so the window is the last
    ceil(n / 5) rows (at least one row when n >= 1). Integer arithmetic, no rounding."""
    return (4 * n_steps) // 5


def default_settle_time(duration: float) -> float:
    """Default start of the settled window: min(10 s, half the run), s."""
    return min(10.0, 0.5 * duration)


def settled_rows(t: np.ndarray, settle_time: float, dt: float) -> np.ndarray:
    """The settled rows of a run whose row times are ``t`` (s): t_k - t_0 >= settle_time, up
    to a rounding margin of 1e-9 dt (bool, same shape as ``t``)."""
    out: np.ndarray = (t - t[0]) >= settle_time - 1e-9 * dt
    return out


@lru_cache(maxsize=256)
def first_settled_row(n_steps: int, dt_ns: int, dt: float, settle_time: float) -> int:
    """Index of the first settled row of a simulated run (its rows at t_k = k dt_ns / 1e9, as
    the loop computes them); ``n_steps`` when no row is settled. Remembered for the last 256
    arguments: the experiments of a sweep share one (it builds the run's row times, 0.1 ms
    for 60 s at 1 ms, which the 1,000 samples of a sweep paid twice each)."""
    if n_steps <= 0:
        return 0
    t = (np.arange(n_steps, dtype=np.int64) * dt_ns) / 1e9
    idx = np.flatnonzero(settled_rows(t, settle_time, dt))
    return int(idx[0]) if idx.size else n_steps
