"""The run table (``table.csv``): one row per control step k = 0 ... n-1 (interfaces.md).

Columns, in this order (SI units; row k holds the values at t_k = k dt):

=================  =====  ===================================================================
t                  s      time of step k
x, theta           m,rad  plant position and angle
x_dot, theta_dot   m/s,   plant velocities
                   rad/s
x_ref ...          same   reference-model state (5): x_ref, theta_ref, x_dot_ref, theta_dot_ref
effort_cmd         N      commanded force tau_cmd,k = T(t_k) + u_k
effort             N      applied force tau_tilde_k = tau_cmd,k + sigma_k
attack             N      attack sigma_k
sliding_surface    -      S_k of (26)
w_hat_1 ... n      N      weight estimate W_hat_k used in u_k
=================  =====  ===================================================================

then the optional extras of :data:`EXTRA_COLUMNS` (each may be absent), then any other column.
Floats are written with 17 significant digits (``'%.17g'``), so they read back bit for bit.
"""

from __future__ import annotations

import csv
import io
import re
import warnings
from collections import Counter
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from cartpend_ros.core.columns import BASE_COLUMNS, REALTIME_COLUMNS, SIM_EXTRA_COLUMNS, w_hat_name
from cartpend_ros.core.errors import InputError

F64 = NDArray[np.float64]

EXTRA_COLUMNS: tuple[str, ...] = SIM_EXTRA_COLUMNS + REALTIME_COLUMNS
"""Optional columns after the weights, in this order."""

_W_HAT = re.compile(r'^w_hat_([1-9][0-9]*)$')
_FMT = '%.17g'


def column_order(n_weights: int, extras: Iterable[str] = ()) -> list[str]:
    """Column names in the order of ``table.csv``: the base, ``w_hat_1 ... w_hat_n``, then
    ``extras``.

    Parameters
    ----------
    n_weights : number n of weight estimates (features of the controller's Psi), n >= 0.
    extras : extra column names; those of :data:`EXTRA_COLUMNS` are put in its order first,
        any others follow in the order given.

    Returns
    -------
    list of str
    """
    if n_weights < 0:
        msg = f'n_weights must be >= 0, got {n_weights}'
        raise ValueError(msg)
    given = list(dict.fromkeys(extras))
    known = [c for c in EXTRA_COLUMNS if c in given]
    others = [c for c in given if c not in EXTRA_COLUMNS]
    return [*BASE_COLUMNS, *(w_hat_name(i) for i in range(1, n_weights + 1)), *known,
            *others]


def n_weights(columns: Iterable[str]) -> int:
    """Number n of weight columns ``w_hat_1 ... w_hat_n`` (consecutive from 1) in ``columns``."""
    names = set(columns)
    n = 0
    while w_hat_name(n + 1) in names:
        n += 1
    return n


def _canonical_order(names: list[str]) -> list[str]:
    n = n_weights(names)
    base = column_order(n)
    rest = [c for c in names if c not in base]
    order = column_order(n, rest)
    return [c for c in order if c in names]


def write_table(path: str | Path, columns: Mapping[str, np.ndarray]) -> Path:
    """Write a run table as CSV with a header row, in the canonical column order.

    Parameters
    ----------
    path : file to write (replaced if it exists; the run directory guards against overwriting).
    columns : column name -> 1-D array, all of one length n (one value per control step).
        Must hold every column of :data:`BASE_COLUMNS`; booleans and integers are written
        as floats (0/1).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InputError
        A base column is missing, a name is not a plain identifier, the weights are not
        numbered 1 ... n, or the columns are not 1-D arrays of one length.
    """
    path = Path(path)
    names = list(columns)
    missing = [c for c in BASE_COLUMNS if c not in names]
    if missing:
        msg = f'{path}: run table lacks column(s) {", ".join(missing)}'
        raise InputError(msg)
    for name in names:
        if not re.fullmatch(r'[A-Za-z_][A-Za-z0-9_]*', name):
            msg = f'{path}: bad column name {name!r} (letters, digits and _ only)'
            raise InputError(msg)
        if _W_HAT.match(name) and int(name[6:]) > n_weights(names):
            msg = f'{path}: weight columns must be numbered w_hat_1 ... w_hat_n; got {name}'
            raise InputError(msg)
    order = _canonical_order(names)
    arrays = [np.asarray(columns[c], dtype=np.float64) for c in order]
    n = arrays[0].shape[0] if arrays[0].ndim == 1 else -1
    for name, a in zip(order, arrays, strict=True):
        if a.ndim != 1 or a.shape[0] != n:
            msg = f'{path}: column {name} has shape {a.shape}, expected ({n},) like column t'
            raise InputError(msg)
    data = np.column_stack(arrays) if n > 0 else np.empty((0, len(order)))
    buf = io.StringIO()
    buf.write(','.join(order) + '\n')
    if n > 0:
        np.savetxt(buf, data, fmt=_FMT, delimiter=',')
    path.write_text(buf.getvalue(), encoding='ascii')
    return path


def read_table(path: str | Path) -> dict[str, F64]:
    """Read a run table written by :func:`write_table` (or by hand, same rules), bit-exactly.

    Parameters
    ----------
    path : CSV file with a header row and one row per control step.

    Returns
    -------
    dict of str to ndarray
        Column name -> float64 array (n,), in the file's column order.

    Raises
    ------
    InputError
        The file is missing or unreadable, has no rows, a duplicate or missing base column,
        base columns out of order, or a cell that is not a number; the message names the file.
    """
    from cartpend_ros.experiment.limits import CSV_HEADER_BYTES, TABLE_FILE_BYTES

    path = Path(path)
    try:
        size = path.stat().st_size
        if size > TABLE_FILE_BYTES.value:
            msg = f'{path}: {TABLE_FILE_BYTES.exceeded("the run table", size)}'
            raise InputError(msg)
        with path.open(encoding='utf-8', newline='') as f:
            line = f.readline(CSV_HEADER_BYTES.value + 1)
        if len(line) > CSV_HEADER_BYTES.value:
            msg = f'{path}: {CSV_HEADER_BYTES.exceeded("the header line", len(line))}'
            raise InputError(msg)
        header = next(csv.reader([line]), None)
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        msg = f'cannot read run table {path}: {exc}'
        raise InputError(msg) from None
    if not header:
        msg = f'{path}: empty file, expected a run-table header'
        raise InputError(msg)
    header = [h.strip() for h in header]
    dup = sorted(h for h, count in Counter(header).items() if count > 1)
    if dup:
        msg = f'{path}: duplicate column(s) {", ".join(dup)}'
        raise InputError(msg)
    if tuple(header[:len(BASE_COLUMNS)]) != BASE_COLUMNS:
        missing = [c for c in BASE_COLUMNS if c not in header]
        what = (f'lacks column(s) {", ".join(missing)}' if missing else
                'has the base columns out of order')
        msg = f'{path}: not a run table: it {what} (expected {", ".join(BASE_COLUMNS)} first)'
        raise InputError(msg)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', UserWarning)  # "no data": reported below
            data = np.loadtxt(path, delimiter=',', skiprows=1, dtype=np.float64, ndmin=2,
                              encoding='utf-8')
    except ValueError as exc:
        msg = f'{path}: malformed run table: {exc}'
        raise InputError(msg) from None
    if data.shape[0] == 0:
        msg = f'{path}: run table has no rows'
        raise InputError(msg)
    if data.shape[1] != len(header):
        msg = f'{path}: rows have {data.shape[1]} values, the header {len(header)} names'
        raise InputError(msg)
    return {name: np.ascontiguousarray(data[:, i]) for i, name in enumerate(header)}
