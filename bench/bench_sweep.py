"""Benchmark of ``cartpend sweep``: throughput of a random design run locally.

Run ``.venv/bin/python bench/bench_sweep.py [--samples N] [--duration S] [--timeout S]``
(default: 10,000 samples of the paper experiment, 2 s each, W[1] ~ uniform(-2, 2) and
c2 ~ normal(1.7, 0.2); ``--quick`` is 500 samples). The sweep runs in a child process (so its
peak RSS is its own, and a run that exceeds ``--timeout`` is killed); measured there:

- ``validate_s``: building and validating every sample's Experiment;
- ``run_s``: the chunks through simulate_batch and compute_metrics (local, in-process);
- ``sim_s_per_wall_s``: simulated seconds (samples x duration) per wall second of ``run_s``,
  and per CPU second;
- the peak RSS of the child, the chunk size and the load average before and after (the machine
  is shared: a figure measured under load says so).

Writes JSON to ``bench/results_sweep.json`` (``--out``) and exits non-zero if the figure could
not be measured (timeout, a crash): the figures are then ``null``, never made up.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

VARY = ['fdi_attacker.attack.W[1]=uniform(-2.0, 2.0)', 'ismc_controller.c2=normal(1.7, 0.2)']


def child(samples: int, duration: float, seed: int) -> dict[str, Any]:
    """The measurement itself (in the child process)."""
    from cartpend_ros.sweep import build_design, run_samples, validate

    t0 = time.perf_counter()
    design = build_design(ROOT / 'config' / 'paper.yaml', VARY, samples=samples, seed=seed,
                          duration=duration)
    exps = validate(design)
    validate_s = time.perf_counter() - t0
    # warm-up: load numba's cached kernels outside the timed part
    run_samples([(0, exps[0].replace(duration=exps[0].dt * 10))], progress=False)
    c0, t1 = time.process_time(), time.perf_counter()
    results, facts = run_samples(list(enumerate(exps)), progress=True)
    run_s, cpu_s = time.perf_counter() - t1, time.process_time() - c0
    sim_s = sum(e.n_steps() * e.dt for e in exps)
    return {
        'samples': samples, 'duration_s': duration, 'simulated_s': sim_s,
        'validate_s': validate_s, 'validate_ms_per_sample': 1e3 * validate_s / samples,
        'run_s': run_s, 'cpu_s': cpu_s, 'sim_s_per_wall_s': sim_s / run_s,
        'sim_s_per_cpu_s': sim_s / cpu_s, 'samples_per_s': samples / run_s,
        'failed': sum(r.failed for r in results), 'chunk_size': facts['chunk_size'],
        'chunks': facts['chunks'], 'backend': facts['backend'],
        'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--samples', type=int, default=10_000)
    p.add_argument('--quick', action='store_true', help='500 samples')
    p.add_argument('--duration', type=float, default=2.0, help='s per sample (default 2)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--timeout', type=float, default=1800.0, help='wall s before giving up')
    p.add_argument('--out', default=str(ROOT / 'bench' / 'results_sweep.json'))
    p.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    samples = 500 if args.quick else args.samples
    if args.child:
        print(json.dumps(child(samples, args.duration, args.seed)))
        return 0
    doc: dict[str, Any] = {
        'benchmark': 'cartpend sweep, local in-process', 'vary': VARY,
        'samples': samples, 'duration_s': args.duration, 'timeout_s': args.timeout,
        'machine': {'cpus': os.cpu_count(), 'platform': platform.platform(),
                    'python': platform.python_version()},
        'load_before': list(os.getloadavg()), 'result': None, 'error': None,
    }
    cmd = [sys.executable, __file__, '--child', '--samples', str(samples), '--duration',
           str(args.duration), '--seed', str(args.seed)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, timeout=args.timeout,
                              check=False)
        if proc.returncode != 0:
            doc['error'] = f'the sweep exited with {proc.returncode}'
        else:
            doc['result'] = json.loads(proc.stdout.strip().splitlines()[-1])
    except subprocess.TimeoutExpired:
        doc['error'] = f'no result within --timeout {args.timeout:g} s (killed)'
    except (ValueError, IndexError) as exc:
        doc['error'] = f'unreadable result: {exc}'
    doc['total_wall_s'] = time.perf_counter() - t0
    doc['load_after'] = list(os.getloadavg())
    Path(args.out).write_text(json.dumps(doc, indent=2) + '\n', encoding='utf-8')
    r = doc['result']
    if r is None:
        print(f'error: {doc["error"]}', file=sys.stderr)
        return 1
    print(f'{r["samples"]} samples x {r["duration_s"]:g} s: {r["sim_s_per_wall_s"]:.0f} '
          f'simulated s per wall s ({r["sim_s_per_cpu_s"]:.0f} per CPU s), '
          f'{r["samples_per_s"]:.0f} samples/s; validate {r["validate_ms_per_sample"]:.2f} '
          f'ms/sample; chunks of {r["chunk_size"]}; peak RSS {r["peak_rss_mb"]:.0f} MB; load '
          f'{doc["load_before"][0]:.1f} -> {doc["load_after"][0]:.1f}; wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
