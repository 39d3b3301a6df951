"""Scalar metrics of a run table (docs/metrics.md gives every key's formula and unit).

Conventions (the table's sampled-data semantics, model.md section 6): row k holds the values at
t_k; forces are held over [t_k, t_k + dt], so an integral over the run is the sum over rows times
dt, int f dt = dt sum_k f_k, and the run lasts T = n dt. RMS values are over rows,
sqrt(mean_k f_k^2). The *settled* variants use only the rows with t_k - t_0 >= settle_time.

A metric that cannot be computed (column absent, not comparable, no rows after settling) is NaN,
as is any metric of a column holding a non-finite value: NaN is never silently dropped, except in
the realtime latency, where NaN means "no command arrived" and is counted in ``missing_count``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cartpend_ros.analysis.table import n_weights
from cartpend_ros.core.columns import BASE_COLUMNS, STATE_COLUMNS, w_hat_name
from cartpend_ros.core.errors import InputError
from cartpend_ros.core.metric_rules import (
    SETTLE_FLOOR as SETTLE_FLOOR,
)
from cartpend_ros.core.metric_rules import (
    SETTLE_FRACTION as SETTLE_FRACTION,
)
from cartpend_ros.core.metric_rules import (
    THEOREM1_BOUND as THEOREM1_BOUND,
)
from cartpend_ros.core.metric_rules import (
    TUBE_RADIUS_THETA,
    TUBE_RADIUS_X,
    settled_rows,
    ultimate_start,
)
from cartpend_ros.core.metric_rules import (
    default_settle_time as default_settle_time,
)

if TYPE_CHECKING:
    from cartpend_ros.core.params import Experiment

F64 = NDArray[np.float64]

NAN = float('nan')

ERROR_NAMES: tuple[str, ...] = tuple(f'e_{s}' for s in STATE_COLUMNS)
"""Names of the tracking errors e_1 ... e_4: e_x, e_theta, e_x_dot, e_theta_dot."""

_ERROR_UNITS = {'e_x': 'm', 'e_theta': 'rad', 'e_x_dot': 'm/s', 'e_theta_dot': 'rad/s'}

TUBE_RADII: dict[str, float] = {'e_x': TUBE_RADIUS_X, 'e_theta': TUBE_RADIUS_THETA}
"""Radius of the tube of e_x (m) and e_theta (rad) for ``*_tube_time``."""



def _metric_docs() -> dict[str, tuple[str, str]]:
    docs: dict[str, tuple[str, str]] = {
        'n_steps': ('-', 'number of rows n'),
        'dt': ('s', 'control period'),
        'duration': ('s', 'T = n dt'),
        'settle_time': ('s', 'start of the settled window, relative to t_0'),
        'nonfinite_rows': ('-', 'rows with a non-finite value in a base or weight column'),
    }
    for e in ERROR_NAMES:
        u = _ERROR_UNITS[e]
        docs[f'{e}_rms'] = (u, f'RMS of {e} over the run')
        docs[f'{e}_iae'] = (f'{u}*s', f'integral of |{e}| over the run')
        docs[f'{e}_max'] = (u, f'max |{e}| over the run')
        docs[f'{e}_rms_settled'] = (u, f'RMS of {e} after settle_time')
        docs[f'{e}_iae_settled'] = (f'{u}*s', f'integral of |{e}| after settle_time')
        docs[f'{e}_max_settled'] = (u, f'max |{e}| after settle_time')
    for e in ERROR_NAMES[:2]:
        docs[f'{e}_settling_time'] = ('s', f'time after which |{e}| stays in its settling band')
    for e in ERROR_NAMES[:2]:
        u = _ERROR_UNITS[e]
        docs[f'{e}_ultimate_bound'] = (u, f'max |{e}| over the last 20 % of the rows')
        docs[f'{e}_tube_time'] = ('s', f'time after which |{e}| stays <= {TUBE_RADII[e]} {u}')
    docs.update({
        'effort_energy': ('N^2*s', 'integral of the applied force squared'),
        'effort_cmd_energy': ('N^2*s', 'integral of the commanded force squared'),
        'attack_energy': ('N^2*s', 'integral of the attack sigma squared'),
        'effort_max': ('N', 'max |applied force|'),
        'chattering': ('N/s', 'total variation of the applied force per second'),
        'chattering_cmd': ('N/s', 'total variation of the commanded force per second'),
        'S_rms': ('-', 'RMS of the sliding variable S'),
        'S_rms_settled': ('-', 'RMS of S after settle_time'),
        'w_comparable': ('-', '1 if W_hat estimates the attacker\'s W, else 0'),
        'w_err_final': ('N', '||W_hat - W|| at the last row'),
        'w_err_rms': ('N', 'RMS over the run of ||W_hat - W||'),
        'w_err_rms_settled': ('N', 'RMS of ||W_hat - W|| after settle_time'),
        'w_rel_err_final': ('-', '||W_hat - W|| / ||W|| at the last row'),
        'sigma_est_rms_err': ('N', 'RMS of sigma_hat - sigma, sigma_hat = Psi_ctrl(e) W_hat'),
        'sigma_est_rel_rms_err': ('-', 'rms(sigma_hat - sigma) / rms(sigma)'),
        'sigma_est_rms_err_settled': ('N', 'RMS of sigma_hat - sigma after settle_time'),
        'sigma_est_rel_rms_err_settled': ('-', 'relative RMS estimate error after settle_time'),
        'attack_active_share': ('-', 'fraction of rows with the attack window open'),
        'saturation_share': ('-', 'fraction of rows with the actuator in saturation '
                             '(plant.force_limit)'),
        'delta_r_hat_final': ('N', 'adaptive switching gain at the last row'),
        'lambda_min_M_min': ('-', 'min of lambda_min(M_k)'),
        'lambda_min_M_mean': ('-', 'mean of lambda_min(M_k)'),
        'lambda_min_M_max': ('-', 'max of lambda_min(M_k)'),
        'theorem1_fraction': ('-', 'fraction of rows with eta lambda_min(M_k) > 1/4'),
        'latency_p50': ('s', 'median latency of the arrived commands (realtime)'),
        'latency_p90': ('s', '90th percentile latency (realtime)'),
        'latency_p99': ('s', '99th percentile latency (realtime)'),
        'latency_max': ('s', 'largest latency (realtime)'),
        'late_count': ('-', 'commands that arrived after the next step (realtime)'),
        'missing_count': ('-', 'commands that never arrived (realtime)'),
        'on_time_share': ('-', 'fraction of steps whose command was on time (realtime)'),
    })
    return docs


METRICS: dict[str, tuple[str, str]] = _metric_docs()
"""Every key of :func:`compute_metrics`, in output order -> (unit, one-line meaning).

The final weights ``w_hat_<i>_final`` (N) follow ``delta_r_hat_final``, one per weight column.
"""


def _f(v: Any) -> float:
    x = float(v)
    return x if math.isfinite(x) else NAN


def _rms(a: F64) -> float:
    return float(np.sqrt(np.mean(a * a))) if a.size else NAN


def _iae(a: F64, dt: float) -> float:
    return float(np.sum(np.abs(a)) * dt) if a.size else NAN


def _max_abs(a: F64) -> float:
    return float(np.max(np.abs(a))) if a.size else NAN


def settling_time(t: F64, e: F64, *, fraction: float = SETTLE_FRACTION,
                  floor: float = SETTLE_FLOOR) -> float:
    """Settling time of an error signal.

    The band is b = max(fraction max_k |e_k|, floor); with k* the last row where |e_k| > b,
    the settling time is t_{k*+1} - t_0 (0 if |e| never leaves the band, NaN if it is still
    outside at the last row, or if ``e`` holds a non-finite value).

    Parameters
    ----------
    t : times t_k (n,), s.
    e : error e_k (n,), in its own unit (m, rad ...).
    fraction : band as a fraction of the peak |e|.
    floor : smallest band, same unit as ``e``.

    Returns
    -------
    float
        Seconds after t_0.
    """
    if e.size == 0 or not np.all(np.isfinite(e)):
        return NAN
    a = np.abs(e)
    return _stays_within(t, a, max(fraction * float(a.max()), floor))


def _stays_within(t: F64, a: F64, band: float) -> float:
    """t_{k*+1} - t_0 with k* the last row where a_k > band; 0 if none, NaN if the last."""
    out = np.flatnonzero(a > band)
    if out.size == 0:
        return 0.0
    k = int(out[-1])
    if k + 1 >= t.size:
        return NAN
    return float(t[k + 1] - t[0])


def tube_time(t: F64, e: F64, radius: float) -> float:
    """Time to enter and stay in the tube |e| <= ``radius``: with k* the last row where
    |e_k| > radius, t_{k*+1} - t_0 (0 if |e| never leaves the tube, NaN if it is outside at
    the last row or ``e`` holds a non-finite value). :func:`settling_time` with a fixed band."""
    if e.size == 0 or not np.all(np.isfinite(e)):
        return NAN
    return _stays_within(t, np.abs(e), radius)


def weights_comparable(exp: Experiment, n_w: int) -> bool:
    """Whether the recorded W_hat (``n_w`` weights) estimates the attacker's W.

    True when the attack is the paper's ``nn`` model, the controller and the attacker use the
    same activation (kind, and for ``rbf`` the same centres and width) and ``n_w`` equals
    len(W).
    """
    att = exp.fdi_attacker.attack
    ctrl = exp.ismc_controller
    if att.type != 'nn' or n_w != len(att.W) or n_w == 0 or ctrl.psi != att.psi:
        return False
    if ctrl.psi == 'rbf':
        return (tuple(ctrl.rbf_centers) == tuple(att.rbf_centers)
                and ctrl.rbf_width == att.rbf_width)
    return True


def error_matrix(columns: Mapping[str, np.ndarray]) -> F64:
    """The tracking error e = [q - q_d; q_dot - q_dot_d] of every row, (n, 4)."""
    return np.column_stack([np.asarray(columns[s], dtype=np.float64)
                            - np.asarray(columns[f'{s}_ref'], dtype=np.float64)
                            for s in STATE_COLUMNS])


def weight_matrix(columns: Mapping[str, np.ndarray]) -> F64:
    """W_hat of every row, (n, n_w)."""
    n_w = n_weights(columns)
    n = len(columns['t'])
    if n_w == 0:
        return np.empty((n, 0))
    return np.column_stack([np.asarray(columns[w_hat_name(i)], dtype=np.float64)
                            for i in range(1, n_w + 1)])


def sigma_estimate(columns: Mapping[str, np.ndarray], exp: Experiment) -> F64 | None:
    """The controller's estimate of the attack, sigma_hat_k = Psi_ctrl(e_k) W_hat_k, N.

    Returns None when the number of weight columns differs from the controller's feature count.
    """
    from cartpend_ros.core.activations import make_activation, psi_rows

    ctrl = exp.ismc_controller
    act = make_activation(ctrl.psi, tuple(ctrl.rbf_centers), ctrl.rbf_width)
    W_hat = weight_matrix(columns)
    if W_hat.shape[1] != act.n or act.n == 0:
        return None
    E = error_matrix(columns)
    bad = ~np.all(np.isfinite(E), axis=1)
    Psi = psi_rows(act, np.where(bad[:, None], 0.0, E))
    out: F64 = np.sum(Psi * W_hat, axis=1)
    out[bad] = NAN
    return out


def weight_error_norm(columns: Mapping[str, np.ndarray], exp: Experiment) -> F64 | None:
    """||W_hat_k - W|| of every row (N), or None when W_hat and W are not comparable."""
    W_hat = weight_matrix(columns)
    if not weights_comparable(exp, W_hat.shape[1]):
        return None
    W = np.asarray(exp.fdi_attacker.attack.W, dtype=np.float64)
    out: F64 = np.linalg.norm(W_hat - W[None, :], axis=1)
    return out


def compute_metrics(columns: Mapping[str, np.ndarray], exp: Experiment, *,
                    settle_time: float | None = None) -> dict[str, float]:
    """Scalar metrics of one run table.

    Parameters
    ----------
    columns : run table, column name -> (n,) array (see :mod:`cartpend_ros.analysis.table`).
    exp : the experiment that produced it (dt, the attacker's W and Psi, the controller's Psi
        and eta).
    settle_time : start of the settled window after t_0, s; default min(10 s, T/2).

    Returns
    -------
    dict of str to float
        The keys of :data:`METRICS` in that order (plus ``w_hat_<i>_final``), each a finite
        float or NaN.

    Raises
    ------
    InputError
        A base column is missing, or the columns differ in length, or the table is empty.
    """
    missing = [c for c in BASE_COLUMNS if c not in columns]
    if missing:
        msg = f'run table lacks column(s) {", ".join(missing)}'
        raise InputError(msg)
    col = {k: np.asarray(v, dtype=np.float64) for k, v in columns.items()}
    n = col['t'].size
    if n == 0:
        msg = 'run table has no rows'
        raise InputError(msg)
    bad_len = [k for k, v in col.items() if v.shape != (n,)]
    if bad_len:
        msg = f'run-table column(s) {", ".join(bad_len)} differ in shape from t ({n},)'
        raise InputError(msg)

    dt = float(exp.dt)
    duration = n * dt
    if settle_time is None:
        settle_time = default_settle_time(duration)
    t = col['t']
    settled = settled_rows(t, settle_time, dt)
    n_w = n_weights(col)
    m: dict[str, float] = {}

    m['n_steps'] = float(n)
    m['dt'] = dt
    m['duration'] = duration
    m['settle_time'] = float(settle_time)
    core = [*BASE_COLUMNS, *(w_hat_name(i) for i in range(1, n_w + 1))]
    finite_rows = np.all(np.isfinite(np.column_stack([col[c] for c in core])), axis=1)
    m['nonfinite_rows'] = float(n - int(np.count_nonzero(finite_rows)))

    E = error_matrix(col)
    for j, name in enumerate(ERROR_NAMES):
        e = E[:, j]
        es = e[settled]
        m[f'{name}_rms'] = _rms(e)
        m[f'{name}_iae'] = _iae(e, dt)
        m[f'{name}_max'] = _max_abs(e)
        m[f'{name}_rms_settled'] = _rms(es)
        m[f'{name}_iae_settled'] = _iae(es, dt)
        m[f'{name}_max_settled'] = _max_abs(es)
    for j, name in enumerate(ERROR_NAMES[:2]):
        m[f'{name}_settling_time'] = settling_time(t, E[:, j])
    tail = ultimate_start(n)
    for j, name in enumerate(ERROR_NAMES[:2]):
        m[f'{name}_ultimate_bound'] = _max_abs(E[tail:, j])
        m[f'{name}_tube_time'] = tube_time(t, E[:, j], TUBE_RADII[name])

    tau, tau_cmd, sigma = col['effort'], col['effort_cmd'], col['attack']
    m['effort_energy'] = float(np.sum(tau * tau) * dt)
    m['effort_cmd_energy'] = float(np.sum(tau_cmd * tau_cmd) * dt)
    m['attack_energy'] = float(np.sum(sigma * sigma) * dt)
    m['effort_max'] = _max_abs(tau)
    m['chattering'] = float(np.sum(np.abs(np.diff(tau))) / duration)
    m['chattering_cmd'] = float(np.sum(np.abs(np.diff(tau_cmd))) / duration)
    S = col['sliding_surface']
    m['S_rms'] = _rms(S)
    m['S_rms_settled'] = _rms(S[settled])

    werr = weight_error_norm(col, exp)
    m['w_comparable'] = 0.0 if werr is None else 1.0
    if werr is None:
        m['w_err_final'] = m['w_err_rms'] = m['w_err_rms_settled'] = NAN
        m['w_rel_err_final'] = NAN
    else:
        W_norm = float(np.linalg.norm(exp.fdi_attacker.attack.W))
        m['w_err_final'] = float(werr[-1])
        m['w_err_rms'] = _rms(werr)
        m['w_err_rms_settled'] = _rms(werr[settled])
        m['w_rel_err_final'] = float(werr[-1]) / W_norm if W_norm > 0.0 else NAN

    sig_hat = sigma_estimate(col, exp)
    for suffix, rows in (('', np.ones(n, dtype=bool)), ('_settled', settled)):
        if sig_hat is None:
            m[f'sigma_est_rms_err{suffix}'] = m[f'sigma_est_rel_rms_err{suffix}'] = NAN
            continue
        err = _rms(sig_hat[rows] - sigma[rows])
        ref = _rms(sigma[rows])
        m[f'sigma_est_rms_err{suffix}'] = err
        m[f'sigma_est_rel_rms_err{suffix}'] = err / ref if ref > 0.0 else NAN

    m['attack_active_share'] = (float(np.mean(col['attack_active'] != 0.0))
                                if 'attack_active' in col else NAN)
    m['saturation_share'] = (float(np.mean(col['saturated'] != 0.0))
                             if 'saturated' in col else NAN)
    m['delta_r_hat_final'] = float(col['delta_r_hat'][-1]) if 'delta_r_hat' in col else NAN
    for i in range(1, n_w + 1):
        m[f'{w_hat_name(i)}_final'] = float(col[w_hat_name(i)][-1])

    if 'lambda_min_M' in col:
        lam = col['lambda_min_M']
        m['lambda_min_M_min'] = float(np.min(lam))
        m['lambda_min_M_mean'] = float(np.mean(lam))
        m['lambda_min_M_max'] = float(np.max(lam))
        eta = float(exp.ismc_controller.eta)
        m['theorem1_fraction'] = (float(np.mean(eta * lam > THEOREM1_BOUND))
                                  if np.all(np.isfinite(lam)) else NAN)
    else:
        m['lambda_min_M_min'] = m['lambda_min_M_mean'] = m['lambda_min_M_max'] = NAN
        m['theorem1_fraction'] = NAN

    _realtime(col, n, m)
    return {k: _f(v) for k, v in m.items()}


def _realtime(col: Mapping[str, F64], n: int, m: dict[str, float]) -> None:
    keys = ('latency_p50', 'latency_p90', 'latency_p99', 'latency_max')
    lat = col.get('latency')
    arrived = lat[np.isfinite(lat)] if lat is not None else np.empty(0)
    if arrived.size:
        p50, p90, p99 = np.percentile(arrived, [50.0, 90.0, 99.0])
        for k, v in zip(keys, (p50, p90, p99, np.max(arrived)), strict=True):
            m[k] = float(v)
    else:
        for k in keys:
            m[k] = NAN
    late = col.get('late')
    miss = col.get('missing')
    m['late_count'] = float(np.count_nonzero(late != 0.0)) if late is not None else NAN
    if miss is not None:
        m['missing_count'] = float(np.count_nonzero(miss != 0.0))
    elif lat is not None:
        m['missing_count'] = float(n - arrived.size)
    else:
        m['missing_count'] = NAN
    m['on_time_share'] = (1.0 - (m['late_count'] + m['missing_count']) / n
                          if late is not None and not math.isnan(m['missing_count']) else NAN)


def metrics_json(metrics: Mapping[str, float]) -> str:
    """JSON text of ``metrics`` (an object, keys in order), NaN and infinities as ``null``."""
    clean = {k: (float(v) if math.isfinite(float(v)) else None) for k, v in metrics.items()}
    return json.dumps(clean, indent=2, allow_nan=False) + '\n'


def load_metrics(path: str | Path) -> dict[str, float]:
    """Read ``metrics.json`` written by :func:`metrics_json`; ``null`` reads as NaN.

    Raises
    ------
    InputError
        The file is missing, not JSON, or not an object of numbers and nulls.
    """
    path = Path(path)
    try:
        raw = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        msg = f'cannot read metrics {path}: {exc}'
        raise InputError(msg) from None
    if not isinstance(raw, dict):
        msg = f'{path}: metrics must be a JSON object'
        raise InputError(msg)
    out: dict[str, float] = {}
    for k, v in raw.items():
        if v is None:
            out[k] = NAN
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = float(v)
        else:
            msg = f'{path}: metric {k!r} is {v!r}, expected a number or null'
            raise InputError(msg)
    return out
