"""Figures of detection: a run's statistics against their thresholds (the run directory's
``fig7_detection.png``) and, over a sweep, the ROC curves and the delay against the
false-alarm rate (``roc.png``, ``detection_delay.png``). Same conventions as
:mod:`cartpend_ros.analysis.plots` (Agg canvas, no pyplot, the project's style)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cartpend_ros.analysis.plots import FigureOptions, figure_options, save_figure, styled
from cartpend_ros.core.detection import TESTS

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from cartpend_ros.core.detection import DetectionResult
    from cartpend_ros.core.params import Experiment

DETECTION_FIGURE = 'fig7_detection.png'
"""The run directory's detection figure (:func:`detection_figure`), after the paper's."""

TEST_LABELS = {'chi2': r'$\chi^2$ window sum', 'cusum': 'CUSUM $g$',
               'sigma_hat': r'$|\hat{\sigma}| = |\Psi(e)\hat{W}|$ (N)'}


def _canvas(nrows: int, ncols: int, size: tuple[float, float], *, sharex: bool = False
            ) -> tuple[Figure, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=sharex)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    return fig, axes


def detection_figure(d: DetectionResult, t: np.ndarray, window: tuple[int, int] | None,
                     exp: Experiment, path: Path, options: FigureOptions | None = None
                     ) -> Path:
    """Each test's statistic over time against its threshold (log scale), the attack window
    shaded and the alarms' onsets marked."""
    from cartpend_ros.analysis.detection import alarm_onsets
    from cartpend_ros.analysis.plots import escape_mathtext, run_label

    opts = figure_options() if options is None else options
    thresholds = {'chi2': d.config.chi2_threshold, 'cusum': d.config.cusum_threshold,
                  'sigma_hat': d.config.sigma_threshold}
    with styled(opts):
        fig, axes = _canvas(3, 1, (8.0, 6.6), sharex=True)
        for ax, test in zip(axes[:, 0], TESTS, strict=True):
            s = np.asarray(getattr(d, test), dtype=np.float64)
            s = np.abs(s) if test == 'sigma_hat' else s
            shown = np.where(s > 0.0, s, np.nan)
            ax.plot(t, shown, lw=0.9, color='C0', label=TEST_LABELS[test])
            ax.axhline(thresholds[test], color='C3', ls='--', lw=1.0,
                       label=f'threshold {thresholds[test]:g}')
            if window is not None:
                t1 = t[window[1] - 1] if window[1] - 1 < t.size else t[-1]
                ax.axvspan(t[window[0]], t1, color='C1', alpha=0.12, label='attack window')
            onsets = alarm_onsets(d.alarms[test])
            if onsets.size:
                ax.plot(t[onsets], np.full(onsets.size, thresholds[test]), 'v', color='C3',
                        ms=5, label=f'alarm ({onsets.size} onsets)')
            if np.any(np.isfinite(shown)):
                ax.set_yscale('log')
            ax.set_ylabel(test)
            ax.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize='small',
                      borderaxespad=0.0)
        axes[-1, 0].set_xlabel('time t (s)')
        fig.suptitle('Detection: statistics, thresholds and alarms\n'
                     f'{escape_mathtext(run_label(exp))}', fontsize='medium')
        path.parent.mkdir(parents=True, exist_ok=True)
        return save_figure(fig, path, opts)


def _by(rows: Sequence[Mapping[str, object]], test: str) -> dict[str, list[Mapping[str, object]]]:
    """The rows of ``test`` per attack class, from the grid threshold with the highest
    false-alarm rate up: below it the test is in alarm nearly all the time, and counting alarm
    onsets gives fewer, not more, false alarms (the curve would turn back)."""
    out: dict[str, list[Mapping[str, object]]] = {}
    for r in rows:
        if r['test'] == test:
            out.setdefault(str(r['label']), []).append(r)
    for label, mine in out.items():
        far = _col(mine, 'false_rate')
        if np.any(np.isfinite(far)):
            out[label] = mine[int(np.nanargmax(far)):]
    return out


def _col(rows: Sequence[Mapping[str, object]], key: str) -> np.ndarray:
    return np.array([float(r[key]) for r in rows], dtype=np.float64)  # type: ignore[arg-type]


def roc_figure(rows: Sequence[Mapping[str, object]], path: Path,
               configured: Mapping[str, float | None] | None = None,
               options: FigureOptions | None = None,
               calibrated: Mapping[str, float | None] | None = None) -> Path:
    """Per test, detection rate against false alarms per hour as the threshold varies, one
    curve per attack class (95 % Wilson band); the configured threshold marked (open circle),
    and the calibrated one (cross)."""
    opts = figure_options() if options is None else options
    with styled(opts):
        fig, axes = _canvas(1, len(TESTS), (11.0, 3.8))
        for ax, test in zip(axes[0], TESTS, strict=True):
            for i, (label, mine) in enumerate(_by(rows, test).items()):
                far = _col(mine, 'false_rate')
                det = _col(mine, 'detection_rate')
                if not np.any(np.isfinite(det)):
                    continue
                x = np.maximum(far, _floor(rows))
                ax.plot(x, det, color=f'C{i}', label=label or 'all')
                ax.fill_between(x, _col(mine, 'detection_rate_lo'),
                                _col(mine, 'detection_rate_hi'), color=f'C{i}', alpha=0.15,
                                lw=0)
                for marks, style in ((configured, 'o'), (calibrated, 'x')):
                    h = (marks or {}).get(test)
                    if h:
                        j = int(np.argmin(np.abs(np.log(_col(mine, 'threshold') / h))))
                        ax.plot(x[j], det[j], style, color=f'C{i}', ms=6, mfc='none')
            ax.set_xscale('log')
            ax.set_ylim(-0.03, 1.03)
            ax.set_xlabel('false alarms per hour')
            ax.set_title(TEST_LABELS[test], fontsize='small')
        return _finish(fig, axes, 'detection rate',
                       'ROC: detection rate against false-alarm rate (circle: configured '
                       'threshold; cross: calibrated; a zero rate drawn at the left edge)',
                       path, opts)


def _finish(fig: Figure, axes: Any, ylabel: str, title: str, path: Path,
            opts: FigureOptions) -> Path:
    """The per-test panels' common end: the y label, one legend of the attack classes, the
    title, the file."""
    axes[0, 0].set_ylabel(ylabel)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc='outside right upper', fontsize='small')
    fig.suptitle(title, fontsize='medium')
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, path, opts)


def _floor(rows: Sequence[Mapping[str, object]]) -> float:
    """Where a false-alarm rate of 0 is drawn on the log axis: a tenth of the smallest rate
    the negatives can show (one alarm over all their hours)."""
    hours = max((float(r['hours']) for r in rows), default=0.0)  # type: ignore[arg-type]
    return 0.1 / hours if hours > 0.0 else 1e-3


def delay_figure(rows: Sequence[Mapping[str, object]], path: Path,
                 configured: Mapping[str, float | None] | None = None,
                 options: FigureOptions | None = None) -> Path:
    """Per test, the detection delay (median; 90th percentile dashed) against the false-alarm
    rate, one curve per attack class."""
    opts = figure_options() if options is None else options
    with styled(opts):
        fig, axes = _canvas(1, len(TESTS), (11.0, 3.8))
        for ax, test in zip(axes[0], TESTS, strict=True):
            for i, (label, mine) in enumerate(_by(rows, test).items()):
                far = np.maximum(_col(mine, 'false_rate'), _floor(rows))
                med = _col(mine, 'delay_median')
                if not np.any(np.isfinite(med)):
                    continue
                ax.plot(far, med, color=f'C{i}', label=label or 'all')
                ax.plot(far, _col(mine, 'delay_p90'), color=f'C{i}', ls='--', lw=0.8)
            ax.set_xscale('log')
            if any(math.isfinite(v) and v > 0 for v in
                   (float(r['delay_median']) for r in rows if r['test'] == test)):  # type: ignore
                ax.set_yscale('log')
            ax.set_xlabel('false alarms per hour')
            ax.set_title(TEST_LABELS[test], fontsize='small')
        return _finish(fig, axes, 'detection delay (s)',
                       'Detection delay against false-alarm rate (median solid, 90th '
                       'percentile dashed)', path, opts)
