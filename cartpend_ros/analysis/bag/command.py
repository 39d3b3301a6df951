"""``cartpend analyze BAG [--out DIR]``: a recorder bag into a run directory."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from cartpend_ros.analysis.bag.read import BagData, read_bag


def default_out(data: BagData) -> tuple[Path, str]:
    """Where ``<bag name>-analysis/`` goes: (the bag's parent, the stem); the directory is
    created by :func:`~cartpend_ros.analysis.rundir.staged_run_dir`, with ``-2``, ``-3`` ... if
    taken."""
    from cartpend_ros.analysis.rundir import safe_name

    p = data.path
    stem = safe_name(p.stem if p.is_file() else p.name)
    return p.parent, f'{stem}-analysis'


def analyze_bag(args: Any) -> int:
    """``cartpend analyze BAG [--out DIR]``: the run table, metrics, figures and report.

    Writes to ``args.out`` (new or empty; never overwritten) or to ``<bag name>-analysis/``
    beside the bag, atomically (nothing is left when it fails). Warnings go to stderr as
    ``warning: ...`` and into the report's notes.
    """
    from cartpend_ros.analysis.rundir import staged_run_dir, write_run_dir

    data = read_bag(args.bag)
    out = getattr(args, 'out', None)
    parent, stem = default_out(data)
    with staged_run_dir(out, data.experiment.name, base=parent, stem=stem) as staged:
        write_run_dir(staged.tmp, data.experiment, data.columns, extra_notes=data.warnings)
    for w in data.warnings:
        print(f'warning: {w}', file=sys.stderr)
    print(f'wrote {staged.path}', file=sys.stderr)
    return 0
