"""Benchmark of ``cartpend sweep``: end-to-end throughput beside the kernel's, on Dask, and memory.

Run ``.venv/bin/python bench/bench_sweep.py [--samples N] [--duration S] [--timeout S]``
(default: 1,000 samples of the paper experiment, 60 s each, W[1] ~ uniform(-2, 2) and
c2 ~ uniform(0.5, 3); ``--quick``: 200 samples of 10 s, smaller memory runs). Each
measurement runs in its own child process (so its peak RSS is its own, and one that exceeds
``--timeout`` is killed), one after the other on the same machine:

- ``sweep``: ``cartpend sweep`` itself (the CLI: design, validation, chunks, samples.csv,
  sweep.json, summary, figures), wall time end to end and the sweep's own parts
  (``validate_s``, the chunks' ``run_s``, the rest = overhead);
- ``kernel``: ``simulate_batch`` of the same experiments with the metrics streamed and no
  table (what the sweep's chunks compute), in one call; and ``simulate_batch`` of 200 x 20 s
  recording every column (the default) and only t, x, theta;
- ``cluster``: the same sweep through ``--scheduler`` on a ``LocalCluster`` of 2 worker
  processes with one thread each (and one numba thread each: ``NUMBA_NUM_THREADS=1``);
- ``rss``: peak RSS of sweeps (no figures) of growing sample counts at a short duration
  (5,000 and 100,000 samples of 1 s), and of one sample count at growing durations (500
  samples of 1 s and of 60 s), to show what the memory depends on.

Throughputs are simulated seconds per wall second (and per CPU second of the child where it
is the only process). Writes ``bench/results_sweep.json`` (``--out``; ``make bench`` passes
``bench/results_sweep_1000.json``); exits non-zero
if a figure could not be measured (then ``null``, never made up).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PAPER = str(ROOT / 'config' / 'paper.yaml')
VARY = ['fdi_attacker.attack.W[1]=uniform(-2.0, 2.0)', 'ismc_controller.c2=uniform(0.5, 3.0)']


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _warm() -> None:
    # load numba's cached kernels outside the timed part
    from cartpend_ros.core.loop import simulate_batch
    from cartpend_ros.core.params import Experiment

    simulate_batch([Experiment(name='warm')], 0.01, record=(), settle_times=[0.005])


def child_sweep(samples: int, duration: float, seed: int, scheduler: str | None = None,
                figures: bool = True) -> dict[str, Any]:
    """``cartpend sweep`` (its command, :func:`run_sweep`, as the CLI calls it), end to end."""
    from cartpend_ros.sweep import run_sweep

    _warm()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'sweep'
        ns = argparse.Namespace(config=PAPER, vary=VARY, samples=samples, seed=seed,
                                scheduler=scheduler, keep_tables=False, graph=0,
                                duration=duration, set=None, out=str(out), quiet=True,
                                no_figures=not figures)
        c0, t0 = time.process_time(), time.perf_counter()
        code = run_sweep(ns)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        doc = json.loads((out / 'sweep.json').read_text())
        csv_bytes = (out / 'samples.csv').stat().st_size
    run = doc['run']
    sim_s = run['simulated_s']
    return {'exit': code, 'samples': samples, 'duration_s': duration, 'simulated_s': sim_s,
            'wall_s': wall, 'cpu_s': cpu, 'sim_s_per_wall_s': sim_s / wall,
            'sim_s_per_cpu_s': sim_s / cpu, 'validate_s': run['validate_s'],
            'run_s': run['wall_s'], 'overhead_s': wall - run['wall_s'],
            'overhead_share': (wall - run['wall_s']) / wall,
            'samples_csv_s': run.get('samples_csv_s'), 'figures_s': run.get('figures_s'),
            'overhead_without_figures_share': (wall - run['wall_s'] - run.get('figures_s', 0.0))
            / wall, 'chunk_size': run['chunk_size'],
            'chunks': run['chunks'], 'backend': run['backend'], 'samples_csv_bytes': csv_bytes,
            'peak_rss_mb': _rss_mb()}


def child_kernel(samples: int, duration: float, seed: int) -> dict[str, Any]:
    """The batch kernel on the sweep's experiments (metrics streamed), and the two
    recording cases of ``simulate_batch``."""
    from cartpend_ros.core.loop import simulate_batch
    from cartpend_ros.core.metric_rules import default_settle_time
    from cartpend_ros.sweep import build_design, validate

    _warm()
    exps = validate(build_design(PAPER, VARY, samples=samples, seed=seed, duration=duration))
    settle = [default_settle_time(duration)] * len(exps)
    c0, t0 = time.process_time(), time.perf_counter()
    simulate_batch(exps, record=(), with_lambda=True, settle_times=settle)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim_s = samples * duration
    out: dict[str, Any] = {'streamed': {'samples': samples, 'duration_s': duration,
                                        'wall_s': wall, 'sim_s_per_wall_s': sim_s / wall,
                                        'sim_s_per_cpu_s': sim_s / cpu}}
    small = validate(build_design(PAPER, VARY, samples=200, seed=seed, duration=20.0))
    for name, kw in (('default_columns', {}),
                     ('x_theta', {'record': ['t', 'x', 'theta'], 'with_lambda': False})):
        walls = []
        for _ in range(3):
            t0 = time.perf_counter()
            res = simulate_batch(small, **kw)  # type: ignore[arg-type]
            walls.append(time.perf_counter() - t0)
            del res
        best = sorted(walls)[1]
        out[name] = {'samples': 200, 'duration_s': 20.0, 'wall_s_median': best,
                     'walls_s': walls, 'sim_s_per_wall_s': 4000.0 / best}
    out['peak_rss_mb'] = _rss_mb()
    return out


def child_cluster(samples: int, duration: float, seed: int) -> dict[str, Any]:
    """The sweep through ``--scheduler`` on a LocalCluster of 2 worker processes."""
    from distributed import Client, LocalCluster

    # one numba thread per worker process (as many as its one Dask thread): two workers of
    # the default two threads each would run four threads on the two cores
    os.environ['NUMBA_NUM_THREADS'] = '1'
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    client = Client(cluster)  # type: ignore[no-untyped-call]
    client.run(_warm)
    try:
        res = child_sweep(samples, duration, seed, scheduler=cluster.scheduler_address)
    finally:
        client.close()  # type: ignore[no-untyped-call]
        cluster.close()  # type: ignore[no-untyped-call]
    return res


def _run_child(mode: str, args: list[str], timeout: float) -> tuple[dict[str, Any] | None, str]:
    cmd = [sys.executable, __file__, '--child', mode, *args]
    try:
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, timeout=timeout,
                              check=False)
    except subprocess.TimeoutExpired:
        return None, f'{mode}: no result within {timeout:g} s (killed)'
    if proc.returncode != 0:
        return None, f'{mode}: exited with {proc.returncode}'
    try:
        return json.loads(proc.stdout.strip().splitlines()[-1]), ''
    except (ValueError, IndexError) as exc:
        return None, f'{mode}: unreadable result ({exc})'


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--samples', type=int, default=1000)
    p.add_argument('--duration', type=float, default=60.0, help='s per sample (default 60)')
    p.add_argument('--quick', action='store_true', help='200 samples of 10 s')
    p.add_argument('--seed', type=int, default=1)
    p.add_argument('--no-cluster', action='store_true')
    p.add_argument('--no-rss', action='store_true')
    p.add_argument('--timeout', type=float, default=1800.0, help='wall s per child')
    p.add_argument('--out', default=str(ROOT / 'bench' / 'results_sweep.json'),
                   help='JSON to write (make bench: results_sweep_1000.json)')
    p.add_argument('--child', help=argparse.SUPPRESS)
    p.add_argument('--figures', type=int, default=1, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    samples, duration = (200, 10.0) if args.quick else (args.samples, args.duration)
    if args.child:
        fn = {'sweep': child_sweep, 'kernel': child_kernel, 'cluster': child_cluster}
        if args.child == 'sweep':
            print(json.dumps(child_sweep(samples, duration, args.seed,
                                         figures=bool(args.figures))))
        else:
            print(json.dumps(fn[args.child](samples, duration, args.seed)))
        return 0
    doc: dict[str, Any] = {
        'benchmark': 'cartpend sweep end to end, beside the kernel, on a LocalCluster, RSS',
        'vary': VARY, 'samples': samples, 'duration_s': duration,
        'machine': {'cpus': os.cpu_count(), 'platform': platform.platform(),
                    'python': platform.python_version()},
        'load_before': list(os.getloadavg()), 'errors': [],
    }
    # the throughput cases once each, kernel and sweep back to back
    base = ['--samples', str(samples), '--duration', str(duration), '--seed', str(args.seed)]
    plan = [('kernel', base), ('sweep', base)]
    if not args.no_cluster:
        plan.append(('cluster', base))
    t0 = time.perf_counter()
    for mode, a in plan:
        print(f'   sweep bench: {mode}', file=sys.stderr, flush=True)
        doc[mode], err = _run_child(mode, a, args.timeout)
        if err:
            doc['errors'].append(err)
    if not args.no_rss:
        # memory against samples (short runs) and against run length (few samples)
        # (100,000 samples measured, not extrapolated: the acceptance figure of issue 17)
        counts = [2000, 8000] if args.quick else [5000, 100_000]
        durs = [1.0, 20.0] if args.quick else [1.0, 60.0]
        rss: dict[str, Any] = {'by_samples': [], 'by_duration': []}
        for n in counts:
            r, err = _run_child('sweep', ['--samples', str(n), '--duration', '1.0',
                                          '--figures', '0'], args.timeout)
            rss['by_samples'].append({'samples': n, 'duration_s': 1.0,
                                      'peak_rss_mb': r and r['peak_rss_mb']})
            if err:
                doc['errors'].append(err)
        for d in durs:
            r, err = _run_child('sweep', ['--samples', '500', '--duration', str(d),
                                          '--figures', '0'], args.timeout)
            rss['by_duration'].append({'samples': 500, 'duration_s': d,
                                       'peak_rss_mb': r and r['peak_rss_mb']})
            if err:
                doc['errors'].append(err)
        pts = [(x['samples'], x['peak_rss_mb']) for x in rss['by_samples']]
        if all(v is not None for _, v in pts) and len(pts) == 2:
            (n0, r0), (n1, r1) = pts
            slope = (r1 - r0) / (n1 - n0)
            rss['mb_per_sample'] = slope
            if n1 == 100_000:
                rss['measured_100000_mb'] = r1
            else:
                rss['extrapolated_100000_mb'] = r1 + slope * (100_000 - n1)
        doc['rss'] = rss
    doc['total_wall_s'] = time.perf_counter() - t0
    doc['load_after'] = list(os.getloadavg())
    k, s = doc.get('kernel'), doc.get('sweep')
    if k and s:
        doc['sweep_vs_kernel'] = s['sim_s_per_wall_s'] / k['streamed']['sim_s_per_wall_s']
    Path(args.out).write_text(json.dumps(doc, indent=2) + '\n', encoding='utf-8')
    if k and s:
        print(f'sweep {samples} x {duration:g} s: {s["sim_s_per_wall_s"]:.0f} sim s/s end to '
              f'end ({s["overhead_share"] * 100:.1f} % outside the chunks); kernel beside it '
              f'{k["streamed"]["sim_s_per_wall_s"]:.0f} (ratio {doc["sweep_vs_kernel"]:.2f}); '
              f'simulate_batch 200 x 20 s default columns '
              f'{k["default_columns"]["sim_s_per_wall_s"]:.0f}, x, theta '
              f'{k["x_theta"]["sim_s_per_wall_s"]:.0f}')
    c = doc.get('cluster')
    if c:
        print(f'LocalCluster 2 workers: {c["sim_s_per_wall_s"]:.0f} sim s/s')
    if 'rss' in doc:
        print(f'rss: {json.dumps(doc["rss"])}')
    print(f'load {doc["load_before"][0]:.1f} -> {doc["load_after"][0]:.1f}; wrote {args.out}')
    for e in doc['errors']:
        print(f'error: {e}', file=sys.stderr)
    return 1 if doc['errors'] else 0


if __name__ == '__main__':
    sys.exit(main())
