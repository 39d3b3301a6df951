"""Soak test: the realtime graph for many minutes; memory growth, missed steps, completeness.

    .venv/bin/python bench/bench_soak.py [--minutes 10] [--config config/paper.yaml]
        [--set NAME=VALUE ...] [--every 5] [--out bench/results_soak.json] [--keep]

Runs ``config`` in ``mode: realtime`` through the real graph (:func:`run_experiment_graph`,
no analysis), samples ``VmRSS`` of every node process (and of the supervisor) from
``/proc/<pid>/status`` every ``--every`` seconds, and reports as JSON:

- ``rss``: per process the first sample after warm-up (10 % of the run), the last, the peak,
  and the growth in percent (goal: <= 10 %);
- ``missed``: late and missing commands and safe-action steps, from the plant's last
  ``/plant/status`` in the bag (cumulative counters) and the count of flagged steps;
- ``deadlock``: whether the run ended (``done``) within its duration plus a margin;
- ``lost``: per-step topics whose message count in the bag differs from the step count (the
  count found);
- ``cpu_pct``: per process the share of one core it used after warm-up.

The bag is deleted afterwards unless ``--keep`` (ten minutes at 1 kHz is ~0.7 GB).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
NODES = {'plant': 'plant', 'ismc_controller': 'controller', 'fdi_attacker': 'attacker',
         'attack_detector': 'detector', 'recorder': 'recorder'}
PER_STEP = ('/joint_states', '/clock', '/reference', '/effort_cmd', '/effort',
            '/attack/signal', '/ismc/state', '/detector/residual', '/detector/alarm')


def node_pids(config: Path) -> dict[str, int]:
    """Node name -> PID of the processes started with this run's config.yaml."""
    out: dict[str, int] = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            argv = (Path('/proc') / entry / 'cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        args = [a.decode(errors='replace') for a in argv if a]
        if str(config) not in args:
            continue
        for name, module in NODES.items():
            if name in (Path(a).name for a in args[:2]) or f'cartpend_ros.nodes.{module}' in args:
                out[name] = int(entry)
    return out


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process (all its threads) so far."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class Sampler(threading.Thread):
    """Every ``every`` s: (t, {process: VmRSS kB}) and (t, {process: CPU s})."""

    def __init__(self, config: Path, every: float) -> None:
        super().__init__(daemon=True)
        self.config, self.every = config, every
        self.samples: list[tuple[float, dict[str, int]]] = []
        self.cpu: list[tuple[float, dict[str, float]]] = []
        self.stop = threading.Event()
        self.t0 = time.monotonic()

    def run(self) -> None:
        while not self.stop.wait(self.every):
            pids = node_pids(self.config) if self.config.exists() else {}
            pids['supervisor'] = os.getpid()
            row = {n: v for n, p in pids.items() if (v := rss_kib(p)) is not None}
            t = time.monotonic() - self.t0
            self.samples.append((t, row))
            self.cpu.append((t, {n: c for n, p in pids.items() if (c := cpu_s(p)) is not None}))


def cpu_report(samples: list[tuple[float, dict[str, float]]], warmup_s: float
               ) -> dict[str, float]:
    """Per process: the share of one core it used after warm-up, in percent."""
    out: dict[str, float] = {}
    names = sorted({n for _, row in samples for n in row})
    for n in names:
        series = [(t, row[n]) for t, row in samples if n in row and t >= warmup_s]
        if len(series) >= 2 and series[-1][0] > series[0][0]:
            out[n] = round(100.0 * (series[-1][1] - series[0][1])
                           / (series[-1][0] - series[0][0]), 1)
    return out


def rss_report(samples: list[tuple[float, dict[str, int]]], warmup_s: float) -> dict[str, Any]:
    out: dict[str, Any] = {}
    names = sorted({n for _, row in samples for n in row})
    for n in names:
        series = [(t, row[n]) for t, row in samples if n in row]
        after = [s for s in series if s[0] >= warmup_s] or series
        first, last = after[0][1], after[-1][1]
        out[n] = {'first_kib': first, 'last_kib': last, 'peak_kib': max(v for _, v in series),
                  'start_kib': series[0][1], 'samples': len(series),
                  'growth_pct': round(100.0 * (last - first) / first, 2) if first else None}
    return out


def bag_report(bag: Path, n_steps: int) -> dict[str, Any]:
    """Message counts per topic and the plant's last status, without decoding every message."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    mcap_file = sorted(bag.glob('*.mcap'))[0]
    counts: dict[str, int] = {}
    last_status: Any = None
    safe_steps = 0
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f)
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == '/plant/status':
                last_status = deserialize_message(message.data, JointState)
                i = list(last_status.name).index('safe_action')
                safe_steps += last_status.position[i] == 1.0
    status = dict(zip(last_status.name, last_status.position, strict=True)) if last_status \
        else {}
    lost = {t: counts.get(t, 0) for t in PER_STEP if counts.get(t, 0) != n_steps}
    return {'counts': counts, 'last_status': status, 'safe_action_steps': int(safe_steps),
            'lost': lost, 'bag_bytes': mcap_file.stat().st_size}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--minutes', type=float, default=10.0)
    parser.add_argument('--config', default=str(ROOT / 'config' / 'paper.yaml'))
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE')
    parser.add_argument('--every', type=float, default=5.0, help='RSS sampling period, s')
    parser.add_argument('--out', default=str(ROOT / 'bench' / 'results_soak.json'))
    parser.add_argument('--keep', action='store_true', help='keep the run directory and bag')
    args = parser.parse_args(argv)

    from cartpend_ros.analysis.rundir import new_run_dir
    from cartpend_ros.experiment import load_experiment, parse_override
    from cartpend_ros.graph import run_experiment_graph

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    overrides: dict[str, object] = dict(parse_override(s) for s in args.set)
    exp0 = load_experiment(args.config, overrides)
    duration = round(args.minutes * 60.0 / exp0.dt) * exp0.dt_ns / 1e9
    overrides.update({'mode': 'realtime', 'duration': duration})
    exp = load_experiment(args.config, overrides)
    base = Path(tempfile.mkdtemp(prefix='cartpend-soak-'))
    rundir = new_run_dir(base / 'run', exp.name)
    sampler = Sampler(rundir / 'config.yaml', args.every)
    print(f'soak: {exp.name}, realtime, dt = {exp.dt} s, {duration} s ({exp.n_steps()} steps), '
          f'run directory {rundir}', file=sys.stderr)
    sampler.start()
    t0 = time.monotonic()
    res = run_experiment_graph(exp, rundir, quiet=False)
    wall = time.monotonic() - t0
    sampler.stop.set()
    sampler.join()
    n = exp.n_steps()
    report: dict[str, Any] = {
        'config': args.config, 'set': args.set, 'dt': exp.dt, 'duration_s': duration,
        'n_steps': n, 'wall_s': round(wall, 1), 'exit_code': res.exit_code,
        'message': res.message, 'node_codes': res.node_codes,
        # startup (~5 s) + duration + the recorder's drain; a hang would hit the watchdog
        'deadlock': wall > duration + 120.0,
        'rss': rss_report(sampler.samples, warmup_s=max(10.0, 0.1 * duration)),
        'cpu_pct': cpu_report(sampler.cpu, warmup_s=max(10.0, 0.1 * duration)),
    }
    try:
        report['bag'] = bag_report(res.bag, n)
        st = report['bag']['last_status']
        report['missed'] = {'late': st.get('late'), 'missing': st.get('missing'),
                            'safe_action_steps': report['bag']['safe_action_steps'],
                            'fraction': (st.get('late', 0) + st.get('missing', 0)) / n}
        report['lost'] = report['bag']['lost']
    except Exception as exc:
        report['bag_error'] = f'{type(exc).__name__}: {exc}'
    growth = {k: v['growth_pct'] for k, v in report['rss'].items()}
    report['rss_ok'] = all(g is not None and g <= 10.0 for g in growth.values())
    Path(args.out).write_text(json.dumps(report, indent=2) + '\n')
    print(json.dumps({k: report.get(k) for k in ('exit_code', 'deadlock', 'lost', 'missed',
                                                  'rss_ok')}, indent=2))
    print(f'rss growth %: {growth}', file=sys.stderr)
    print(f'cpu % of one core: {report["cpu_pct"]}', file=sys.stderr)
    if not args.keep:
        shutil.rmtree(base, ignore_errors=True)
    return 0 if res.exit_code == 0 and not report.get('lost') and report['rss_ok'] else 1


if __name__ == '__main__':
    sys.exit(main())
