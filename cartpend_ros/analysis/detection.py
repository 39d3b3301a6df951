"""Detection metrics of a run (issue 15 item 4): what detection papers report, per test.

For each test of :data:`~cartpend_ros.core.detection.TESTS` (``chi2``, ``cusum``,
``sigma_hat``), from the per-row alarms of :func:`~cartpend_ros.core.detection.detect` and the
attack window [k_start, k_stop) (the rows where the table's ``attack_active`` is 1; without
that column, ``fdi_attacker.attack.start`` / ``stop`` in whole steps, as the attacker counts
them):

=======================  ====  ==========================================================
``<test>_first_alarm``   s     t of the first alarmed row - t_0 (NaN: never)
``<test>_delay``         s     detection delay: (k_det - k_start) dt, k_det the first alarmed
                               row in the window (NaN: no window, or missed). An alarm still
                               standing from before the window counts at k_start (delay 0);
                               the false alarms show it. The model residual of row k sees the
                               attack of step k-1, so its delay is at least dt.
``<test>_missed``        -     1 if the window has no alarmed row, 0 if it has one, NaN
                               without a window (attack type none)
``<test>_false_alarms``  -     alarm onsets (a row alarmed whose previous row was not; row 0
                               alarmed counts) before k_start; the whole run without a window
``<test>_false_rate``    1/h   false alarms per hour of the rows before k_start (NaN when the
                               window opens at row 0)
=======================  ====  ==========================================================

A run directory (:func:`~cartpend_ros.analysis.rundir.write_run_dir`) appends these keys to
``metrics.json`` after those of :func:`~cartpend_ros.analysis.metrics.compute_metrics`, gives
them a section of ``report.md`` and draws ``figures/fig7_detection.png``
(:func:`detection_of_run`), unless the experiment's ``attack_detector`` is disabled.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from cartpend_ros.core.detection import TESTS, DetectionResult

if TYPE_CHECKING:
    from cartpend_ros.core.detection import DetectorConfig
    from cartpend_ros.core.params import Experiment

NAN = float('nan')

DETECTION_METRICS: dict[str, tuple[str, str]] = {
    f'{test}_{key}': (unit, f'{test}: {meaning}')
    for test in TESTS
    for key, unit, meaning in (
        ('first_alarm', 's', 'time of the first alarm after t_0'),
        ('delay', 's', 'first alarm in the attack window minus its opening'),
        ('missed', '-', '1 if no alarm in the attack window, 0 if detected'),
        ('false_alarms', '-', 'alarm onsets before the attack window opens'),
        ('false_rate', '1/h', 'false alarms per hour before the attack window opens'),
    )
}
"""Every key of :func:`detection_metrics`, in output order -> (unit, one-line meaning)."""


def attack_window(columns: Mapping[str, np.ndarray], exp: Experiment, n: int
                  ) -> tuple[int, int] | None:
    """Rows [k_start, k_stop) of the attack window of a table of ``n`` rows, None if the attack
    never opens in it (type none, or a start after the run)."""
    if 'attack_active' in columns:
        active = np.flatnonzero(np.asarray(columns['attack_active'], dtype=np.float64) != 0.0)
        if active.size == 0:
            return None
        return int(active[0]), int(active[-1]) + 1
    a = exp.fdi_attacker.attack
    if a.type == 'none':
        return None
    dt_ns = exp.dt_ns
    k_start = round(a.start * 1e9) // dt_ns
    k_stop = n if a.stop < 0 else min(n, round(a.stop * 1e9) // dt_ns)
    return (k_start, k_stop) if k_start < k_stop else None


def alarm_onsets(alarm: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Rows where an alarm starts: alarmed, and the previous row not (row 0 if alarmed)."""
    a = np.asarray(alarm, dtype=bool)
    prev = np.concatenate(([False], a[:-1]))
    out: NDArray[np.int64] = np.flatnonzero(a & ~prev)
    return out


def detection_metrics(result: DetectionResult, columns: Mapping[str, np.ndarray],
                      exp: Experiment) -> dict[str, float]:
    """The keys of :data:`DETECTION_METRICS` for one run (module docstring).

    Parameters
    ----------
    result : :func:`~cartpend_ros.core.detection.detect` of ``columns``.
    columns : the run table (``attack_active`` is read when present).
    exp : the experiment of the run (dt, and the attack window without ``attack_active``).
    """
    dt = float(result.dt)
    n = result.z.size
    window = attack_window(columns, exp, n)
    k_start = window[0] if window is not None else n
    m: dict[str, float] = {}
    for test in TESTS:
        alarm = result.alarms[test]
        first = result.first_alarm[test]
        m[f'{test}_first_alarm'] = NAN if first is None else first * dt
        if window is None:
            m[f'{test}_delay'] = m[f'{test}_missed'] = NAN
        else:
            hits = np.flatnonzero(alarm[window[0]:window[1]])
            m[f'{test}_delay'] = float(hits[0]) * dt if hits.size else NAN
            m[f'{test}_missed'] = 0.0 if hits.size else 1.0
        onsets = alarm_onsets(alarm)
        count = int(np.count_nonzero(onsets < k_start))
        m[f'{test}_false_alarms'] = float(count)
        hours = k_start * dt / 3600.0
        m[f'{test}_false_rate'] = count / hours if hours > 0.0 else NAN
    return m


def detection_table(metrics: Mapping[str, float]) -> list[str]:
    """Markdown lines of a table, one row per test, of :func:`detection_metrics`' values
    ("—" for NaN), for a report section."""
    def cell(v: float) -> str:
        return '—' if math.isnan(v) else f'{v:.6g}'

    keys = ('first_alarm', 'delay', 'missed', 'false_alarms', 'false_rate')
    lines = ['| test | first alarm (s) | delay (s) | missed | false alarms | false alarms '
             '(1/h) |', '|---|---:|---:|---:|---:|---:|']
    for test in TESTS:
        vals = ' | '.join(cell(metrics.get(f'{test}_{k}', NAN)) for k in keys)
        lines.append(f'| `{test}` | {vals} |')
    return lines


def detector_config(exp: Experiment) -> DetectorConfig:
    """The detector of ``exp``: its ``attack_detector`` section."""
    from cartpend_ros.core.detection import DetectorConfig

    return DetectorConfig.of(exp)


def detection_of_run(columns: Mapping[str, np.ndarray], exp: Experiment
                     ) -> tuple[DetectionResult, dict[str, float]] | None:
    """The detector of a run table and its metrics (:func:`detection_metrics`): the table's
    detector columns when it has them (what the ``attack_detector`` node published, or what
    ``simulate`` computed with the same function), else the detector run over the table's
    inputs; None when the experiment's detector is disabled.

    Raises
    ------
    InputError
        The table lacks a column the detector reads.
    """
    from cartpend_ros.core.columns import DETECTOR_COLUMNS
    from cartpend_ros.core.detection import detect, recorded_detection

    cfg = detector_config(exp)
    if not cfg.enabled:
        return None
    recorded = all(c in columns for c in DETECTOR_COLUMNS) and bool(
        np.isfinite(np.asarray(columns['detector_z'], dtype=np.float64)).any())
    # what the node published (a bag's table) or the core computed (simulate's), else the
    # detector run over the table's inputs now
    result = recorded_detection(columns, exp) if recorded else detect(columns, exp, cfg)
    return result, detection_metrics(result, columns, exp)


def detection_section(result: DetectionResult, metrics: Mapping[str, float],
                      exp: Experiment) -> list[str]:
    """report.md's detection section: the thresholds, the table, a sentence per test."""
    c = result.config
    lines = ['## Detection', '',
             'The defender\'s tests on what the controller saw and sent (docs/metrics.md, '
             f'"Detection"): chi2 window of {c.window} steps, threshold {c.chi2_threshold:g}; '
             f'CUSUM drift {c.cusum_drift:g}, threshold {c.cusum_threshold:g}; |sigma_hat| '
             f'threshold {c.sigma_threshold:g} N. Times in s from t_0; false alarms before '
             'the attack window opens (the whole run without an attack).', '',
             *detection_table(metrics), '']
    if exp.fdi_attacker.attack.type != 'none':
        seen = [t for t in TESTS if metrics.get(f'{t}_missed') == 0.0]
        missed = [t for t in TESTS if metrics.get(f'{t}_missed') == 1.0]
        if seen:
            lines.append('Detected by ' + ', '.join(f'`{t}`' for t in seen) + '.')
        if missed:
            lines.append('Missed by ' + ', '.join(f'`{t}`' for t in missed) +
                         ' (no alarm while the attack was active).')
        lines.append('')
    return lines
