"""The run table from a bag's decoded topics: one row per control step, aligned by stamp.

A message belongs to step k when its header stamp is k dt_ns (integer nanoseconds); one stamped
off the grid, twice for one step, or outside the run is reported and ignored. A step without a
message on some topic has NaN in that topic's cells, with one warning per topic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from cartpend_ros.analysis.bag.sources import (
    JOINT_INDEX,
    STATE_TOPIC,
    STATUS,
    STATUS_CELLS,
    column_sources,
    expected_topics,
)
from cartpend_ros.core import topology
from cartpend_ros.core.columns import REALTIME_COLUMNS, table_columns
from cartpend_ros.core.topology import Graph

if TYPE_CHECKING:
    from cartpend_ros.analysis.bag.scan import Scan
    from cartpend_ros.core.params import Experiment

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


@dataclass
class Aligned:
    """One topic's messages placed on the step grid."""

    steps: I64  # step k of each kept message
    rows: I64  # index of each kept message in the decoded arrays
    last: int  # last step seen (in [0, n_steps)), -1 if none


def align_steps(stamps: I64, dt_ns: int, n_steps: int, topic: str, warnings: list[str],
                *, beyond_ok: bool = False) -> Aligned:
    """Place messages stamped ``stamps`` (ns) on steps 0 ... n_steps-1; warn about the rest.

    The first message of a step is kept. ``beyond_ok``: messages stamped past the last step
    are expected (the plant's final status) and not reported.
    """
    k, rem = np.divmod(stamps, dt_ns)
    on_grid = rem == 0
    inside = on_grid & (k >= 0) & (k < n_steps)
    off = int(np.count_nonzero(~on_grid))
    beyond = int(np.count_nonzero(on_grid & ~inside))
    if off:
        warnings.append(f'{topic}: {off} message(s) stamped between steps (not a multiple of '
                        f'dt = {dt_ns} ns), ignored')
    if beyond and not beyond_ok:
        warnings.append(f'{topic}: {beyond} message(s) stamped outside steps 0 ... '
                        f'{n_steps - 1}, ignored')
    idx = np.flatnonzero(inside)
    steps, first = np.unique(k[idx], return_index=True)
    dup = len(idx) - len(steps)
    if dup:
        warnings.append(f'{topic}: {dup} duplicate message(s) for a step; the first is kept')
    return Aligned(steps, idx[first], int(steps[-1]) if len(steps) else -1)


def _before_plant_state(scan: Scan, sources: dict[str, tuple[str, str, str]],
                        absent: dict[str, float], warnings: list[str]) -> None:
    """A bag written before ``/plant/state`` existed (no such channel, but ``/joint_states``):
    the plant's state is its ``/joint_states`` (the measured state was the true one, there were
    no sensor models), the applied force its ``/effort`` and nothing saturated."""
    true_state, measured = topology.PLANT_STATE.name, topology.JOINT_STATES.name
    if true_state in scan.channel_topics or measured not in scan.channel_topics:
        return
    moved: list[str] = []
    for col in ('x', 'theta', 'x_dot', 'theta_dot'):
        meas = f'{col}_meas'
        if col in sources and meas in sources:
            sources[col] = sources[meas]
            moved.append(col)
    if 'effort_applied' in sources and 'effort' in sources:
        sources['effort_applied'] = sources['effort']
        moved.append('effort_applied')
    if 'saturated' in sources:
        del sources['saturated']
        absent['saturated'] = 0.0
    if moved:
        warnings.append(f'the bag has no {true_state} (recorded before it existed): '
                        f'{", ".join(moved)} are read from {measured} and {topology.EFFORT.name}')


def run_table(exp: Experiment, scan: Scan, salvaged: bool, warnings: list[str],
              holes: dict[str, int] | None = None) -> dict[str, F64]:
    """The run table of a scanned bag, in the order of ``core.columns.table_columns(n)``,
    then the realtime columns for a realtime run. Warnings are appended to ``warnings``; per
    topic that feeds the table, the rows without a message of it go into ``holes``."""
    from cartpend_ros.core.params import n_features

    dt_ns, n_steps = exp.dt_ns, exp.n_steps()
    c = exp.ismc_controller
    n_w = n_features(c.psi, c.rbf_centers)
    names = table_columns(n_w)
    graph = Graph.from_recorded(scan.channel_topics)
    sources = column_sources(n_w, graph)
    absent = graph.absent_columns(n_w)  # no node of this run publishes them
    _before_plant_state(scan, sources, absent, warnings)
    decoded = {t: d.result() for t, d in scan.decoders.items()}
    aligned = {t: align_steps(decoded[t][0], dt_ns, n_steps, t, warnings,
                              beyond_ok=t == STATUS) for t in decoded}
    for t, d in scan.decoders.items():
        if d.slow and d.layout is not None:
            warnings.append(f'{t}: {d.slow} message(s) with another layout, decoded one by one')
        if d.failed:
            warnings.append(f'{t}: {d.failed} message(s) cannot be decoded, ignored')
    # Rows: up to the last plant state recorded; a salvaged bag only up to the last step
    # that every table topic reached (the chunk that would complete it is lost).
    rows = min(n_steps, aligned[STATE_TOPIC].last + 1)
    if salvaged:
        rows = min([rows, *(aligned[t].last + 1 if t in aligned else 0
                            for t in expected_topics(graph))])
        rows = max(rows, 0)
    if rows < n_steps and not salvaged:
        warnings.append(f'the bag ends at step {rows - 1} (t = {(rows - 1) * dt_ns / 1e9:.9g} '
                        f's) of {n_steps}: the table has {rows} rows')
    elif salvaged and rows < n_steps:
        warnings.append(f'the table has the {rows} complete steps of {n_steps} '
                        f'(t < {rows * dt_ns / 1e9:.9g} s)')
    columns: dict[str, F64] = {'t': np.arange(rows, dtype=np.int64) * dt_ns / 1e9}
    present: dict[str, NDArray[np.bool_]] = {}
    unfilled: dict[str, list[str]] = {}
    for col in names[1:]:
        if col in absent:  # no node of this run publishes it (interfaces.md: attack 0)
            columns[col] = np.full(rows, absent[col], dtype=np.float64)
            continue
        topic, fld, label = sources[col]
        out = np.full(rows, math.nan)
        columns[col] = out
        if topic not in decoded:
            unfilled.setdefault(topic, []).append(col)
            continue
        j = scan.decoders[topic].cell(fld, label, JOINT_INDEX.get(label))
        if j is None:
            warnings.append(f'{topic}: no {fld} value named {label!r}; {col} is NaN')
            continue
        al = aligned[topic]
        keep = al.steps < rows
        out[al.steps[keep]] = decoded[topic][1][al.rows[keep], j]
        if topic not in present:
            mask = np.zeros(rows, dtype=bool)
            mask[al.steps[keep]] = True
            present[topic] = mask
    for topic, cols in unfilled.items():
        why = scan.bad_topics.get(topic, 'no message' if topic in scan.channel_topics
                                  else 'not recorded')
        warnings.append(f'{topic}: {why}; {", ".join(cols)} NaN in all {rows} rows')
    for topic, mask in present.items():
        gaps = rows - int(np.count_nonzero(mask))
        if gaps and holes is not None:
            holes[topic] = gaps
        if gaps:
            first = int(np.flatnonzero(~mask)[0])
            cols = [c for c in names if c in sources and sources[c][0] == topic]
            warnings.append(f'{topic}: {gaps} of {rows} steps have no message (first at t = '
                            f'{first * dt_ns / 1e9:.9g} s); NaN in {", ".join(cols)}')
    ordered = {c: columns[c] for c in names}
    _status_notes(scan, decoded, salvaged, warnings)
    if exp.mode == 'realtime':
        ordered.update(realtime_columns(scan, decoded, aligned, rows, dt_ns, warnings))
    return ordered


def _status_notes(scan: Scan, decoded: dict[str, tuple[I64, F64]], salvaged: bool,
                  warnings: list[str]) -> None:
    """Warnings from /plant/status: an error flagged, no ``done`` in a closed bag."""
    dec = scan.decoders.get(STATUS)
    if dec is None:
        return
    stamps, vals = decoded[STATUS]
    j_err, j_done = dec.cell(*STATUS_CELLS['error']), dec.cell(*STATUS_CELLS['done'])
    if j_err is not None:
        bad = np.flatnonzero(vals[:, j_err] != 0.0)
        if len(bad):
            warnings.append(f'the plant reported an error at t = '
                            f'{stamps[bad[0]] / 1e9:.9g} s')
    if j_done is not None and not salvaged and not (vals[:, j_done] != 0.0).any():
        warnings.append('the plant never announced done: the run did not finish')


def realtime_columns(scan: Scan, decoded: dict[str, tuple[I64, F64]],
                     aligned: dict[str, Aligned], rows: int, dt_ns: int,
                     warnings: list[str]) -> dict[str, F64]:
    """``latency``, ``late``, ``missing`` per step from the plant's per-step ``/plant/status``.

    The status of step k carries the latency of /effort k (NaN unless it arrived before step
    k+1 was due) and the plant's running counts of late and missing commands. A step with NaN
    latency missed its deadline; the late arrivals counted between two statuses are given to
    the oldest missed steps still open (the effort path is FIFO), and the rest stay missing,
    so the column sums equal the plant's final counts.
    """
    out = {c: np.full(rows, math.nan) for c in REALTIME_COLUMNS}
    dec = scan.decoders.get(STATUS)
    if dec is None or rows == 0:
        warnings.append(f'{STATUS}: no message; latency, late, missing NaN')
        return out
    stamps, vals = decoded[STATUS]
    j = {lab: dec.cell(*STATUS_CELLS[lab]) for lab in ('latency', 'late')}
    if any(v is None for v in j.values()):
        warnings.append(f'{STATUS}: lacks the latency or late label; latency, late, missing NaN')
        return out
    al = aligned[STATUS]
    keep = al.steps < rows
    steps, idx = al.steps[keep], al.rows[keep]
    have = np.zeros(rows, dtype=bool)
    have[steps] = True
    latency = out['latency']
    latency[steps] = vals[idx, j['latency']]
    missed = np.flatnonzero(have & np.isnan(latency))
    # running late count per status, in step order, and the final one (the `done` status)
    order = np.argsort(stamps, kind='stable')
    late_cum = vals[order, j['late']]
    k_of = stamps[order] // dt_ns
    late = np.zeros(rows)
    ptr = 0
    prev = 0.0
    for k, cum in zip(k_of.tolist(), late_cum.tolist(), strict=True):
        d = int(cum - prev) if math.isfinite(cum) else 0
        prev = cum if math.isfinite(cum) else prev
        while d > 0 and ptr < len(missed) and missed[ptr] < k:
            late[missed[ptr]] = 1.0
            ptr += 1
            d -= 1
    miss = np.zeros(rows)
    miss[missed] = 1.0
    miss[late != 0.0] = 0.0
    late[~have] = math.nan
    miss[~have] = math.nan
    out['late'], out['missing'] = late, miss
    gaps = rows - int(np.count_nonzero(have))
    if gaps:
        warnings.append(f'{STATUS}: {gaps} of {rows} steps have no status; NaN in latency, '
                        'late, missing')
    return out
