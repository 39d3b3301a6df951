"""``--graph K``: samples replayed through the real ROS 2 graph, their bag against the offline run.

K samples spread evenly over the design (the first and the last included) run through
:func:`run_experiment_graph` in lockstep mode; their bag is read back and every column compared
with :func:`simulate` of the same experiment, to :data:`GRAPH_TOLERANCE`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cartpend_ros.core.errors import CartpendError

if TYPE_CHECKING:
    from cartpend_ros.core.params import Experiment

GRAPH_TOLERANCE = 1e-9
"""Largest |graph - offline| allowed in any column of a ``--graph`` replay."""


@dataclass
class GraphCheck:
    """One ``--graph`` replay: did the graph's bag match the offline run?"""

    index: int
    ok: bool
    max_abs_diff: float
    worst_column: str
    message: str
    rundir: str

    def to_json(self) -> dict[str, Any]:
        """JSON-able (NaN as None)."""
        d = dataclasses.asdict(self)
        x = self.max_abs_diff
        d['max_abs_diff'] = float(x) if math.isfinite(x) else None
        return d


def compare_columns(graph: Mapping[str, np.ndarray], offline: Mapping[str, np.ndarray],
                    tolerance: float = GRAPH_TOLERANCE) -> tuple[bool, float, str, str]:
    """Compare a bag's run table with the offline one, column by column.

    Every base and weight column must be in both, of one length, with NaN in the same rows and
    |difference| <= ``tolerance`` elsewhere; other columns are compared when both have them.

    Returns
    -------
    (ok, max |diff|, worst column, message)
    """
    from cartpend_ros.analysis.table import n_weights
    from cartpend_ros.core.columns import BASE_COLUMNS, w_hat_name

    required = [*BASE_COLUMNS, *(w_hat_name(i) for i in range(1, n_weights(offline) + 1))]
    missing = [c for c in required if c not in graph]
    if missing:
        return False, math.nan, missing[0], f'the bag lacks column(s) {", ".join(missing)}'
    worst, worst_col, bad = 0.0, '', []
    for c in [c for c in offline if c in graph]:
        a = np.asarray(graph[c], dtype=np.float64)
        b = np.asarray(offline[c], dtype=np.float64)
        if a.shape != b.shape:
            return False, math.nan, c, f'column {c}: {a.shape[0]} rows in the bag, ' \
                f'{b.shape[0]} offline'
        nan_a, nan_b = np.isnan(a), np.isnan(b)
        if np.any(nan_a != nan_b):
            bad.append(c)
            worst, worst_col = math.inf, c
            continue
        d = float(np.max(np.abs(a[~nan_a] - b[~nan_b]))) if np.any(~nan_a) else 0.0
        if d > worst:
            worst, worst_col = d, c
        if d > tolerance:
            bad.append(c)
    if bad:
        return False, worst, worst_col, (f'{len(bad)} column(s) differ by more than '
                                         f'{tolerance:g}: {", ".join(bad)}')
    skipped = [c for c in offline if c not in graph]
    note = f' (not in the bag: {", ".join(skipped)})' if skipped else ''
    return True, worst, worst_col, f'{len(offline) - len(skipped)} columns match{note}'


def graph_check(index: int, exp: Experiment, rundir: Path) -> GraphCheck:
    """Replay one sample through the real ROS 2 graph into ``rundir`` and compare its bag with
    :func:`simulate` of the same experiment (lockstep mode)."""
    from cartpend_ros.analysis.bag import read_bag
    from cartpend_ros.core.loop import simulate
    from cartpend_ros.graph import run_experiment_graph

    exp = dataclasses.replace(exp, mode='lockstep')  # realtime could never match bit for bit
    rundir.mkdir(parents=True, exist_ok=True)
    res = run_experiment_graph(exp, rundir, quiet=True)
    if res.exit_code != 0:
        return GraphCheck(index, False, math.nan, '', f'graph run failed: {res.message}',
                          str(rundir))
    try:
        graph_cols = read_bag(rundir / 'bag').columns
    except CartpendError as exc:
        return GraphCheck(index, False, math.nan, '', f'cannot read the bag: {exc}',
                          str(rundir))
    offline = simulate(exp).columns
    ok, diff, col, message = compare_columns(graph_cols, offline)
    return GraphCheck(index, ok, diff, col, message, str(rundir))


def graph_indices(size: int, k: int) -> list[int]:
    """K sample indices spread evenly over the design (first and last included)."""
    if k <= 0:
        return []
    if k == 1:
        return [0]
    return sorted({round(j * (size - 1) / (k - 1)) for j in range(k)})
