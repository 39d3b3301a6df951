"""The files of a sweep: samples.csv, sweep.json, summary.md and the figures.

``samples.csv`` has one row per sample: ``index``, the varied values, ``failed`` (0/1) and every
metric of docs/metrics.md, values written with :func:`format_value` (floats with ``repr``, so
they read back to the same doubles). ``sweep.json`` holds the design, the run facts, the
failures, the graph checks, the figures, the versions and the command line; ``summary.md`` the
same for a reader, with min / median / max of the main metrics and their mean and 95 %
confidence interval per group; ``statistics.csv`` the mean and interval of every metric, per
group (:mod:`cartpend_ros.sweep.stats`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import platform
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cartpend_ros.sweep.backends import SampleResult
from cartpend_ros.sweep.design import Design
from cartpend_ros.sweep.replay import GRAPH_TOLERANCE, GraphCheck
from cartpend_ros.sweep.spec import Axis, format_value

RATIO_SUFFIX = '_vs_attack_free'
"""Suffix of a metric divided by the same metric of the sample's attack-free twin
(``--attack-free``, :func:`cartpend_ros.sweep.command.run_sweep`)."""


def metric_names(results: Sequence[SampleResult]) -> list[str]:
    """Every metric key, in first-seen order (``w_hat_<i>_final`` vary with the features)."""
    from cartpend_ros.sweep.streamed import first_keys

    return first_keys([r.metrics for r in results])


def samples_csv(design: Design, results: Sequence[SampleResult]) -> str:
    """The text of samples.csv: index, the varied values, failed, every metric."""
    buf = io.StringIO()
    _write_samples(buf, design, results)
    return buf.getvalue()


def _write_samples(f: io.TextIOBase | Any, design: Design,
                   results: Sequence[SampleResult]) -> None:
    # row by row into f: the file is never held in memory whole (100,000 samples: 160 MB)
    metrics = metric_names(results)
    w = csv.writer(f, lineterminator='\n')
    w.writerow(['index', *(a.name for a in design.axes), 'failed', *metrics])
    for r in results:
        values = design.values(r.index)
        w.writerow([r.index, *(format_value(values[a.name]) for a in design.axes),
                    int(r.failed), *(format_value(float(r.metrics.get(m, math.nan)))
                                     for m in metrics)])


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {'python': platform.python_version(), 'platform': platform.platform()}
    for dist in ('cartpend_ros', 'numpy', 'numba', 'scipy', 'matplotlib', 'dask',
                 'distributed'):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = 'not installed'
    return out


def _axis_values(a: Axis) -> str:
    """The values column of summary.md's design table (the first 12)."""
    if a.values is None:
        return 'drawn per random point'
    shown = [t if not isinstance(v, float) else f'{v:.6g}'
             for v, t in zip(a.values[:12], a.texts[:12], strict=True)]
    return ', '.join(shown) + (' …' if a.size > 12 else '')


def summary_md(design: Design, results: Sequence[SampleResult], facts: Mapping[str, Any],
               figures: Sequence[Path], checks: Sequence[GraphCheck], outdir: Path, *,
               group_by: Sequence[str] | None = None) -> str:
    """The text of summary.md."""
    from cartpend_ros.analysis.report import fmt
    from cartpend_ros.analysis.sweep_plots import (
        PLOT_METRICS,
        metric_unit,
        metric_values,
        plotted_metrics,
    )

    failed = [r for r in results if r.failed]
    lines = [f'# Sweep of {design.config}', '']
    lines += ['## Design', '', '| parameter | SPEC | unit | values |', '|---|---|---|---|']
    for a in design.axes:
        lines.append(f'| `{a.name}` | `{a.text}` | {a.unit} | {_axis_values(a)} |')
    shape = ' × '.join(str(s) for s in design.grid_shape) or 'no grid'
    lines += ['', f'Grid {shape}; random points {design.n_random if design.random_axes else 0}'
              f' (seed {design.seed}); {design.size} samples in the design, '
              f'{len(results)} run.']
    if design.fixed:
        lines.append('Fixed: ' + ', '.join(f'`{k}={format_value(v)}`'
                                           for k, v in design.fixed.items()) + '.')
    lines += ['', f'Backend: {facts.get("backend")}, chunks of {facts.get("chunk_size")}, '
              f'{facts.get("wall_s", math.nan):.1f} s wall, '
              f'{facts.get("sim_s_per_wall_s", math.nan):.0f} simulated s per wall s.', '']
    lines += [f'Failed (non-finite) samples: {len(failed)}.']
    for r in failed[:20]:
        lines.append(f'- sample {r.index}: {r.message}')
    if len(failed) > 20:
        lines.append(f'- … and {len(failed) - 20} more (samples.csv, column failed)')
    metrics = plotted_metrics(results) or [m for m in PLOT_METRICS if m in metric_names(results)]
    if metrics:
        lines += ['', '## Metrics over the samples', '',
                  '| metric | unit | min | median | max | best sample |',
                  '|---|---|---|---|---|---|']
        for m in metrics:
            v = metric_values(results, m)
            ok = np.isfinite(v)
            if not np.any(ok):
                continue
            best = results[int(np.nanargmin(np.where(ok, v, np.nan)))].index
            lines.append(f'| `{m}` | {metric_unit(m)} | {fmt(float(np.min(v[ok])))} | '
                         f'{fmt(float(np.median(v[ok])))} | {fmt(float(np.max(v[ok])))} | '
                         f'{best} |')
    lines += _statistics_md(design, results, metrics, group_by)
    if figures:
        lines += ['', '## Figures', '']
        for f in figures:
            rel = f.relative_to(outdir).as_posix()
            lines += [f'![{f.stem}]({rel})', '']
    if checks:
        lines += ['', f'## ROS 2 graph replays (tolerance {GRAPH_TOLERANCE:g})', '',
                  '| sample | match | max abs diff | worst column | note |',
                  '|---|---|---|---|---|']
        for c in checks:
            note = c.message.splitlines()[0] if c.message else ''
            lines.append(f'| {c.index} | {"yes" if c.ok else "NO"} | {c.max_abs_diff:.3g} | '
                         f'{c.worst_column or "—"} | {note} |')
    lines += ['', '## Re-running one sample', '',
              'Sample i is fixed by the design and the seed: `cartpend sweep` with the same '
              'arguments and `--only i` recomputes it alone, and `cartpend sim '
              f'{design.config}` with `--set NAME=value` for the values of its row in '
              'samples.csv (and the fixed values above) gives the same run.', '']
    return '\n'.join(lines) + '\n'


def _statistics_md(design: Design, results: Sequence[SampleResult], metrics: Sequence[str],
                   group_by: Sequence[str] | None) -> list[str]:
    """summary.md's table of means and 95 % intervals of ``metrics`` (and of every ratio to
    the attack-free run), per group."""
    from cartpend_ros.analysis.report import fmt
    from cartpend_ros.sweep.stats import LEVEL, group_axes, group_label, statistics

    shown = [*metrics, *(m for m in metric_names(results) if m.endswith(RATIO_SUFFIX))]
    rows = [r for r in statistics(design, results, shown, group_by) if r[2].n > 0]
    if not rows:
        return []
    axes = group_axes(design, group_by)
    by = ', '.join(f'`{a.name}`' for a in axes) or 'none (one group)'
    lines = ['', f'## Mean and {LEVEL:.0%} confidence interval', '',
             f'Groups by {by}; n finite values of the samples that did not fail; Student t '
             'interval of the mean (statistics.csv has every metric).', '',
             '| group | metric | n | mean | 95 % CI |', '|---|---|---|---|---|']
    for values, m, iv in rows:
        ci = f'[{fmt(iv.low)}, {fmt(iv.high)}]' if iv.n > 1 else '—'
        lines.append(f'| {group_label(values)} | `{m}` | {iv.n} | {fmt(iv.mean)} | {ci} |')
    return lines


def write_outputs(outdir: Path, design: Design, results: Sequence[SampleResult],
                  facts: Mapping[str, Any], checks: Sequence[GraphCheck] = (), *,
                  argv: Sequence[str] | None = None, figures: bool = True,
                  group_by: Sequence[str] | None = None, extra_summary: Sequence[str] = ()
                  ) -> dict[str, Any]:
    """Write samples.csv, statistics.csv, figures/, summary.md and sweep.json into ``outdir``
    (``group_by``: the group axes of the statistics, :mod:`cartpend_ros.sweep.stats`;
    ``extra_summary``: lines of a further summary.md section, e.g. the detection's);
    returns the sweep.json document."""
    from cartpend_ros.analysis.sweep_plots import write_figures
    from cartpend_ros.sweep.stats import LEVEL, group_axes, statistics, statistics_csv

    t0 = time.perf_counter()
    with (outdir / 'samples.csv').open('w', encoding='utf-8', newline='') as f:
        _write_samples(f, design, results)
    axes = group_axes(design, group_by)
    stats = statistics(design, results, metric_names(results), group_by)
    (outdir / 'statistics.csv').write_text(statistics_csv(stats, axes), encoding='utf-8')
    t1 = time.perf_counter()
    figs = write_figures(design, results, outdir / 'figures') if figures else []
    t2 = time.perf_counter()
    summary = summary_md(design, results, facts, figs, checks, outdir, group_by=group_by)
    if extra_summary:
        summary = summary.rstrip('\n') + '\n' + '\n'.join(extra_summary) + '\n'
    (outdir / 'summary.md').write_text(summary, encoding='utf-8')
    doc: dict[str, Any] = {
        'design': design.to_json(),
        'only': facts.get('only'),
        'run': {**{k: v for k, v in facts.items() if k != 'only'},
                'samples_csv_s': t1 - t0, 'figures_s': t2 - t1},
        'failed': [{'index': r.index, 'message': r.message} for r in results if r.failed],
        'statistics': {'file': 'statistics.csv', 'level': LEVEL,
                       'group_by': [a.name for a in axes]},
        'graph_checks': [c.to_json() for c in checks],
        'figures': [f.relative_to(outdir).as_posix() for f in figs],
        'versions': _versions(),
        'argv': list(argv) if argv is not None else None,
    }
    text = json.dumps(doc, indent=2, allow_nan=False, default=_json_default)
    (outdir / 'sweep.json').write_text(text + '\n', encoding='utf-8')
    return doc


def _json_default(o: object) -> object:
    # json writes floats (numpy's float64 too) itself; numpy's other scalars become Python
    # ones, anything else its text.
    if isinstance(o, np.generic):
        return o.item()
    return str(o)
