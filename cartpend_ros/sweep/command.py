"""``cartpend sweep``: the command, from parsed arguments to the sweep's directory.

Order of work: the design, every sample validated (a bad one is exit 2 with nothing written),
the Dask scheduler reached (exit 2 before any simulation), the run directory created, the
samples run (with ``--attack-free``, each also without the attack: the ratios of
:mod:`cartpend_ros.sweep.stats`), the ``--graph`` replays, the outputs written (with the mean
and 95 % interval of every metric per group, ``--group-by``). Exit codes: 0 done (samples that
diverged are rows with ``failed = 1``, not an error); 1 a graph replay failed or did not match
(after everything is written); 2 bad input.
"""

from __future__ import annotations

import math
import resource
import sys
import time
from typing import TYPE_CHECKING, Any

from cartpend_ros.core.errors import GraphError, InputError
from cartpend_ros.sweep.backends import SampleResult, check_scheduler, connect, run_samples
from cartpend_ros.sweep.design import Design, build_design, validate
from cartpend_ros.sweep.output import write_outputs
from cartpend_ros.sweep.replay import GraphCheck, graph_check, graph_indices

if TYPE_CHECKING:
    from cartpend_ros.core.params import Experiment


def run_sweep(args: Any) -> int:
    """``cartpend sweep``: the command (see docs/sweep.md); returns the exit code.

    Reads ``args.config``, ``vary``, ``samples``, ``seed``, ``scheduler``, ``keep_tables``,
    ``graph``, ``duration``, ``set`` (or ``overrides``), ``out`` and, when present, ``only``
    (sample indices to run alone), ``no_lambda``, ``no_figures``, ``quiet``, ``group_by``
    (names of grid axes), ``attack_free``, ``detection`` and ``calibrate`` (false alarms per
    hour; implies ``detection``).
    """
    from cartpend_ros.experiment import parse_override
    from cartpend_ros.sweep.stats import group_axes

    overrides = getattr(args, 'overrides', None)
    if overrides is None:
        overrides = dict(parse_override(s) for s in (getattr(args, 'set', None) or []))
    if getattr(args, 'scheduler', None):
        check_scheduler(args.scheduler)
    design = build_design(args.config, list(args.vary), samples=args.samples, seed=args.seed,
                          sets=overrides, duration=args.duration)
    group_axes(design, getattr(args, 'group_by', None) or None)  # a bad name: exit 2 now
    only = _only(args, design.size)
    indices = list(range(design.size)) if only is None else only
    k = int(getattr(args, 'graph', 0) or 0)
    if k > len(indices):
        msg = f'--graph {k}: the sweep has only {len(indices)} sample(s)'
        raise InputError(msg)
    if k:
        _require_graph()
    quiet = bool(getattr(args, 'quiet', False))
    t0 = time.perf_counter()
    exps = validate(design, indices)  # every sample, before any work (ConfigError: exit 2)
    t_validate = time.perf_counter() - t0
    from cartpend_ros.sweep.detection import attack_free_run

    if (getattr(args, 'calibrate', None) is not None and not getattr(args, 'attack_free', False)
            and not any(attack_free_run(e) for e in exps)):
        msg = (f'--calibrate {args.calibrate:g}: no attack-free run to calibrate on (add '
               '--attack-free, or samples with fdi_attacker.attack.type=none)')
        raise InputError(msg)
    from cartpend_ros.core import compile_notice

    if (notice := compile_notice()) and not quiet:
        print(notice, file=sys.stderr, flush=True)
    client = connect(args.scheduler) if getattr(args, 'scheduler', None) else None
    try:
        return _sweep_into(args, design, indices, exps, only, k, client, quiet, t_validate)
    finally:
        if client is not None:
            client.close()


def _only(args: Any, size: int) -> list[int] | None:
    """The sample indices of ``args.only`` (ints or comma-separated text), None without it."""
    raw = getattr(args, 'only', None)
    if raw is None:
        return None
    items = raw if isinstance(raw, (list, tuple)) else [raw]
    out: list[int] = []
    for v in items:
        for part in str(v).split(','):
            part = part.strip()
            if not part.isdigit() or int(part) >= size:
                msg = f'--only {part!r}: expected a sample index from 0 to {size - 1}'
                raise InputError(msg)
            if int(part) not in out:
                out.append(int(part))
    return out


def _sweep_into(args: Any, design: Design, indices: list[int], exps: list[Experiment],
                only: list[int] | None, k: int, client: Any, quiet: bool, t_validate: float
                ) -> int:
    from cartpend_ros.analysis.rundir import new_run_dir

    outdir = new_run_dir(args.out, 'sweep')
    if not quiet:
        shape = ' x '.join(str(s) for s in design.grid_shape) or 'no grid'
        print(f'sweep: {len(exps)} samples (grid {shape}, random points '
              f'{design.n_random if design.random_axes else 0}, seed {design.seed}) -> '
              f'{outdir}', file=sys.stderr)
    keep = bool(getattr(args, 'keep_tables', False))
    tables = outdir / 'tables'
    if keep:
        tables.mkdir()

    def on_result(r: SampleResult) -> None:
        if keep and r.columns is not None:
            from cartpend_ros.analysis.table import write_table

            write_table(tables / f'sample_{r.index:06d}.csv', r.columns)
            r.columns = None  # written: do not hold every table in memory

    calibrate = getattr(args, 'calibrate', None)
    detection = bool(getattr(args, 'detection', False)) or calibrate is not None
    results, facts = run_samples(list(zip(indices, exps, strict=True)),
                                 scheduler=client, keep_tables=keep,
                                 with_lambda=not getattr(args, 'no_lambda', False),
                                 progress=not quiet, on_result=on_result, detection=detection)
    sim_s = sum(e.n_steps() * e.dt for e in exps)
    twins: list[SampleResult] = []
    if getattr(args, 'attack_free', False):
        sim_s += _attack_free_ratios(results, indices, exps, client, args, quiet, facts,
                                     twins, detection)
    extra: list[str] = []
    if detection:
        from cartpend_ros.sweep.detection import write_detection

        det = write_detection(outdir, exps, results, twins, calibrate_rate=calibrate,
                              figures=not getattr(args, 'no_figures', False))
        extra = det['markdown']
        facts['detection'] = {'file': 'detection.json', 'roc': 'roc.csv'}
    group_by = getattr(args, 'group_by', None) or None
    facts.update({'validate_s': t_validate, 'simulated_s': sim_s,
                  'sim_s_per_wall_s': sim_s / facts['wall_s'] if facts['wall_s'] > 0 else None,
                  'peak_rss_mb': _peak_rss_mb(), 'only': only, 'keep_tables': keep})
    checks: list[GraphCheck] = []
    for j in graph_indices(len(indices), k):
        i = indices[j]
        if not quiet:
            print(f'sweep: replaying sample {i} through the ROS 2 graph', file=sys.stderr)
        try:
            checks.append(graph_check(i, exps[j], outdir / 'graph' / f'sample_{i:06d}'))
        except BaseException as exc:
            write_outputs(outdir, design, results, facts, checks, argv=sys.argv,
                          group_by=group_by, extra_summary=extra)
            from cartpend_ros.graph import Interrupted

            if isinstance(exc, Interrupted):  # the supervisor's SIGINT/SIGTERM
                raise KeyboardInterrupt from None
            raise
        c = checks[-1]
        if not quiet:
            print(f'  sample {i}: {"match" if c.ok else "MISMATCH"} (max |diff| '
                  f'{c.max_abs_diff:.3g}{", " + c.worst_column if c.worst_column else ""}): '
                  f'{c.message.splitlines()[0] if c.message else ""}', file=sys.stderr)
    write_outputs(outdir, design, results, facts, checks, argv=sys.argv,
                  figures=not getattr(args, 'no_figures', False), group_by=group_by,
                  extra_summary=extra)
    n_failed = sum(r.failed for r in results)
    if not quiet:
        rate = facts['sim_s_per_wall_s'] or math.nan
        print(f'wrote {outdir}: {len(results)} samples ({n_failed} failed) in '
              f'{facts["wall_s"]:.1f} s, {rate:.0f} simulated s per wall s', file=sys.stderr)
    if any(not c.ok for c in checks):
        bad = ', '.join(str(c.index) for c in checks if not c.ok)
        msg = f'the ROS 2 graph replay of sample(s) {bad} did not match (see {outdir}/summary.md)'
        raise GraphError(msg)
    return 0


def _attack_free_ratios(results: list[SampleResult], indices: list[int],
                        exps: list[Experiment], client: Any, args: Any, quiet: bool,
                        facts: dict[str, Any], twins: list[SampleResult] | None = None,
                        detection: bool = False) -> float:
    """Run every sample again with the attack off and add the ratios to its metrics (the
    runs themselves into ``twins``); returns the simulated seconds of those runs."""
    from cartpend_ros.experiment import attack_free
    from cartpend_ros.sweep.output import RATIO_SUFFIX
    from cartpend_ros.sweep.stats import with_ratios

    if not quiet:
        print('sweep: the same samples without the attack (--attack-free)', file=sys.stderr)
    free_exps = [attack_free(e) for e in exps]
    free, free_facts = run_samples(list(zip(indices, free_exps, strict=True)),
                                   scheduler=client,
                                   with_lambda=not getattr(args, 'no_lambda', False),
                                   progress=not quiet, detection=detection)
    if twins is not None:
        twins.extend(free)
    with_ratios(results, free, RATIO_SUFFIX)
    facts['attack_free'] = {'wall_s': free_facts['wall_s'],
                            'failed': sum(f.failed for f in free)}
    facts['wall_s'] += free_facts['wall_s']
    return float(sum(e.n_steps() * e.dt for e in free_exps))


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _require_graph() -> None:
    """--graph needs the graph supervisor and the bag reader; fail before any work."""
    import importlib

    for module in ('cartpend_ros.graph', 'cartpend_ros.analysis.bag'):
        try:
            importlib.import_module(module)
        except ImportError as exc:
            msg = f'--graph needs {module}, which cannot be imported here ({exc})'
            raise GraphError(msg) from None
