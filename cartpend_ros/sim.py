"""``cartpend sim``: the closed loop offline (core, no ROS), written as a run directory."""

from __future__ import annotations

import sys
from typing import Any

from cartpend_ros.core.errors import SimulationError


def run_sim(args: Any) -> int:
    """``cartpend sim CONFIG [--duration S] [--set NAME=VALUE ...] [--out DIR]``.

    Writes config.yaml, table.csv, metrics.json, figures/*.png and report.md, atomically (a
    temporary sibling renamed onto the run directory when complete); exits 1 (with the table
    up to the failure) when the loop produced non-finite values.
    """
    from cartpend_ros.analysis.rundir import staged_run_dir, write_run_dir
    from cartpend_ros.core import compile_notice
    from cartpend_ros.core.loop import simulate
    from cartpend_ros.experiment import load_experiment, parse_override

    overrides: dict[str, object] = dict(parse_override(s) for s in (args.set or []))
    if getattr(args, 'duration', None) is not None:
        overrides['duration'] = float(args.duration)
    exp = load_experiment(args.config, overrides)
    with staged_run_dir(args.out, exp.name) as staged:
        if notice := compile_notice():
            print(notice, file=sys.stderr, flush=True)
        res = simulate(exp)
        notes = [f'simulation failed: {res.message}'] if res.failed else []
        metrics = write_run_dir(staged.tmp, exp, res.columns, extra_notes=notes)
    rundir = staged.path
    print(f'wrote {rundir}', file=sys.stderr)
    for key in ('e_x_rms_settled', 'e_theta_rms_settled', 'w_err_final', 'w_rel_err_final'):
        if key in metrics:
            print(f'  {key} = {metrics[key]:.6g}', file=sys.stderr)
    if res.failed:
        raise SimulationError(f'{exp.name}: {res.message}; the table stops there')
    return 0
