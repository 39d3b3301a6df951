"""Statistics of a sweep: the mean and 95 % confidence interval of every metric, per group.

A **group** is the set of samples that share the values of the *group axes*; the other axes
replicate. By default the group axes are the grid axes when the sweep has random points (each
grid cell's N random points are its replications; every cell sees the same N points, so two
cells are a paired comparison), and none without random points (the whole sweep is one
group). ``--group-by NAME`` (repeatable, grid axes only) chooses them: ``--vary seed=lin(0, 49,
50) --vary ismc_controller.control=[ismc, lqr] --group-by ismc_controller.control`` gives two
groups of 50 seeds each.

For each group and metric, the sample is the metric's finite values over the samples that did
not fail: n, the mean, the standard deviation s (ddof = 1) and the two-sided Student t interval
**mean ± t(0.975, n − 1) · s / √n** (NaN when n < 2). It is an interval for the mean over the
design's distributions (independent draws), not a range of the values.

``--attack-free`` runs every sample a second time with ``fdi_attacker.attack.type: none``
(:func:`cartpend_ros.experiment.attack_free`) and adds, for the :data:`RATIO_METRICS`, the
metric divided by the same metric of that twin (``<metric>_vs_attack_free``): the attack's
effect on the same e(0), uncertainties and noise, which varies far less over the samples than
the metric itself.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from cartpend_ros.core.errors import InputError
from cartpend_ros.sweep.spec import Axis, format_value

if TYPE_CHECKING:
    from cartpend_ros.sweep.backends import SampleResult
    from cartpend_ros.sweep.design import Design

LEVEL = 0.95
"""Confidence level of the intervals."""

NAN = float('nan')


@dataclass(frozen=True)
class Interval:
    """n, mean, standard deviation (ddof 1) and the t interval [low, high] of one sample."""

    n: int
    mean: float
    std: float
    low: float
    high: float

    @property
    def half_width(self) -> float:
        """(high - low) / 2: the ± of ``mean ± half_width``."""
        return 0.5 * (self.high - self.low)


def t_interval(values: Sequence[float] | np.ndarray, level: float = LEVEL) -> Interval:
    """The Student t confidence interval of the mean of the finite ``values``.

    NaN and infinities are left out (n counts the rest); the mean is NaN for n = 0, the
    standard deviation and the interval NaN for n < 2.
    """
    from scipy.special import stdtrit  # what scipy.stats.t.ppf calls, without its 1.5 s import

    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return Interval(0, NAN, NAN, NAN, NAN)
    mean = float(np.mean(v))
    if n < 2:
        return Interval(1, mean, NAN, NAN, NAN)
    std = float(np.std(v, ddof=1))
    half = float(stdtrit(n - 1, 0.5 + 0.5 * level)) * std / math.sqrt(n)
    return Interval(n, mean, std, mean - half, mean + half)


def group_axes(design: Design, group_by: Sequence[str] | None = None) -> tuple[Axis, ...]:
    """The axes that define the groups (see the module docstring).

    Raises
    ------
    InputError
        A ``group_by`` name that is not a grid axis of the design.
    """
    if group_by is None:
        return design.grid_axes if design.random_axes else ()
    by_name = {a.name: a for a in design.axes}
    out: list[Axis] = []
    for name in group_by:
        a = by_name.get(name)
        if a is None:
            varied = ', '.join(by_name) or 'none'
            msg = f'--group-by {name}: not a --vary name of this sweep (varied: {varied})'
            raise InputError(msg)
        if a.is_random:
            msg = (f'--group-by {name}: a distribution gives every sample its own value; group '
                   'by a list or range axis')
            raise InputError(msg)
        if a not in out:
            out.append(a)
    return tuple(out)


def group_label(values: Mapping[str, object]) -> str:
    """``name=value, ...`` of a group, ``all`` for the one group of a sweep without group
    axes."""
    if not values:
        return 'all'
    return ', '.join(f'{k}={format_value(v)}' for k, v in values.items())


def groups(design: Design, results: Sequence[SampleResult],
           axes: Sequence[Axis]) -> list[tuple[dict[str, object], list[SampleResult]]]:
    """(group values, its samples) for every group, in the order of their first sample."""
    out: dict[tuple[str, ...], tuple[dict[str, object], list[SampleResult]]] = {}
    for r in results:
        values = design.values(r.index)
        key_values: dict[str, object] = {a.name: values[a.name] for a in axes}
        key = tuple(format_value(v) for v in key_values.values())
        out.setdefault(key, (key_values, []))[1].append(r)
    return list(out.values())


def statistics(design: Design, results: Sequence[SampleResult], metrics: Sequence[str],
               group_by: Sequence[str] | None = None
               ) -> list[tuple[dict[str, object], str, Interval]]:
    """(group values, metric, interval) for every group and metric (failed samples left
    out)."""
    axes = group_axes(design, group_by)
    rows = []
    for values, members in groups(design, results, axes):
        ok = [r for r in members if not r.failed]
        for m in metrics:
            rows.append((values, m, t_interval([float(r.metrics.get(m, NAN)) for r in ok])))
    return rows


def statistics_csv(rows: Sequence[tuple[dict[str, object], str, Interval]],
                   axes: Sequence[Axis]) -> str:
    """The text of statistics.csv: the group axes' values, metric, n, mean, std, ci_low,
    ci_high (floats with ``repr``; NaN as ``nan``)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    w.writerow([*(a.name for a in axes), 'metric', 'n', 'mean', 'std', 'ci95_low',
                'ci95_high'])
    for values, metric, iv in rows:
        w.writerow([*(format_value(values[a.name]) for a in axes), metric, iv.n,
                    *(format_value(x) for x in (iv.mean, iv.std, iv.low, iv.high))])
    return buf.getvalue()


# -- relative to the attack-free run of the same sample -----------------------------------------
RATIO_METRICS: tuple[str, ...] = (
    'e_x_rms', 'e_theta_rms', 'e_x_rms_settled', 'e_theta_rms_settled', 'e_x_max',
    'e_theta_max', 'e_x_ultimate_bound', 'e_theta_ultimate_bound', 'effort_energy',
    'chattering',
)
"""The metrics that ``--attack-free`` divides by the same metric of the attack-free twin."""


def ratios(metrics: Mapping[str, float], free: Mapping[str, float], suffix: str
           ) -> dict[str, float]:
    """``<m><suffix>`` = metrics[m] / free[m] for every :data:`RATIO_METRICS` key (NaN when
    either is missing, not finite, or the attack-free value is 0)."""
    out = {}
    for m in RATIO_METRICS:
        a, b = float(metrics.get(m, NAN)), float(free.get(m, NAN))
        ok = math.isfinite(a) and math.isfinite(b) and b != 0.0
        out[f'{m}{suffix}'] = a / b if ok else NAN
    return out


def with_ratios(results: Sequence[SampleResult], free: Sequence[SampleResult], suffix: str
                ) -> None:
    """Add the :func:`ratios` of each result to the attack-free result of the same sample
    (same position) to its metrics, in place; a failed twin gives NaN ratios."""
    from cartpend_ros.sweep.streamed import MetricRow

    for r, f in zip(results, free, strict=True):
        base = {} if f.failed else f.metrics
        r.metrics = MetricRow({**r.metrics, **ratios(r.metrics, base, suffix)})
