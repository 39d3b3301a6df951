"""Detection over many runs (issue 15 item 5): thresholds calibrated for a false-alarm rate,
ROC curves and detection-delay distributions, with confidence intervals.

A detector's statistics do not depend on its thresholds (the tests never restart), so one run
answers for every threshold at once. :func:`run_detection` reduces a run to what the curves
need, on a fixed grid of thresholds per test (:data:`GRIDS`, 40 per decade): for each grid
threshold h, the number of false alarms before the attack window opens (alarm onsets: rows
with s_k > h whose previous row had s_(k-1) <= h or NaN; row 0 counts) and the detection delay
(the first row in the window with s_k > h, minus the window's first row; -1 if missed), with
s = ``chi2``, ``cusum`` or ``|sigma_hat|``. Exactly what
:func:`~cartpend_ros.analysis.detection.detection_metrics` says for that threshold (tested).

Over a set of runs:

- **false-alarm rate** (per hour) of the *negatives*, runs without an attack (or the rows
  before the window): C / H, the alarm onsets over the hours. Its 95 % interval is the wider of
  the exact Poisson (Garwood) interval of C, right when alarms are independent, and the
  run-level interval of the ratio estimator (t quantile, the runs' C_i - rate H_i), right when
  alarms cluster within a run: runs are independent, alarms within one need not be;
- **detection rate** of the *positives*, runs whose attack window opens: the share with an
  alarm in the window, 95 % Wilson interval;
- **delay**: among the detected positives, median, 90th percentile and mean (95 % t interval)
  of the delay in s.

:func:`calibrate` picks, per test, the smallest grid threshold from which on every larger one
the negatives' false-alarm rate is at or below the target (the rate is not monotone in h in
general: an upcrossing count); it also reports the smallest one whose interval's upper end is
at or below it (the conservative choice).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cartpend_ros.core.detection import TESTS

F64 = NDArray[np.float64]

PER_DECADE = 40
"""Grid thresholds per decade (consecutive ones about 6 % apart)."""

GRID_RANGE: dict[str, tuple[float, float]] = {
    'chi2': (1e-1, 1e12),
    'cusum': (1e-2, 1e12),
    'sigma_hat': (1e-4, 1e5),  # N
}
"""Per test, the lowest and highest grid threshold (the statistic's unit)."""


def _grid(lo: float, hi: float) -> F64:
    n = round(math.log10(hi / lo) * PER_DECADE) + 1
    return np.asarray(lo * 10.0 ** (np.arange(n) / PER_DECADE), dtype=np.float64)


GRIDS: dict[str, F64] = {test: _grid(*GRID_RANGE[test]) for test in TESTS}
"""The threshold grid of each test of :data:`~cartpend_ros.core.detection.TESTS`."""


@dataclass(frozen=True)
class RunDetection:
    """One run reduced to its detection on the grids (module docstring).

    ``false_alarms[test]`` (G,) counts the alarm onsets before the window (the whole run
    without one); ``delay_steps[test]`` (G,) is the first alarmed row of the window minus its
    first row, -1 when missed or without a window; ``hours`` the hours before the window.
    """

    label: str
    has_window: bool
    hours: float
    dt: float
    false_alarms: dict[str, NDArray[np.int32]]
    delay_steps: dict[str, NDArray[np.int32]]


def statistic(result_stats: Mapping[str, np.ndarray], test: str) -> F64:
    """The series a test compares with its threshold: chi2, cusum, |sigma_hat|."""
    s = np.asarray(result_stats[test], dtype=np.float64)
    return np.abs(s) if test == 'sigma_hat' else s


def onset_counts(s: F64, grid: F64) -> NDArray[np.int32]:
    """For each h of ``grid``, the rows k with s_k > h and not s_(k-1) > h (row 0: s_0 > h);
    NaN is never above a threshold."""
    cur = np.where(np.isnan(s), -np.inf, s)
    prev = np.concatenate(([-np.inf], cur[:-1]))
    up = prev < cur  # only an upward step can start an alarm: h in [prev, cur)
    a = np.sort(prev[up])
    b = np.sort(cur[up])
    # onsets(h) = #{prev <= h} - #{cur <= h} over the upward steps
    counts = np.searchsorted(a, grid, side='right') - np.searchsorted(b, grid, side='right')
    return counts.astype(np.int32)


def first_exceedance(s: F64, grid: F64) -> NDArray[np.int32]:
    """For each h of ``grid``, the first index k with s_k > h (-1: none); NaN never exceeds."""
    if s.size == 0:
        return np.full(grid.size, -1, dtype=np.int32)
    run_max = np.maximum.accumulate(np.where(np.isnan(s), -np.inf, s))
    j = np.searchsorted(run_max, grid, side='right')
    return np.where(j < s.size, j, -1).astype(np.int32)


def run_detection(stats: Mapping[str, np.ndarray], window: tuple[int, int] | None, dt: float,
                  label: str = '') -> RunDetection:
    """Reduce a run's statistics (``chi2``, ``cusum``, ``sigma_hat`` series of one length) and
    its attack window [k_start, k_stop) (None: no attack) to a :class:`RunDetection`."""
    n = int(np.asarray(stats[TESTS[0]]).size)
    k0 = n if window is None else int(window[0])
    false: dict[str, NDArray[np.int32]] = {}
    delay: dict[str, NDArray[np.int32]] = {}
    for test in TESTS:
        s = statistic(stats, test)
        grid = GRIDS[test]
        false[test] = onset_counts(s[:k0], grid)
        if window is None:
            delay[test] = np.full(grid.size, -1, dtype=np.int32)
        else:
            delay[test] = first_exceedance(s[window[0]:window[1]], grid)
    return RunDetection(label, window is not None, k0 * dt / 3600.0, dt, false, delay)


# --- intervals ---------------------------------------------------------------------------

# scipy.special's functions, which scipy.stats' chi2, t and norm ppf call (the same bits), so
# that a sweep does not import scipy.stats (about 1.5 s here) for three quantiles.
def _chi2_ppf(q: float, dof: float) -> float:
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(dof / 2.0, q))


def _t_ppf(q: float, dof: int) -> float:
    from scipy.special import stdtrit

    return float(stdtrit(dof, q))


def poisson_interval(count: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Garwood) interval of a Poisson mean from one count."""
    a = 1.0 - level
    lo = 0.0 if count == 0 else 0.5 * _chi2_ppf(a / 2.0, 2.0 * count)
    hi = 0.5 * _chi2_ppf(1.0 - a / 2.0, 2.0 * count + 2.0)
    return lo, hi


def wilson_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion k / n (NaN for n = 0)."""
    if n == 0:
        return math.nan, math.nan
    from scipy.special import ndtri

    z = float(ndtri(1.0 - (1.0 - level) / 2.0))
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def rate_interval(counts: F64, hours: F64, level: float = 0.95) -> tuple[float, float, float]:
    """(rate, lo, hi) per hour of alarm counts over runs (module docstring)."""
    H = float(np.sum(hours))
    C = int(np.sum(counts))
    if H <= 0.0:
        return math.nan, math.nan, math.nan
    rate = C / H
    plo, phi = poisson_interval(C, level)
    lo, hi = plo / H, phi / H
    m = counts.size
    if m >= 2:
        resid = counts - rate * hours
        se = math.sqrt(float(np.sum(resid * resid)) / (m * (m - 1))) / (H / m)
        q = _t_ppf(1.0 - (1.0 - level) / 2.0, m - 1)
        lo, hi = min(lo, max(0.0, rate - q * se)), max(hi, rate + q * se)
    return rate, lo, hi


# --- curves -------------------------------------------------------------------------------

ROC_COLUMNS = ('test', 'label', 'threshold', 'false_rate', 'false_rate_lo', 'false_rate_hi',
               'detection_rate', 'detection_rate_lo', 'detection_rate_hi', 'delay_median',
               'delay_p90', 'delay_mean', 'delay_mean_lo', 'delay_mean_hi', 'n_positive',
               'n_negative', 'false_alarms', 'hours')
"""Columns of :func:`roc_rows` (rates per hour, delays in s)."""


def delay_summary(delays_s: F64, level: float = 0.95) -> tuple[float, float, float, float,
                                                                 float]:
    """(median, p90, mean, mean lo, mean hi) of detection delays in s (NaN when empty; the
    t interval's lower end clipped at 0)."""
    if delays_s.size == 0:
        return (math.nan,) * 5
    med = float(np.median(delays_s))
    p90 = float(np.quantile(delays_s, 0.9))
    mean = float(np.mean(delays_s))
    if delays_s.size < 2:
        return med, p90, mean, math.nan, math.nan
    se = float(np.std(delays_s, ddof=1)) / math.sqrt(delays_s.size)
    q = _t_ppf(1.0 - (1.0 - level) / 2.0, delays_s.size - 1)
    return med, p90, mean, max(0.0, mean - q * se), mean + q * se  # a delay is >= 0


def false_rates(negatives: Sequence[RunDetection], test: str
                ) -> tuple[F64, F64, F64, NDArray[np.int64], float]:
    """Per grid threshold of ``test``: (rate, lo, hi, counts, hours) of the negatives."""
    g = GRIDS[test].size
    if not negatives:
        nan = np.full(g, math.nan)
        return nan, nan, nan, np.zeros(g, dtype=np.int64), 0.0
    C = np.stack([r.false_alarms[test] for r in negatives]).astype(np.float64)  # (m, G)
    Hs = np.array([r.hours for r in negatives])
    out = np.array([rate_interval(C[:, j], Hs) for j in range(g)])
    return out[:, 0], out[:, 1], out[:, 2], C.sum(axis=0).astype(np.int64), float(Hs.sum())


def roc_rows(negatives: Sequence[RunDetection], positives: Sequence[RunDetection],
             label: str = '') -> list[dict[str, object]]:
    """The ROC of every test: one row per grid threshold (:data:`ROC_COLUMNS`), the
    false-alarm rate from ``negatives`` and the detection rate and delays from ``positives``
    (runs with a window), labelled ``label`` (e.g. the attack class)."""
    rows: list[dict[str, object]] = []
    pos = [r for r in positives if r.has_window]
    for test in TESTS:
        rate, lo, hi, counts, hours = false_rates(negatives, test)
        D = (np.stack([r.delay_steps[test] for r in pos]) if pos
             else np.empty((0, GRIDS[test].size), dtype=np.int32))
        dts = np.array([r.dt for r in pos])
        for j, h in enumerate(GRIDS[test]):
            hit = D[:, j] >= 0
            k = int(np.count_nonzero(hit))
            dlo, dhi = wilson_interval(k, len(pos))
            med, p90, mean, mlo, mhi = delay_summary(D[hit, j] * dts[hit])
            rows.append({
                'test': test, 'label': label, 'threshold': float(h),
                'false_rate': float(rate[j]), 'false_rate_lo': float(lo[j]),
                'false_rate_hi': float(hi[j]),
                'detection_rate': k / len(pos) if pos else math.nan,
                'detection_rate_lo': dlo, 'detection_rate_hi': dhi, 'delay_median': med,
                'delay_p90': p90, 'delay_mean': mean, 'delay_mean_lo': mlo,
                'delay_mean_hi': mhi, 'n_positive': len(pos), 'n_negative': len(negatives),
                'false_alarms': int(counts[j]), 'hours': hours})
    return rows


@dataclass(frozen=True)
class Calibration:
    """A test's threshold for a target false-alarm rate (per hour) on the negatives."""

    test: str
    target: float
    threshold: float
    rate: float
    rate_lo: float
    rate_hi: float
    conservative: float
    false_alarms: int
    hours: float
    runs: int

    def as_dict(self) -> dict[str, object]:
        """JSON-ready fields."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in self.__dict__.items()}


def calibrate(negatives: Sequence[RunDetection], target: float) -> dict[str, Calibration]:
    """Per test, the threshold of the grid for ``target`` false alarms per hour (module
    docstring); NaN when no grid threshold reaches it."""
    if not negatives:
        from cartpend_ros.core.errors import InputError

        msg = 'calibration needs attack-free runs (--attack-free, or samples without attack)'
        raise InputError(msg)
    out: dict[str, Calibration] = {}
    for test in TESTS:
        rate, lo, hi, counts, hours = false_rates(negatives, test)
        grid = GRIDS[test]
        j = _first_from_which(rate <= target)
        jc = _first_from_which(hi <= target)
        nan = math.nan
        out[test] = Calibration(
            test, float(target), float(grid[j]) if j >= 0 else nan,
            float(rate[j]) if j >= 0 else nan, float(lo[j]) if j >= 0 else nan,
            float(hi[j]) if j >= 0 else nan, float(grid[jc]) if jc >= 0 else nan,
            int(counts[j]) if j >= 0 else 0, hours, len(negatives))
    return out


def _first_from_which(ok: NDArray[np.bool_]) -> int:
    """The first index from which every entry of ``ok`` is True (-1: the last is False)."""
    if ok.size == 0 or not ok[-1]:
        return -1
    bad = np.flatnonzero(~ok)
    return int(bad[-1]) + 1 if bad.size else 0


def rate_at(negatives: Sequence[RunDetection], test: str, threshold: float
            ) -> tuple[float, float, float]:
    """(rate, lo, hi) per hour of the negatives at the grid threshold nearest ``threshold``."""
    j = int(np.argmin(np.abs(np.log(GRIDS[test] / threshold))))
    rate, lo, hi, _, _ = false_rates(negatives, test)
    return float(rate[j]), float(lo[j]), float(hi[j])
