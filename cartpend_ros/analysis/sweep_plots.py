"""Figures of a sweep (``cartpend sweep``): the metrics of every sample against the design.

- one grid axis, no distribution: each plotted metric against the parameter
  (``sweep_<NAME>.png``);
- two grid axes, no distribution: a heat map per metric (``heatmap_<metric>.png``) and, when one
  axis is numeric and the other has at most 8 values, the metrics against the numeric axis with
  one line per value of the other (``sweep_<NAME>.png``);
- distributions: histograms of the metrics (``histograms.png``) and the first metric against
  each drawn parameter (``scatter_<metric>.png``);
- otherwise (three or more grid axes): histograms.

The design and its results are read through the small protocols below (what
:class:`cartpend_ros.sweep.Design` and :class:`cartpend_ros.sweep.SampleResult` provide), so
this module does not import the sweep. matplotlib is imported inside the functions, with the Agg
canvas and no pyplot, as in :mod:`cartpend_ros.analysis.plots`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from cartpend_ros.analysis.plots import escape_mathtext
from cartpend_ros.analysis.rundir import safe_name

if TYPE_CHECKING:
    from cartpend_ros.experiment import Scalar

PLOT_METRICS: tuple[str, ...] = (
    'e_x_rms_settled', 'e_theta_rms_settled', 'e_x_max', 'effort_energy', 'chattering',
    'w_rel_err_final',
)
"""Metrics drawn in the summary figures (all of them are in samples.csv)."""

_DPI = 110
_SUBSCRIPTS = str.maketrans('0123456789', '₀₁₂₃₄₅₆₇₈₉')
_INDEX = re.compile(r'\[([0-9]+)\]')


def one_based(name: str) -> str:
    """A parameter name as the paper writes it: ``fdi_attacker.attack.W[1]`` (the override
    syntax, 0-based) becomes ``fdi_attacker.attack.W₂`` (1-based, as W₂ in the text)."""
    return _INDEX.sub(lambda m: str(int(m.group(1)) + 1).translate(_SUBSCRIPTS), name)


class SweepAxis(Protocol):
    """What a figure reads of one ``--vary`` axis."""

    @property
    def name(self) -> str: ...
    @property
    def kind(self) -> str: ...
    @property
    def values(self) -> tuple[Scalar, ...] | None: ...
    @property
    def texts(self) -> tuple[str, ...]: ...
    @property
    def size(self) -> int: ...
    @property
    def numeric(self) -> bool: ...
    def label(self) -> str: ...


class SweepDesign(Protocol):
    """What a figure reads of the design."""

    @property
    def config(self) -> str: ...
    @property
    def size(self) -> int: ...
    @property
    def grid_axes(self) -> Sequence[SweepAxis]: ...
    @property
    def random_axes(self) -> Sequence[SweepAxis]: ...
    def values(self, i: int) -> Mapping[str, Scalar]: ...


class SweepResult(Protocol):
    """What a figure reads of one sample's result."""

    @property
    def index(self) -> int: ...
    @property
    def metrics(self) -> Mapping[str, float]: ...


def metric_unit(name: str) -> str:
    """The unit of a metric (docs/metrics.md); ``-`` for a dimensionless or unknown one."""
    from cartpend_ros.analysis.metrics import METRICS

    if name in METRICS:
        return METRICS[name][0]
    return 'N' if re.fullmatch(r'w_hat_[0-9]+_final', name) else '-'


def metric_label(name: str) -> str:
    """Axis label of a metric: the name and the unit."""
    unit = metric_unit(name)
    return f'{name} ({unit})' if unit != '-' else name


def metric_values(results: Sequence[SweepResult], name: str) -> np.ndarray:
    """(len(results),) the metric ``name`` of each result, NaN where it has none."""
    return np.array([r.metrics.get(name, math.nan) for r in results], dtype=np.float64)


def plotted_metrics(results: Sequence[SweepResult]) -> list[str]:
    """The :data:`PLOT_METRICS` with a finite value in some result."""
    return [m for m in PLOT_METRICS if np.any(np.isfinite(metric_values(results, m)))]


def write_figures(design: SweepDesign, results: Sequence[SweepResult], outdir: Path
                  ) -> list[Path]:
    """The summary figures (see the module docstring) as PNG files in ``outdir`` (created if
    needed); returns the files written, none for fewer than 2 results."""
    if len(results) < 2:
        return []
    outdir.mkdir(parents=True, exist_ok=True)
    metrics = plotted_metrics(results)
    if not metrics:
        return []
    grid = design.grid_axes
    files: list[Path] = []
    ordered = sorted(results, key=lambda r: r.index)
    complete = len(ordered) == design.size
    if complete and not design.random_axes and len(grid) == 1:
        files.append(_plot_1d(design, ordered, metrics, outdir))
    elif complete and not design.random_axes and len(grid) == 2:
        files += _plot_2d(design, ordered, metrics, outdir)
    else:
        files.append(_plot_hist(design, ordered, metrics, outdir))
        if design.random_axes:
            files.append(_plot_scatter(design, ordered, metrics[0], outdir))
    return files


MARGINS_IN: tuple[float, float, float, float] = (0.8, 0.25, 0.6, 0.6)
"""Margins of the distribution figures (histograms, scatter), inches: left, right, bottom (the
x label under the ticks), top (the title over an axis' offset text)."""

GAPS_IN: tuple[float, float] = (0.8, 0.7)
"""Gaps between their panels, inches: across (the next panel's y label and ticks) and down
(the x label of the panel above)."""


def _figure(nrows: int = 1, ncols: int = 1, *, width: float = 8.0, height: float = 3.4,
            fixed: bool = False) -> tuple[Any, Any]:
    """A figure of ``nrows`` x ``ncols`` panels, ``height`` inches each. ``fixed``: the panels
    placed at the fixed margins and gaps above (for figures whose labels are the metrics' and
    the parameters' names), not by matplotlib's constrained layout, which measures every text
    first (the two figures of a random sweep of 1,000 samples: 0.32 s constrained, 0.19 s
    fixed, matplotlib's import aside)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height * nrows), layout=None if fixed else 'constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    if fixed:
        w, h = fig.get_size_inches()
        left, right, bottom, top = MARGINS_IN
        across, down = GAPS_IN
        panel_w = (w - left - right - (ncols - 1) * across) / ncols
        panel_h = (h - bottom - top - (nrows - 1) * down) / nrows
        fig.subplots_adjust(left=left / w, right=1.0 - right / w, bottom=bottom / h,
                            top=1.0 - top / h, wspace=across / panel_w, hspace=down / panel_h)
        for ax in axes.flat:
            # ticks of metrics far from 1 (an RMS of 1e-5 rad, an energy of 1e6) as a power
            # of ten over the axis, not as labels too long for the panel; in plain text (as
            # mathtext, every tick label is parsed: 0.13 s, what the fixed margins saved)
            ax.ticklabel_format(style='sci', scilimits=(-3, 4), useMathText=False)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    return fig, axes


def _ticks(ax: Any, axis: SweepAxis, which: str) -> None:
    assert axis.values is not None
    labels = [t if not isinstance(v, float) else f'{v:.4g}'
              for v, t in zip(axis.values, axis.texts, strict=True)]
    step = max(1, len(labels) // 12)
    pos = list(range(0, len(labels), step))
    if which == 'x':
        ax.set_xticks(pos, [labels[p] for p in pos], rotation=45 if len(labels) > 6 else 0)
    else:
        ax.set_yticks(pos, [labels[p] for p in pos])


def _plot_1d(design: SweepDesign, results: Sequence[SweepResult], metrics: list[str],
             outdir: Path) -> Path:
    axis = design.grid_axes[0]
    assert axis.values is not None
    fig, axes = _figure(len(metrics), 1, height=2.6)
    x: Any = list(axis.values) if axis.numeric else list(range(axis.size))
    for ax, m in zip(axes[:, 0], metrics, strict=True):
        y = metric_values(results, m)
        ax.plot(x, y, 'o-', ms=4)
        finite = y[np.isfinite(y)]
        if finite.size and float(finite.min()) >= 0.0:
            ax.set_ylim(bottom=0.0)  # a non-negative metric from 0: no exaggerated gaps
        ax.set_ylabel(escape_mathtext(metric_label(m)), fontsize='small')
        if axis.kind == 'log':
            ax.set_xscale('log')
        if not axis.numeric:
            _ticks(ax, axis, 'x')
    axes[-1, 0].set_xlabel(escape_mathtext(one_based(axis.label())))
    fig.suptitle(escape_mathtext(f'metrics against {one_based(axis.name)}'))
    path = outdir / f'sweep_{safe_name(axis.name)}.png'
    fig.savefig(path, dpi=_DPI)
    return path


def _plot_2d(design: SweepDesign, results: Sequence[SweepResult], metrics: list[str],
             outdir: Path) -> list[Path]:
    a0, a1 = design.grid_axes
    files: list[Path] = []
    for m in metrics:
        Z = metric_values(results, m).reshape(a0.size, a1.size)
        fig, axes = _figure(width=7.0, height=max(3.4, 0.35 * a0.size + 1.5))
        ax = axes[0, 0]
        ax.grid(False)
        im = ax.imshow(Z, origin='lower', aspect='auto', cmap='viridis',
                       interpolation='nearest')
        _ticks(ax, a1, 'x')
        _ticks(ax, a0, 'y')
        ax.set_xlabel(escape_mathtext(one_based(a1.label())))
        ax.set_ylabel(escape_mathtext(one_based(a0.label())))
        cbar = fig.colorbar(im, ax=ax)
        cbar.set_label(escape_mathtext(metric_label(m)))
        if Z.size <= 120:
            finite = Z[np.isfinite(Z)]
            mid = float(np.median(finite)) if finite.size else 0.0
            for (r, c), v in np.ndenumerate(Z):
                ax.text(c, r, '—' if not math.isfinite(v) else f'{v:.3g}', ha='center',
                        va='center', fontsize=7, color='white' if v < mid else 'black')
        ax.set_title(escape_mathtext(f'{m}: {a0.name} × {a1.name}'), fontsize='medium')
        path = outdir / f'heatmap_{safe_name(m)}.png'
        fig.savefig(path, dpi=_DPI)
        files.append(path)
    # Lines: a numeric axis on x (the longer one), one line per value of the other.
    xa, la = (a0, a1) if a0.numeric and (a0.size >= a1.size or not a1.numeric) else (a1, a0)
    if xa.numeric and la.size <= 8:
        assert xa.values is not None
        fig, axes = _figure(len(metrics), 1, height=2.6)
        for ax, m in zip(axes[:, 0], metrics, strict=True):
            Z = metric_values(results, m).reshape(a0.size, a1.size)
            if xa is a1:
                Z = Z.T  # rows follow the x axis, columns the lines
            for j, text in enumerate(la.texts):
                ax.plot(list(xa.values), Z[:, j], 'o-', ms=3,
                        label=escape_mathtext(f'{one_based(la.name)} = {text}'))
            ax.set_ylabel(escape_mathtext(metric_label(m)), fontsize='small')
            if xa.kind == 'log':
                ax.set_xscale('log')
        axes[0, 0].legend(fontsize='small', loc='best')
        axes[-1, 0].set_xlabel(escape_mathtext(one_based(xa.label())))
        fig.suptitle(escape_mathtext(f'{Path(design.config).stem}: metrics against {xa.name}'))
        path = outdir / f'sweep_{safe_name(xa.name)}.png'
        fig.savefig(path, dpi=_DPI)
        files.append(path)
    return files


def _plot_hist(design: SweepDesign, results: Sequence[SweepResult], metrics: list[str],
               outdir: Path) -> Path:
    ncols = 2
    nrows = math.ceil(len(metrics) / ncols)
    fig, axes = _figure(nrows, ncols, width=9.0, height=2.8, fixed=True)
    for k, ax in enumerate(axes.flat):
        if k >= len(metrics):
            ax.set_visible(False)
            continue
        m = metrics[k]
        v = metric_values(results, m)
        finite = v[np.isfinite(v)]
        # the bars as one filled outline (np.histogram's counts, what ax.hist draws as one
        # patch per bin at several times the cost)
        counts, edges = np.histogram(finite, bins=min(50, max(5, int(np.sqrt(finite.size)))))
        ax.stairs(counts, edges, fill=True, color='tab:blue', alpha=0.8)
        ax.set_xlabel(escape_mathtext(metric_label(m)), fontsize='small')
        ax.set_ylabel('samples')
        if finite.size < v.size:
            ax.set_title(f'{v.size - finite.size} non-finite left out', fontsize='small')
    fig.suptitle(escape_mathtext(f'{Path(design.config).stem}: distribution of the metrics '
                                 f'over {len(results)} samples'))
    path = outdir / 'histograms.png'
    fig.savefig(path, dpi=_DPI)
    return path


def _plot_scatter(design: SweepDesign, results: Sequence[SweepResult], metric: str,
                  outdir: Path) -> Path:
    axes_r = design.random_axes
    fig, axes = _figure(1, len(axes_r), width=4.2 * len(axes_r), height=3.4, fixed=True)
    y = metric_values(results, metric)
    for ax, a in zip(axes[0], axes_r, strict=True):
        x = np.array([float(design.values(r.index)[a.name]) for r in results])
        ax.plot(x, y, '.', ms=3, alpha=0.6)
        ax.set_xlabel(escape_mathtext(one_based(a.label())))
        ax.set_ylabel(escape_mathtext(metric_label(metric)))
    fig.suptitle(escape_mathtext(f'{Path(design.config).stem}: {metric} against the drawn '
                                 'parameters'))
    path = outdir / f'scatter_{safe_name(metric)}.png'
    fig.savefig(path, dpi=_DPI)
    return path
