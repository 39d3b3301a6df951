"""Run directories (interfaces.md, "Command line"): created fresh, never overwritten.

A run directory holds ``config.yaml`` (the resolved experiment), ``table.csv``, ``metrics.json``,
``figures/*.png`` and ``report.md`` (and ``bag/`` for ``cartpend run``, written by the caller).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cartpend_ros.core.errors import InputError

if TYPE_CHECKING:
    from cartpend_ros.core.params import Experiment

_MAX_SUFFIX = 1000


def utc_stamp(now: datetime | None = None) -> str:
    """UTC time as ``YYYYmmddTHHMMSSZ`` (default: now)."""
    now = datetime.now(UTC) if now is None else now.astimezone(UTC)
    return now.strftime('%Y%m%dT%H%M%SZ')


def safe_name(name: str) -> str:
    """``name`` reduced to a file-name-safe word (letters, digits, ``.``, ``_``, ``-``)."""
    cleaned = re.sub(r'[^A-Za-z0-9._-]+', '_', name).strip('._')
    return cleaned or 'run'


def new_run_dir(out: str | Path | None, name: str, base: str | Path = 'runs') -> Path:
    """Create a new, empty run directory and return it.

    Parameters
    ----------
    out : the user's ``--out``: used as given; it may exist only as an empty directory.
        None: ``<base>/<UTC time>-<name>/``, with ``-2``, ``-3`` ... appended if taken.
    name : the experiment or command name for the default directory.
    base : parent of the default directories.

    Returns
    -------
    Path

    Raises
    ------
    InputError
        ``out`` exists and is a file or a non-empty directory (never overwritten), or it
        cannot be created.
    """
    if out is not None:
        path = Path(out)
        try:
            path.mkdir(parents=True)
        except FileExistsError:
            if not path.is_dir():
                msg = f'--out {path} exists and is not a directory'
                raise InputError(msg) from None
            if any(path.iterdir()):
                msg = f'--out {path} exists and is not empty; it is never overwritten'
                raise InputError(msg) from None
        except OSError as exc:
            msg = f'cannot create --out {path}: {exc.strerror or exc}'
            raise InputError(msg) from None
        return path
    parent = Path(base)
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        msg = f'cannot create {parent}: {exc.strerror or exc}'
        raise InputError(msg) from None
    return new_numbered_dir(parent, f'{utc_stamp()}-{safe_name(name)}')


def new_numbered_dir(parent: Path, stem: str) -> Path:
    """Create ``parent/stem``, or ``stem-2``, ``stem-3`` ... if taken, and return it.

    Each ``mkdir`` is atomic: of several callers at once, exactly one creates a given name.
    ``parent`` must exist.

    Raises
    ------
    InputError
        A directory cannot be created, or ``stem`` and every suffix up to 1000 are taken.
    """
    for i in range(1, _MAX_SUFFIX + 1):
        path = parent / (stem if i == 1 else f'{stem}-{i}')
        try:
            path.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            msg = f'cannot create {path}: {exc.strerror or exc}'
            raise InputError(msg) from None
        return path
    msg = f'{parent}: {stem} and {stem}-2 ... {stem}-{_MAX_SUFFIX} are all taken'
    raise InputError(msg)


def write_run_dir(rundir: str | Path, exp: Experiment, columns: Mapping[str, np.ndarray], *,
                  extra_notes: Iterable[str] = ()) -> dict[str, float]:
    """Fill a run directory: config.yaml, table.csv, metrics.json, figures/*.png, report.md.

    Parameters
    ----------
    rundir : the directory, normally from :func:`new_run_dir`.
    exp : the fully resolved experiment of the run.
    columns : the run table, column name -> (n,) array.
    extra_notes : lines for the report's Notes section.

    Returns
    -------
    dict of str to float
        The metrics, as written to ``metrics.json``.
    """
    from cartpend_ros.analysis.metrics import compute_metrics, metrics_json
    from cartpend_ros.analysis.plots import paper_figures
    from cartpend_ros.analysis.report import write_report
    from cartpend_ros.analysis.table import write_table
    from cartpend_ros.experiment import dump_experiment

    rundir = Path(rundir)
    rundir.mkdir(parents=True, exist_ok=True)
    (rundir / 'config.yaml').write_text(dump_experiment(exp), encoding='utf-8')
    write_table(rundir / 'table.csv', columns)
    metrics = compute_metrics(columns, exp)
    (rundir / 'metrics.json').write_text(metrics_json(metrics), encoding='utf-8')
    figures = paper_figures(columns, exp, rundir / 'figures')
    write_report(rundir, exp, metrics, figures, notes=list(extra_notes))
    return metrics
