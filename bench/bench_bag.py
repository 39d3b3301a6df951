"""Benchmark of :func:`cartpend_ros.analysis.bag.read_bag` against three ways to read a bag.

Run ``.venv/bin/python bench/bench_bag.py [--bag PATH] [--quick]``. On a bag with every topic of
the graph (default: a 60 s paper run made once with the real graph and cached under
``bench/.cache/``; ``--quick``: a 10 s one, 3 repetitions), each case runs cold, in a fresh
interpreter per repetition (at least 3, the median is reported), timed from before its imports
to the end, with its peak RSS:

a. ``read_bag``: the bag into the run table (every message read; the table topics decoded);
b. rosbags ``AnyReader`` + ``deserialize`` of every message (the plain rosbags loop);
c. mcap_ros2 ``DecoderFactory`` + ``make_reader(...).iter_decoded_messages()``, every message;
d. mcap ``StreamReader`` record iteration, no decoding (the floor of any mcap-based reader).

Also: read_bag's peak RSS on the first half of the bag (a truncated copy, salvaged), to show
that its memory grows linearly with the bag. Prints a Markdown table, writes
``bench/results_bag.json``, and exits non-zero if a measurement could not be made (its figure
is then ``null``, never made up).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _machine import cpu_model

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / 'bench' / '.cache'
TARGET, GOAL = 2.0, 4.0  # read_bag per message vs the rosbags loop: required, hoped for

CASES = {
    'read_bag': 'read_bag (cartpend_ros.analysis.bag)',
    'rosbags': 'rosbags AnyReader + deserialize',
    'mcap_ros2': 'mcap_ros2 DecoderFactory, iter_decoded_messages',
    'mcap_raw': 'mcap StreamReader, records only',
}


class MeasurementError(RuntimeError):
    """A figure could not be measured."""


# -- the workers (one fresh interpreter each) --------------------------------------------------
def worker(case: str, bag: Path) -> dict[str, Any]:
    """Run one case on ``bag``; imports are inside the timing (a cold start)."""
    t0, c0 = time.perf_counter(), time.process_time()
    if case == 'read_bag':
        sys.path.insert(0, str(ROOT))
        from cartpend_ros.analysis.bag import read_bag

        data = read_bag(bag)
        n = data.n_messages
        extra = {'rows': data.n_rows, 'warnings': len(data.warnings), 'salvaged': data.salvaged}
    elif case == 'rosbags':
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        n = 0
        with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            for conn, _, raw in reader.messages():
                reader.deserialize(raw, conn.msgtype)
                n += 1
        extra = {}
    elif case == 'mcap_ros2':
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        n = 0
        with mcap_file(bag).open('rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _ in reader.iter_decoded_messages():
                n += 1
        extra = {}
    elif case == 'mcap_raw':
        from mcap.records import Message
        from mcap.stream_reader import StreamReader

        n = 0
        with mcap_file(bag).open('rb') as f:
            for rec in StreamReader(f).records:
                if isinstance(rec, Message):
                    n += 1
        extra = {}
    else:
        msg = f'unknown case {case!r}'
        raise MeasurementError(msg)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    rss_kib = peak_rss_kib()
    return {'case': case, 'messages': n, 'seconds': seconds, 'us_per_message': seconds / n * 1e6,
            'cpu_us_per_message': cpu / n * 1e6, 'peak_rss_mib': rss_kib / 1024, **extra}


def peak_rss_kib() -> int:
    """Peak resident set of this process image, KiB.

    VmHWM, not getrusage's ru_maxrss: Linux carries ru_maxrss over exec, so a worker forked
    from a big parent would report the parent's size.
    """
    try:
        for line in Path('/proc/self/status').read_text().splitlines():
            if line.startswith('VmHWM:'):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux


def mcap_file(bag: Path) -> Path:
    if bag.is_file():
        return bag
    files = sorted(bag.glob('*.mcap'))
    if len(files) != 1:
        msg = f'{bag}: expected one .mcap file, found {len(files)}'
        raise MeasurementError(msg)
    return files[0]


def run_worker(case: str, bag: Path) -> dict[str, Any]:
    cmd = [sys.executable, str(Path(__file__).resolve()), '--worker', case, str(bag)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=1800)
    if out.returncode != 0:
        msg = f'{case} worker exited with {out.returncode}: {out.stderr.strip()[-500:]}'
        raise MeasurementError(msg)
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def measure(case: str, bag: Path, repeats: int) -> dict[str, Any]:
    runs = [run_worker(case, bag) for _ in range(repeats)]
    counts = {r['messages'] for r in runs}
    if len(counts) != 1:
        msg = f'{case}: message counts differ between repetitions: {sorted(counts)}'
        raise MeasurementError(msg)
    us = [r['us_per_message'] for r in runs]
    cpu = [r['cpu_us_per_message'] for r in runs]
    return {'label': CASES[case], 'messages': runs[0]['messages'],
            'us_per_message': statistics.median(us), 'us_per_message_all': us,
            'cpu_us_per_message': statistics.median(cpu), 'cpu_us_per_message_all': cpu,
            'seconds': statistics.median(r['seconds'] for r in runs),
            'peak_rss_mib': max(r['peak_rss_mib'] for r in runs),
            **{k: v for k, v in runs[0].items() if k in ('rows', 'warnings', 'salvaged')}}


# -- the bag -----------------------------------------------------------------------------------
def cached_bag(duration: float) -> Path:
    """A paper run of ``duration`` s through the real graph, made once (bench/.cache/)."""
    run = CACHE / f'paper-{duration:g}s'
    bag = run / 'bag'
    if (bag / 'metadata.yaml').is_file():
        return bag
    if run.exists():
        shutil.rmtree(run)  # an earlier attempt that did not finish
    run.mkdir(parents=True)
    print(f'[bench] recording a {duration:g} s paper run with the ROS 2 graph into {run} '
          '(once) ...', file=sys.stderr, flush=True)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    sys.path.insert(0, str(ROOT))
    from cartpend_ros.experiment import load_experiment
    from cartpend_ros.graph import run_experiment_graph

    exp = load_experiment(ROOT / 'config' / 'paper.yaml', {'duration': duration}, name='paper')
    for attempt in (1, 2):  # a busy machine can trip the graph's watchdogs: one retry
        res = run_experiment_graph(exp, run, quiet=True)
        if res.exit_code == 0 and (bag / 'metadata.yaml').is_file():
            return bag
        print(f'[bench] graph run {attempt} failed ({res.exit_code}): {res.message[:300]}',
              file=sys.stderr, flush=True)
        shutil.rmtree(run)
        run.mkdir(parents=True)
    msg = f'the graph run failed twice ({res.exit_code}): {res.message}'
    raise MeasurementError(msg)


def half_bag(bag: Path, tmp: Path) -> Path:
    """A copy of ``bag`` cut in the middle of its .mcap, without metadata.yaml."""
    src = mcap_file(bag)
    dest = tmp / 'half'
    dest.mkdir()
    size = src.stat().st_size // 2
    with src.open('rb') as f, (dest / src.name).open('wb') as g:
        g.write(f.read(size))
    return dest


def machine_info() -> dict[str, Any]:
    from importlib.metadata import version

    cpu = cpu_model()
    return {'cpu': cpu, 'cores': os.cpu_count(), 'python': platform.python_version(),
            **{k: version(d) for k, d in (('numpy', 'numpy'), ('rosbags', 'rosbags'),
                                          ('mcap', 'mcap'), ('mcap_ros2', 'mcap-ros2-support'))},
            'platform': platform.platform(), 'loadavg_start': os.getloadavg()}


# -- main --------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--bag', type=Path, help='bag to read (default: a cached 60 s graph run)')
    ap.add_argument('--quick', action='store_true', help='a 10 s bag and 3 repetitions')
    ap.add_argument('--repeats', type=int, default=None, help='repetitions (>= 3; default 5)')
    ap.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results_bag.json')
    ap.add_argument('--worker', nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker is not None:
        print(json.dumps(worker(args.worker[0], Path(args.worker[1]))))
        return 0
    repeats = args.repeats if args.repeats is not None else (3 if args.quick else 5)
    if repeats < 3:
        ap.error('--repeats must be at least 3')
    res: dict[str, Any] = {'machine': machine_info(), 'quick': args.quick, 'repeats': repeats,
                           'errors': [], 'cases': {}}

    def attempt(name: str, fn: Any) -> Any:
        print(f'[bench] {name} ...', file=sys.stderr, flush=True)
        try:
            return fn()
        except Exception as exc:  # a failed measurement is reported, never filled in
            res['errors'].append(f'{name}: {type(exc).__name__}: {exc}')
            print(f'[bench] {name} FAILED: {exc}', file=sys.stderr)
            return None

    bag = args.bag if args.bag is not None else attempt(
        'bag', lambda: cached_bag(10.0 if args.quick else 60.0))
    if bag is None or not Path(bag).exists():
        if bag is not None:
            res['errors'].append(f'bag: {bag} does not exist')
        print('\n'.join(res['errors']), file=sys.stderr)
        return 1
    bag = Path(bag)
    res['bag'] = {'path': str(bag), 'mcap_bytes': mcap_file(bag).stat().st_size}
    for case in CASES:
        res['cases'][case] = attempt(case, lambda case=case: measure(case, bag, repeats))
    with tempfile.TemporaryDirectory() as tmp:
        half = attempt('read_bag_half', lambda: measure('read_bag', half_bag(bag, Path(tmp)),
                                                        3))
    if half is not None:
        half['mcap_bytes'] = mcap_file(bag).stat().st_size // 2
        res['read_bag_half'] = half
    cases = res['cases']
    counts = {c['messages'] for c in cases.values() if c is not None}
    if len(counts) > 1:
        res['errors'].append(f'the cases read different message counts: {sorted(counts)}')
    rb = cases.get('read_bag')
    # ratios of wall time and of CPU time (the steadier of the two on a busy machine)
    res['ratios'] = {
        name: (c['us_per_message'] / rb['us_per_message'] if rb and c else None)
        for name, c in cases.items() if name != 'read_bag'}
    res['cpu_ratios'] = {
        name: (c['cpu_us_per_message'] / rb['cpu_us_per_message'] if rb and c else None)
        for name, c in cases.items() if name != 'read_bag'}
    res['targets'] = {}
    for what, key in (('wall', 'ratios'), ('cpu', 'cpu_ratios')):
        r = res[key]['rosbags']
        res['targets'][f'{what}: read_bag >= {TARGET:g}x rosbags'] = (
            None if r is None else r >= TARGET)
        res['targets'][f'{what}: read_bag >= {GOAL:g}x rosbags (goal)'] = (
            None if r is None else r >= GOAL)
    if rb and half:
        d_rss = rb['peak_rss_mib'] - half['peak_rss_mib']
        d_bytes = (res['bag']['mcap_bytes'] - half['mcap_bytes']) / 2**20
        res['read_bag_rss_per_bag_mib'] = d_rss / d_bytes if d_bytes else None
    res['machine']['loadavg_end'] = os.getloadavg()
    args.out.write_text(json.dumps(res, indent=2) + '\n')
    print(markdown(res))
    print(f'\nJSON: {args.out}')
    if res['errors']:
        print('\nmeasurements that failed:\n' + '\n'.join(res['errors']), file=sys.stderr)
        return 1
    return 0


def markdown(res: dict[str, Any]) -> str:
    m, b = res['machine'], res['bag']

    def fmt(v: Any, spec: str = '.3g') -> str:
        return '—' if v is None else format(v, spec)

    lines = [f'Machine: {m["cpu"]}, {m["cores"]} cores, python {m["python"]}, numpy '
             f'{m["numpy"]}, rosbags {m["rosbags"]}, mcap {m["mcap"]}, mcap_ros2 '
             f'{m["mcap_ros2"]}; load average at start {m["loadavg_start"][0]:.2f}, at end '
             f'{m["loadavg_end"][0]:.2f}.',
             f'Bag: {b["path"]} ({b["mcap_bytes"] / 2**20:.1f} MiB). Cold: a fresh interpreter '
             f'per repetition, imports included; median of {res["repeats"]}.', '',
             '| case | messages | µs per message (wall) | µs per message (CPU) | total (s) | '
             'peak RSS (MiB) | per message vs read_bag (wall, CPU) |',
             '|---|---:|---:|---:|---:|---:|---:|']
    for name, c in res['cases'].items():
        if c is None:
            lines.append(f'| {CASES[name]} | — | — | — | — | — | — |')
            continue
        wall, cpu = res['ratios'].get(name), res['cpu_ratios'].get(name)
        vs = '1' if name == 'read_bag' else f'{fmt(wall, ".2f")}x, {fmt(cpu, ".2f")}x'
        lines.append(f'| {c["label"]} | {c["messages"]} | {fmt(c["us_per_message"])} | '
                     f'{fmt(c["cpu_us_per_message"])} | {fmt(c["seconds"])} | '
                     f'{fmt(c["peak_rss_mib"], ".0f")} | {vs} |')
    half = res.get('read_bag_half')
    if half:
        lines.append(f'| read_bag, first half of the bag (salvaged) | {half["messages"]} | '
                     f'{fmt(half["us_per_message"])} | {fmt(half["cpu_us_per_message"])} | '
                     f'{fmt(half["seconds"])} | {fmt(half["peak_rss_mib"], ".0f")} | — |')
    if res.get('read_bag_rss_per_bag_mib') is not None:
        lines.append('')
        lines.append(f'read_bag memory: {res["read_bag_rss_per_bag_mib"]:.2f} MiB of peak RSS '
                     'per MiB of bag (full vs half).')
    lines.append('')
    lines.append('Targets: ' + ', '.join(f'{k}: {v}' for k, v in res['targets'].items()))
    return '\n'.join(lines)


if __name__ == '__main__':
    raise SystemExit(main())
