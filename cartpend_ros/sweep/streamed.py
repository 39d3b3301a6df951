"""The metrics of docs/metrics.md from the sums the loop accumulated while stepping
(:mod:`cartpend_ros.core.streaming`), without a run table; and a compact row to hold them.

:func:`streamed_metrics` gives the keys of :func:`~cartpend_ros.analysis.metrics.compute_metrics`
in its order, by its rules (the same helpers: :func:`weights_comparable`, the settled window
of :mod:`cartpend_ros.core.metric_rules`). Extremes, counts, final values and settling times
are those of ``compute_metrics`` bit for bit; the RMS, IAE, energies, chattering and means come
from compensated sums where numpy sums pairwise, within a few units in the last place
(``test/test_streaming.py`` checks every key against ``compute_metrics`` of the full table, on
every controller variant and attack class). A run whose rows hold a non-finite value is left to
``compute_metrics`` (None): its NaN rules are those of a table.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from cartpend_ros.analysis.metrics import ERROR_NAMES, weights_comparable
from cartpend_ros.core.columns import w_hat_name
from cartpend_ros.core.streaming import (
    A_FINAL_DR,
    A_FINAL_W,
    A_LAM_MAX,
    A_LAM_MIN,
    A_LAST,
    A_MAX_E,
    A_MAX_ES,
    A_MAX_EU,
    A_MAX_TAU,
    A_N_ACTIVE,
    A_N_BAD,
    A_N_SAT,
    A_N_THM,
    A_SUM,
    A_TUBE_LAST,
    N_SUMS,
    SUM_CHAT,
    SUM_CHAT_CMD,
    SUM_CMD2,
    SUM_D2,
    SUM_D2S,
    SUM_E2,
    SUM_E2S,
    SUM_EA,
    SUM_EAS,
    SUM_LAM,
    SUM_S2,
    SUM_S2S,
    SUM_SIG2,
    SUM_SIG2S,
    SUM_TAU2,
    SUM_W2,
    SUM_W2S,
)

if TYPE_CHECKING:
    from cartpend_ros.core.params import Experiment

NAN = float('nan')

_REALTIME_KEYS = ('latency_p50', 'latency_p90', 'latency_p99', 'latency_max', 'late_count',
                  'missing_count', 'on_time_share')


def _rms(total: float, count: int) -> float:
    return math.sqrt(total / count) if count else NAN


def _time_inside(last: int, n: int, dt_ns: int) -> float:
    """t_(last+1) - t_0 for the last row ``last`` outside a band (-1: none, 0 s; the last row of
    the run: NaN), as :func:`~cartpend_ros.analysis.metrics.settling_time` of the table."""
    return 0.0 if last < 0 else NAN if last + 1 >= n else ((last + 1) * dt_ns) / 1e9 - 0.0


def streamed_metrics(sums: np.ndarray, exp: Experiment, n_steps: int, settle_time: float,
                     k_settle: int, *, with_lambda: bool) -> dict[str, float] | None:
    """The metrics of a run from its accumulator ``sums`` (:attr:`SimResult.sums`).

    Parameters
    ----------
    sums : the accumulator of the run (:func:`~cartpend_ros.core.streaming.acc_rows`,).
    exp : the experiment; ``n_steps`` its rows; ``settle_time`` (s) and ``k_settle`` (the
        first settled row, :func:`~cartpend_ros.core.metric_rules.first_settled_row`).
    with_lambda : whether lambda_min(M) was computed (else its metrics are NaN).

    Returns
    -------
    The metrics, or None when a row held a non-finite value or a sum overflowed (the caller
    computes them from the table).
    """
    s = sums
    if s[A_N_BAD] != 0.0 or not np.all(np.isfinite(s[A_SUM:A_SUM + N_SUMS])):
        return None
    n = n_steps
    n_set = n - k_settle
    n_w = s.shape[0] - A_FINAL_W
    dt = float(exp.dt)
    duration = n * dt
    m: dict[str, float] = {'n_steps': float(n), 'dt': dt, 'duration': duration,
                           'settle_time': float(settle_time), 'nonfinite_rows': 0.0}
    for j, name in enumerate(ERROR_NAMES):
        m[f'{name}_rms'] = _rms(s[SUM_E2 + j], n)
        m[f'{name}_iae'] = float(s[SUM_EA + j] * dt)
        m[f'{name}_max'] = float(s[A_MAX_E + j])
        m[f'{name}_rms_settled'] = _rms(s[SUM_E2S + j], n_set)
        m[f'{name}_iae_settled'] = float(s[SUM_EAS + j] * dt) if n_set else NAN
        m[f'{name}_max_settled'] = float(s[A_MAX_ES + j]) if n_set else NAN
    for j, name in enumerate(ERROR_NAMES[:2]):
        m[f'{name}_settling_time'] = _time_inside(int(s[A_LAST + j]), n, exp.dt_ns)
    for j, name in enumerate(ERROR_NAMES[:2]):
        m[f'{name}_ultimate_bound'] = float(s[A_MAX_EU + j])
        m[f'{name}_tube_time'] = _time_inside(int(s[A_TUBE_LAST + j]), n, exp.dt_ns)
    m['effort_energy'] = float(s[SUM_TAU2] * dt)
    m['effort_cmd_energy'] = float(s[SUM_CMD2] * dt)
    m['attack_energy'] = float(s[SUM_SIG2] * dt)
    m['effort_max'] = float(s[A_MAX_TAU])
    m['chattering'] = float(s[SUM_CHAT] / duration)
    m['chattering_cmd'] = float(s[SUM_CHAT_CMD] / duration)
    m['S_rms'] = _rms(s[SUM_S2], n)
    m['S_rms_settled'] = _rms(s[SUM_S2S], n_set)
    w_hat = np.asarray(s[A_FINAL_W:], dtype=np.float64)
    if weights_comparable(exp, n_w):
        W = np.asarray(exp.fdi_attacker.attack.W, dtype=np.float64)
        W_norm = float(np.linalg.norm(W))
        final = float(np.linalg.norm(w_hat[None, :] - W[None, :], axis=1)[0])
        m['w_comparable'] = 1.0
        m['w_err_final'] = final
        m['w_err_rms'] = _rms(s[SUM_W2], n)
        m['w_err_rms_settled'] = _rms(s[SUM_W2S], n_set)
        m['w_rel_err_final'] = final / W_norm if W_norm > 0.0 else NAN
    else:
        m['w_comparable'] = 0.0
        m['w_err_final'] = m['w_err_rms'] = m['w_err_rms_settled'] = NAN
        m['w_rel_err_final'] = NAN
    for suffix, d2, sig2, count in (('', SUM_D2, SUM_SIG2, n),
                                    ('_settled', SUM_D2S, SUM_SIG2S, n_set)):
        if n_w == 0:
            m[f'sigma_est_rms_err{suffix}'] = m[f'sigma_est_rel_rms_err{suffix}'] = NAN
            continue
        err = _rms(s[d2], count)
        ref = _rms(s[sig2], count)
        m[f'sigma_est_rms_err{suffix}'] = err
        m[f'sigma_est_rel_rms_err{suffix}'] = err / ref if ref > 0.0 else NAN
    m['attack_active_share'] = float(s[A_N_ACTIVE] / n)
    m['saturation_share'] = float(s[A_N_SAT] / n)
    m['delta_r_hat_final'] = float(s[A_FINAL_DR])
    for i in range(n_w):
        m[f'{w_hat_name(i + 1)}_final'] = float(w_hat[i])
    if with_lambda:
        m['lambda_min_M_min'] = float(s[A_LAM_MIN])
        m['lambda_min_M_mean'] = float(s[SUM_LAM] / n)
        m['lambda_min_M_max'] = float(s[A_LAM_MAX])
        m['theorem1_fraction'] = float(s[A_N_THM] / n)
    else:
        m['lambda_min_M_min'] = m['lambda_min_M_mean'] = m['lambda_min_M_max'] = NAN
        m['theorem1_fraction'] = NAN
    for k in _REALTIME_KEYS:
        m[k] = NAN
    return {k: (v if math.isfinite(v) else NAN) for k, v in m.items()}


class MetricRow(Mapping[str, float]):
    """One sample's metrics: a read-only mapping over a float64 row and a key tuple shared by
    every sample with the same keys (a dict of 80 floats costs about 6 kB, this about 0.8 kB:
    100,000 samples fit in a sweep's memory)."""

    __slots__ = ('_index', '_keys', '_values')

    _interned: ClassVar[dict[tuple[str, ...], tuple[tuple[str, ...], dict[str, int]]]] = {}

    def __init__(self, metrics: Mapping[str, float]) -> None:
        keys = tuple(metrics)
        shared = self._interned.get(keys)
        if shared is None:
            shared = self._interned.setdefault(keys, (keys, {k: i for i, k in enumerate(keys)}))
        self._keys, self._index = shared
        self._values = np.fromiter((float(metrics[k]) for k in keys), dtype=np.float64,
                                   count=len(keys))

    def __getitem__(self, key: str) -> float:
        return float(self._values[self._index[key]])

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    def __reduce__(self) -> tuple[object, tuple[dict[str, float]]]:
        return (MetricRow, (dict(self),))

    def __repr__(self) -> str:
        return f'MetricRow({dict(self)!r})'


def first_keys(rows: Sequence[Mapping[str, float]]) -> list[str]:
    """Every key of ``rows``, in first-seen order."""
    names: dict[str, None] = {}
    seen: set[int] = set()  # the interned key tuples of MetricRows (alive while interned)
    for r in rows:
        if isinstance(r, MetricRow):
            if id(r._keys) in seen:
                continue
            seen.add(id(r._keys))
        for k in r:
            names.setdefault(k, None)
    return list(names)
