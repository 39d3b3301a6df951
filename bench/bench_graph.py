#!/usr/bin/env python3
"""Benchmark the ROS 2 graph against the bare rclpy floor, measured side by side in one run.

    python bench/bench_graph.py [--quick] [--steps N] [--repeat R] [--realtime-s S]

Figures (medians of R repetitions):

- bare floor: ``bench/bare_pipeline.py`` (3-hop JointState lockstep, raw subscriber), with
  ``EventsExecutor`` and ``SingleThreadedExecutor``, with the minimal 4 topics and with the real
  graph's 7 per-step topics;
- the bare graph: ``bench/bare_graph.py``, the graph's own seats, topics, subscriptions, QoS
  and executor with nothing computed, beside each lockstep case below (recorded, recorded
  without the detector, unrecorded), and each case's ratio to it; and the floor of a leaner
  design (``--lean``: the detector fed by ``/ismc/state`` alone, no ``/detector/alarm``);
- the real graph in lockstep, with and without the recorder (steps/s from the plant's own
  ``done: N steps in X s`` line: the loop alone, without start-up), and recorded without the
  attack detector (``cartpend run --no-detector``): the fifth node's cost, side by side (the
  unrecorded graph runs without the detector too: nothing would read it);
- time from starting the five processes to the first step;
- realtime mode at 1/dt = 1 kHz: on-time share, state-to-effort latency p50/p99/max (from the
  bag's /plant/status), late and missing commands;
- peak RSS of each node (VmHWM at exit is not available after the fact, so the maximum VmRSS
  sampled while it ran).

Writes bench/results_graph.json. Exits non-zero if a figure cannot be measured; a failed
realtime run is written as such (``realtime.failed``: why) beside the lockstep figures, and
the exit code is 1.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bare_graph import bare_graph  # noqa: E402

from cartpend_ros.experiment import dump_experiment, load_experiment  # noqa: E402
from cartpend_ros.graph import (  # noqa: E402
    allocate_domain,
    graph_environment,
    run_experiment_graph,
    start_node,
)

DONE = re.compile(r'done: (\d+) steps in ([0-9.]+) s')


def bare(executor: str, topics: str, steps: int) -> float:
    lease = allocate_domain()
    env = graph_environment(lease.domain_id)
    script = str(REPO / 'bench' / 'bare_pipeline.py')
    try:
        others = [subprocess.Popen([sys.executable, script, role, executor, topics, str(steps)],
                                   env=env, stdout=subprocess.DEVNULL)
                  for role in ('sink', 'hop2', 'hop1')]
        out = subprocess.run([sys.executable, script, 'master', executor, topics, str(steps)],
                             env=env, capture_output=True, text=True, timeout=600, check=False)
        for p in others:
            try:
                p.wait(60)
            except subprocess.TimeoutExpired:  # the master has measured; don't hang on a hop
                p.kill()
                p.wait()
    finally:
        lease.close()
    if out.returncode != 0:
        raise RuntimeError(f'bare pipeline failed: {out.stderr.strip()}')
    return float(out.stdout.strip().splitlines()[-1])


def _floor(steps: int, **kw: bool) -> float:
    """One bare-graph run (bench/bare_graph.py), NaN (with a line on stderr) if it failed."""
    try:
        return bare_graph(steps, **kw)
    except (RuntimeError, subprocess.TimeoutExpired, ValueError) as exc:
        print(f'warning: bare graph {kw or ""} not measured: {exc}', file=sys.stderr)
        return float('nan')


class RssSampler:
    """Samples VmRSS of given PIDs every 0.5 s in a thread; keeps the maximum per name."""

    def __init__(self) -> None:
        self.pids: dict[str, int] = {}
        self.peak: dict[str, int] = {}
        self.stop = False
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        while not self.stop:
            for name, pid in list(self.pids.items()):
                try:
                    text = Path(f'/proc/{pid}/status').read_text()
                except OSError:
                    continue
                m = re.search(r'VmRSS:\s+(\d+) kB', text)
                if m:
                    self.peak[name] = max(self.peak.get(name, 0), int(m.group(1)) * 1024)
            time.sleep(0.5)


def graph_lockstep(config: Path, duration: float, recorder: bool, tmp: Path,
                   detector: bool = True) -> tuple[float, float, dict[str, int]]:
    """(steps/s of the loop, seconds from process start to step 0, peak RSS per node)."""
    exp = load_experiment(config, {'duration': duration}, name='bench')
    rundir = Path(tempfile.mkdtemp(dir=tmp))
    sampler = RssSampler()
    t0 = time.time()
    if recorder:
        # the real thing, through the supervisor
        watcher = threading.Thread(target=_watch_pids, args=(rundir, sampler), daemon=True)
        watcher.start()
        res = run_experiment_graph(exp, rundir, quiet=True, detector=detector)
        if res.exit_code != 0:
            raise RuntimeError(f'graph failed: {res.message}')
    else:
        (rundir / 'config.yaml').write_text(dump_experiment(exp))
        lease = allocate_domain()
        env = graph_environment(lease.domain_id)
        extra = ['-p', 'graph.recorder:=false', '-p', 'graph.detector:=false']
        procs = [start_node(n, rundir / 'config.yaml', rundir / 'logs', env, extra)
                 for n in ('fdi_attacker', 'ismc_controller', 'plant')]
        for p in procs:
            sampler.pids[p.name] = p.popen.pid
        try:
            deadline = time.monotonic() + 600
            while time.monotonic() < deadline and not DONE.search(_text(procs[2].log)):
                if any(p.popen.poll() is not None for p in procs):
                    raise RuntimeError('a node exited: ' + procs[2].tail())
                time.sleep(0.2)
        finally:
            for p in reversed(procs):
                p.stop()
            lease.close()
    sampler.stop = True
    log = _text(rundir / 'logs' / 'plant.log')
    m = DONE.search(log)
    if not m:
        raise RuntimeError(f'no done line in the plant log:\n{log[-2000:]}')
    n, wall = int(m.group(1)), float(m.group(2))
    ready = re.search(r'\[INFO\] \[([0-9.]+)\] \[plant\]: graph ready', log)
    startup = float(ready.group(1)) - t0 if ready else float('nan')
    return n / wall, startup, dict(sampler.peak)


def _watch_pids(rundir: Path, sampler: RssSampler) -> None:
    """Find the node processes of a supervised run (by their log path) and sample them."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(sampler.pids) < 5 and not sampler.stop:
        for pid in os.listdir('/proc'):
            if not pid.isdigit():
                continue
            try:
                cmd = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
            except OSError:
                continue
            if str(rundir / 'config.yaml').encode() in cmd:
                name = Path(cmd[1].decode() if len(cmd) > 1 else cmd[0].decode()).name
                if name in ('plant', 'ismc_controller', 'fdi_attacker', 'attack_detector',
                            'recorder'):
                    sampler.pids.setdefault(name, int(pid))
        time.sleep(0.2)


def _text(path: Path) -> str:
    try:
        return path.read_text(errors='replace')
    except OSError:
        return ''


def realtime(config: Path, seconds: float, tmp: Path) -> dict[str, float]:
    import numpy as np

    from cartpend_ros.analysis.bag import read_bag

    exp = load_experiment(config, {'duration': seconds, 'mode': 'realtime'}, name='rt')
    rundir = Path(tempfile.mkdtemp(dir=tmp))
    res = run_experiment_graph(exp, rundir, quiet=True)
    if res.exit_code != 0:
        raise RuntimeError(f'realtime graph failed: {res.message}')
    cols = read_bag(rundir / 'bag').columns
    lat = cols['latency']
    ok = np.isfinite(lat)
    return {
        'steps': float(len(lat)),
        'on_time_share': float(ok.mean()),
        'latency_p50_ms': float(np.percentile(lat[ok], 50) * 1e3),
        'latency_p99_ms': float(np.percentile(lat[ok], 99) * 1e3),
        'latency_max_ms': float(lat[ok].max() * 1e3),
        'late': float(np.nansum(cols['late'])),
        'missing': float(np.nansum(cols['missing'])),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='fewer steps and repetitions')
    ap.add_argument('--steps', type=int, default=None)
    ap.add_argument('--repeat', type=int, default=None)
    ap.add_argument('--realtime-s', type=float, default=None)
    ap.add_argument('--out', default=str(REPO / 'bench' / 'results_graph.json'))
    args = ap.parse_args()
    steps = args.steps or (3000 if args.quick else 20000)
    repeat = args.repeat or (1 if args.quick else 3)
    rt_s = args.realtime_s or (5.0 if args.quick else 60.0)
    config = REPO / 'config' / 'paper.yaml'
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    results: dict[str, object] = {'steps': steps, 'repeat': repeat}
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        bare_res = {}
        for ex in ('events', 'single'):
            for tp in ('minimal', 'graph'):
                vals = [bare(ex, tp, steps) for _ in range(repeat)]
                bare_res[f'{ex}_{tp}'] = statistics.median(vals)
                print(f'bare {ex:6s} {tp:7s}: {bare_res[f"{ex}_{tp}"]:8.0f} steps/s', flush=True)
        results['bare_steps_per_s'] = bare_res
        rec, nodet, norec, startups, rss = [], [], [], [], {}
        floors: dict[str, list[float]] = {'recorded': [], 'recorded_lean': [],
                                          'recorded_no_detector': [], 'unrecorded': []}
        for _ in range(repeat):
            # each case beside its bare floor (bench/bare_graph.py: the same processes,
            # topics and subscriptions, nothing computed), one after the other
            sps, start, peak = graph_lockstep(config, steps / 1000.0, True, tmp)
            rec.append(sps)
            floors['recorded'].append(_floor(steps))
            # the floor of a leaner design: the detector on /ismc/state alone, no alarm topic
            floors['recorded_lean'].append(_floor(steps, lean=True))
            startups.append(start)
            rss = {k: max(v, rss.get(k, 0)) for k, v in peak.items()}
            sps3, _, _ = graph_lockstep(config, steps / 1000.0, True, tmp, detector=False)
            nodet.append(sps3)
            floors['recorded_no_detector'].append(_floor(steps, detector=False))
            sps2, _, _ = graph_lockstep(config, steps / 1000.0, False, tmp)
            norec.append(sps2)
            floors['unrecorded'].append(_floor(steps, detector=False, recorder=False))
        # a floor that could not be measured is null (never made up), not a failed benchmark
        results['bare_graph_steps_per_s'] = {
            k: statistics.median(f) if (f := [x for x in v if x == x]) else None
            for k, v in floors.items()}
        print('bare graph (the same seats and topics, nothing computed): '
              + ', '.join(f'{k} {v:.0f}' for k, v in results['bare_graph_steps_per_s'].items())
              + ' steps/s', flush=True)
        results['graph_steps_per_s_recorded'] = statistics.median(rec)
        results['graph_steps_per_s_recorded_no_detector'] = statistics.median(nodet)
        results['detector_cost_ratio'] = (results['graph_steps_per_s_recorded']
                                          / results['graph_steps_per_s_recorded_no_detector'])
        results['graph_steps_per_s_unrecorded'] = statistics.median(norec)
        results['graph_startup_s'] = statistics.median(startups)
        results['graph_peak_rss_bytes'] = rss
        print(f'graph recorded: {results["graph_steps_per_s_recorded"]:.0f} steps/s, '
              f'without the detector: '
              f'{results["graph_steps_per_s_recorded_no_detector"]:.0f} steps/s, unrecorded: '
              f'{results["graph_steps_per_s_unrecorded"]:.0f} steps/s, '
              f'start-up {results["graph_startup_s"]:.2f} s', flush=True)
        bg = results['bare_graph_steps_per_s']
        results['ratio_to_bare_graph'] = {
            k: (results[g] / bg[k] if bg[k] else None) for k, g in (
                ('recorded', 'graph_steps_per_s_recorded'),
                ('recorded_no_detector', 'graph_steps_per_s_recorded_no_detector'),
                ('unrecorded', 'graph_steps_per_s_unrecorded'))}
        results['ratio_recorded_to_bare_events_graph'] = (
            results['graph_steps_per_s_recorded'] / bare_res['events_graph'])
        results['ratio_recorded_to_bare_events_minimal'] = (
            results['graph_steps_per_s_recorded'] / bare_res['events_minimal'])
        # a failed realtime run is a result too: the lockstep figures above are still written
        try:
            results['realtime'] = realtime(config, rt_s, tmp)
        except RuntimeError as exc:
            results['realtime'] = {'steps': rt_s * 1000.0, 'failed': str(exc)}
        print(f'realtime {rt_s:.0f} s: {results["realtime"]}', flush=True)
    Path(args.out).write_text(json.dumps(results, indent=2) + '\n')
    print(f'wrote {args.out}')
    return 1 if 'failed' in results['realtime'] else 0


if __name__ == '__main__':
    raise SystemExit(main())
