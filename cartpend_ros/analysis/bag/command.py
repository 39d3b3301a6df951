"""``cartpend analyze BAG [--out DIR]``: a recorder bag into a run directory."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from cartpend_ros.analysis.bag.read import BagData, read_bag


def default_out(data: BagData) -> Path:
    """``<bag name>-analysis/`` beside the bag, with ``-2``, ``-3`` ... if taken (created).

    Raises
    ------
    InputError
        The directory cannot be created, or every suffix up to 1000 is taken.
    """
    from cartpend_ros.analysis.rundir import new_numbered_dir, safe_name

    p = data.path
    stem = safe_name(p.stem if p.is_file() else p.name)
    return new_numbered_dir(p.parent, f'{stem}-analysis')


def analyze_bag(args: Any) -> int:
    """``cartpend analyze BAG [--out DIR]``: the run table, metrics, figures and report.

    Writes to ``args.out`` (new or empty; never overwritten) or to ``<bag name>-analysis/``
    beside the bag. Warnings go to stderr as ``warning: ...`` and into the report's notes.
    """
    from cartpend_ros.analysis.rundir import new_run_dir, write_run_dir

    data = read_bag(args.bag)
    out = getattr(args, 'out', None)
    rundir = new_run_dir(out, data.experiment.name) if out is not None else default_out(data)
    for w in data.warnings:
        print(f'warning: {w}', file=sys.stderr)
    write_run_dir(rundir, data.experiment, data.columns, extra_notes=data.warnings)
    print(f'wrote {rundir}', file=sys.stderr)
    return 0
