"""``cartpend compare RUN_DIR RUN_DIR ... [--out DIR]``: tabulate and overlay several runs.

Writes ``comparison.csv`` (one row per run, label = the run directory's name, key metrics and
the ratios of the settled tracking errors to the first run's), ``comparison.md`` (the same as a
table, with the overlay figures) and ``figures/compare_*.png``.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cartpend_ros.analysis.metrics import METRICS, compute_metrics, load_metrics
from cartpend_ros.analysis.report import fmt
from cartpend_ros.core.errors import InputError

if TYPE_CHECKING:
    from cartpend_ros.core.params import Experiment

KEY_METRICS: tuple[str, ...] = (
    'duration', 'e_x_rms', 'e_theta_rms', 'e_x_rms_settled', 'e_theta_rms_settled',
    'e_x_max_settled', 'e_theta_max_settled', 'e_x_iae', 'e_theta_iae', 'e_x_settling_time',
    'e_theta_settling_time', 'effort_energy', 'effort_cmd_energy', 'attack_energy',
    'chattering', 'S_rms', 'w_comparable', 'w_err_final', 'w_rel_err_final',
    'sigma_est_rel_rms_err', 'lambda_min_M_max', 'theorem1_fraction',
)
"""Metrics tabulated per run, in column order."""

RATIO_METRICS: tuple[str, ...] = ('e_x_rms_settled', 'e_theta_rms_settled')
"""Metrics also given as a ratio to the first run's (column ``<metric>_ratio``)."""

DESCRIPTORS: tuple[str, ...] = ('model', 'attack', 'control', 'switching', 'weight_law',
                                'compensation')
"""Experiment settings tabulated beside the metrics."""


@dataclass(frozen=True)
class Run:
    """One run directory as read by :func:`read_run_dir`."""

    path: Path
    label: str
    exp: Experiment
    columns: dict[str, np.ndarray]
    metrics: dict[str, float]


def read_run_dir(path: str | Path) -> Run:
    """Read a run directory's ``table.csv``, ``config.yaml`` and ``metrics.json``.

    ``metrics.json`` is recomputed from the table when absent.

    Raises
    ------
    InputError
        ``path`` is not a directory, lacks ``table.csv`` or ``config.yaml``, or one of its
        files is invalid; the message names the directory.
    """
    from cartpend_ros.analysis.table import read_table

    path = Path(path)
    if not path.is_dir():
        msg = f'{path}: not a run directory (no such directory)'
        raise InputError(msg)
    for need in ('table.csv', 'config.yaml'):
        if not (path / need).is_file():
            msg = f'{path}: not a run directory (no {need})'
            raise InputError(msg)
    from cartpend_ros.experiment import load_experiment

    try:
        exp = load_experiment(path / 'config.yaml')
        columns = read_table(path / 'table.csv')
        mpath = path / 'metrics.json'
        if mpath.is_file():
            check_json(mpath)
            metrics = load_metrics(mpath)
        else:
            metrics = compute_metrics(columns, exp)
    except InputError as exc:
        msg = f'run directory {path}: {exc}'
        raise InputError(msg) from None
    label = path.resolve().name
    return Run(path, label, exp, dict(columns), metrics)


_JSON_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]|[0-9]+')


def check_json(path: Path) -> None:
    """Bound a JSON file before ``json`` parses it: its bytes (``CARTPEND_MAX_JSON_BYTES``),
    its nesting (``CARTPEND_MAX_JSON_DEPTH``; json recurses per level) and the digits of any
    number (``CARTPEND_MAX_JSON_DIGITS``; a 400-digit integer overflows a float).

    Raises
    ------
    InputError
        A bound is exceeded or the file cannot be read; the message names the file.
    """
    from cartpend_ros.experiment.limits import JSON_BYTES, JSON_DEPTH, JSON_DIGITS, read_limited

    try:
        text = read_limited(path, JSON_BYTES, 'the file', InputError).decode('utf-8')
    except (OSError, UnicodeDecodeError) as exc:
        msg = f'cannot read {path}: {exc}'
        raise InputError(msg) from None
    depth, max_depth, max_digits = 0, JSON_DEPTH.value, JSON_DIGITS.value
    for m in _JSON_TOKENS.finditer(text):
        tok = m.group()
        if tok in ('[', '{'):
            depth += 1
            if depth > max_depth:
                raise InputError(f'{path}: {JSON_DEPTH.exceeded("the nesting", depth)}')
        elif tok in (']', '}'):
            depth -= 1
        elif tok[0] != '"' and len(tok) > max_digits:
            raise InputError(f'{path}: {JSON_DIGITS.exceeded("a number", len(tok))}')


def _descriptors(exp: Experiment) -> dict[str, str]:
    ctrl = exp.ismc_controller
    return {
        'model': exp.plant.model,
        'attack': exp.fdi_attacker.attack.type,
        'control': ctrl.control,
        'switching': ctrl.switching,
        'weight_law': ctrl.weight_law,
        'compensation': str(ctrl.compensation).lower(),
    }


def comparison_rows(runs: Sequence[Run]) -> list[dict[str, Any]]:
    """One dict per run: label, path, descriptors, :data:`KEY_METRICS` and the ratios.

    The ratio of run i is metric_i / metric_0 (NaN when either is NaN or metric_0 is 0), so the
    first run's ratio is 1 whenever its metric is finite and non-zero.
    """
    rows: list[dict[str, Any]] = []
    first = runs[0].metrics if runs else {}
    for run in runs:
        row: dict[str, Any] = {'label': run.label, 'path': str(run.path)}
        row.update(_descriptors(run.exp))
        for key in KEY_METRICS:
            row[key] = float(run.metrics.get(key, math.nan))
        for key in RATIO_METRICS:
            num = float(run.metrics.get(key, math.nan))
            den = float(first.get(key, math.nan))
            row[f'{key}_ratio'] = num / den if den != 0.0 and math.isfinite(den) else math.nan
        rows.append(row)
    return rows


def _csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator='\n')
    header = list(rows[0])
    writer.writerow(header)
    for row in rows:
        writer.writerow([f'{v:.17g}' if isinstance(v, float) else v for v in row.values()])
    return buf.getvalue()


def _md_text(rows: Sequence[Mapping[str, Any]], figures: Sequence[Path], outdir: Path) -> str:
    lines = ['# Comparison', '', f'{len(rows)} runs; ratios are to the first run '
             f'(`{rows[0]["label"]}`). Metric definitions: docs/metrics.md.', '', '## Runs', '',
             '| run | ' + ' | '.join(DESCRIPTORS) + ' |',
             '|---|' + '---|' * len(DESCRIPTORS)]
    for row in rows:
        lines.append(f'| `{row["label"]}` | ' + ' | '.join(str(row[d]) for d in DESCRIPTORS)
                     + ' |')
    keys = [*KEY_METRICS[1:], *(f'{k}_ratio' for k in RATIO_METRICS)]
    lines += ['', '## Metrics', '', '| metric | unit | ' + ' | '.join(
        f'`{r["label"]}`' for r in rows) + ' |', '|---|---|' + '---:|' * len(rows)]
    for key in keys:
        unit = METRICS.get(key, ('-', ''))[0]
        lines.append(f'| `{key}` | {unit} | ' + ' | '.join(fmt(r[key]) for r in rows) + ' |')
    lines += ['', '## Figures', '']
    for fig in figures:
        lines += [f'![{fig.stem}]({fig.relative_to(outdir).as_posix()})', '']
    return '\n'.join(lines)


def compare_runs(args: Any) -> int:
    """The ``compare`` subcommand.

    Parameters
    ----------
    args : namespace with ``runs`` (list of run-directory paths, at least two) and ``out``
        (output directory or None: ``runs/<UTC time>-compare/``).

    Returns
    -------
    int
        Exit code 0.

    Raises
    ------
    InputError
        Fewer than two runs, an invalid run directory (named in the message), or an existing
        non-empty ``--out``.
    """
    from cartpend_ros.analysis.plots import overlay_figures
    from cartpend_ros.analysis.rundir import staged_run_dir

    paths = [Path(p) for p in getattr(args, 'runs', None) or []]
    if len(paths) < 2:
        msg = f'compare needs at least two run directories, got {len(paths)}'
        raise InputError(msg)
    runs = [read_run_dir(p) for p in paths]
    labels = [r.label for r in runs]
    # Two runs of the same name (in different parents): label them by the path given.
    runs = [Run(r.path, str(r.path), r.exp, r.columns, r.metrics) if labels.count(r.label) > 1
            else r for r in runs]
    rows = comparison_rows(runs)
    with staged_run_dir(getattr(args, 'out', None), 'compare') as staged:
        tmp = staged.tmp
        (tmp / 'comparison.csv').write_text(_csv_text(rows), encoding='utf-8')
        figures = overlay_figures([(r.label, r.columns) for r in runs], tmp / 'figures',
                                  experiments=[r.exp for r in runs])
        (tmp / 'comparison.md').write_text(_md_text(rows, figures, tmp), encoding='utf-8')
    outdir = staged.path
    print(f'comparison of {len(runs)} runs written to {outdir}')
    return 0
