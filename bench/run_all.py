#!/usr/bin/env python3
"""Run every benchmark of bench/ and write bench/results.json and bench/results.md (make bench).

Each script measures its own figures with repetitions and medians, baselines in the same run,
and exits non-zero when it cannot measure; this runner adds the LMI design time, gathers the
JSON files and renders the Markdown table the README includes (scripts/update_readme.py).
The 10-minute soak (make soak) and the 10,000-sample sweep (make bench-sweep) are separate.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

from _machine import cpu_model

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / 'bench'
SCRIPTS = [
    ('core', ['bench_core.py', '--no-profile'], 'results_core.json'),
    ('bag', ['bench_bag.py'], 'results_bag.json'),
    ('graph', ['bench_graph.py', '--steps', '10000'], 'results_graph.json'),
    ('sweep', ['bench_sweep.py', '--samples', '1000', '--duration', '60'],
     'results_sweep_1000.json'),
    ('mitm', ['bench_mitm.py'], 'results_mitm.json'),
]


def machine() -> dict[str, object]:
    cpu = cpu_model()
    import numba
    import numpy

    try:
        from importlib.metadata import version

        rclpy = version('ros-jazzy-rclpy')
    except Exception:
        rclpy = 'unknown'
    return {'date': datetime.now(UTC).strftime('%Y-%m-%d'), 'cpu': cpu, 'cores': os.cpu_count(),
            'python': platform.python_version(), 'numpy': numpy.__version__,
            'numba': numba.__version__, 'rclpy': rclpy,
            'executor': 'rclpy.experimental.EventsExecutor', 'rmw': 'rmw_fastrtps_cpp'}


def design_time(repeat: int = 7) -> dict[str, float]:
    from cartpend_ros.core.design import design_gain
    from cartpend_ros.core.model import error_system
    from cartpend_ros.core.params import RobotParams

    A, B = error_system(RobotParams())
    t0 = time.perf_counter()
    design_gain(A, B, decay=0.5)  # includes cvxpy's first-use cost
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        design_gain(A, B, decay=0.5)
        times.append(time.perf_counter() - t0)
    return {'first_s': first, 'median_s': statistics.median(times)}


def fmt(x: object, digits: int = 3) -> str:
    if isinstance(x, float):
        return f'{x:,.0f}' if abs(x) >= 100 else f'{x:.{digits}g}'
    return str(x)


def render(res: dict[str, object]) -> str:
    m = res['machine']
    assert isinstance(m, dict)
    core, bag, graph, sweep = (res.get(k, {}) for k in ('core', 'bag', 'graph', 'sweep'))
    rows: list[tuple[str, str, str, str]] = []

    def row(what: str, ours: str, base: str, ratio: str) -> None:
        rows.append((what, ours, base, ratio))

    if isinstance(core, dict) and core:
        s, r = core['simulate'], core['ratios']
        row('`simulate`, paper 60 s at 1 ms (real-time factor)',
            f'{fmt(s["with_lambda"]["rtf"])}× (without λ_min: {fmt(s["without_lambda"]["rtf"])}×)',
            f'solve_ivp {fmt(core["solve_ivp"]["rtf"])}×; naive numpy loop '
            f'{fmt(core["naive_numpy"]["rtf"])}×',
            f'{fmt(r["simulate_vs_solve_ivp"])}×; {fmt(r["simulate_vs_naive_numpy"])}×')
        for n in (1, 10, 100, 1000):
            a, b = core.get(f'batch_N{n}_lambda'), core.get(f'batch_N{n}_nolambda')
            if a and b:
                row(f'`simulate_batch`, N = {n:,} (simulated s per wall s)',
                    f'{fmt(b["sim_s_per_wall_s"])} recording x, θ (with λ_min(M) at every '
                    f'step: {fmt(a["sim_s_per_wall_s"])}); peak RSS {fmt(b["peak_rss_mb"])} MB',
                    '`simulate` one by one', f'{fmt(r[f"batch_N{n}_nolambda_vs_simulate"])}×')
        row('compile (first run, no cache) / cache load',
            f'{fmt(core["cold"]["compile"]["cold_overhead_s"])} s / '
            f'{fmt(core["cold"]["cache_load"]["cold_overhead_s"])} s', '', '')
    if isinstance(graph, dict) and graph:
        b = graph['bare_steps_per_s']
        row('lockstep graph with recording (steps/s)',
            fmt(graph['graph_steps_per_s_recorded']),
            f'bare 3-hop, EventsExecutor: {fmt(b["events_minimal"])} (4 topics), '
            f'{fmt(b["events_graph"])} (7 topics); SingleThreaded: {fmt(b["single_minimal"])}, '
            f'{fmt(b["single_graph"])}',
            f'{fmt(graph["ratio_recorded_to_bare_events_minimal"])}, '
            f'{fmt(graph["ratio_recorded_to_bare_events_graph"])}')
        if 'graph_steps_per_s_recorded_no_detector' in graph:  # the fifth node's cost
            row('lockstep graph with recording, without the attack detector (steps/s)',
                fmt(graph['graph_steps_per_s_recorded_no_detector']),
                'with the detector (the row above), measured side by side',
                f'{fmt(graph["detector_cost_ratio"])}')
        row('lockstep graph without recorder (steps/s)',
            fmt(graph['graph_steps_per_s_unrecorded']), '', '')
        bg, rb = graph.get('bare_graph_steps_per_s'), graph.get('ratio_to_bare_graph')
        if isinstance(bg, dict) and isinstance(rb, dict):  # bench/bare_graph.py
            row('bare graph: the same seats, topics, subscriptions and QoS, nothing computed '
                '(steps/s): recorded; without the detector; unrecorded',
                f'{fmt(bg["recorded"])}; {fmt(bg["recorded_no_detector"])}; '
                f'{fmt(bg["unrecorded"])} (a leaner detector on /ismc/state alone, no '
                f'/detector/alarm: {fmt(bg["recorded_lean"])})',
                'the graph (the rows above), side by side',
                f'{fmt(rb["recorded"])}; {fmt(rb["recorded_no_detector"])}; '
                f'{fmt(rb["unrecorded"])}')
        row('time from starting the graph to its first step', f'{fmt(graph["graph_startup_s"])} s',
            '', '')
        rt = graph['realtime']
        if 'failed' in rt:
            row(f'realtime mode at 1 kHz, {fmt(rt["steps"] / 1000.0)} s',
                f'**failed**: {rt["failed"]}', '', '')
        else:
            row(f'realtime mode at 1 kHz, {fmt(rt["steps"] / 1000.0)} s',
                f'{100 * rt["on_time_share"]:.2f} % on time; latency p50 '
                f'{fmt(rt["latency_p50_ms"])} ms, p99 {fmt(rt["latency_p99_ms"])} ms, max '
                f'{fmt(rt["latency_max_ms"])} ms; {fmt(rt["late"])} late, '
                f'{fmt(rt["missing"])} missing', '', '')
        rss = graph.get('graph_peak_rss_bytes', {})
        if rss:
            row('peak RSS per node (lockstep)', ', '.join(
                f'{k} {v / 2**20:.0f} MB' for k, v in sorted(rss.items())), '', '')
    if isinstance(bag, dict) and bag:
        c = bag['cases']
        row('bag → run table (µs per message, cold, 60 s bag)',
            f'{fmt(c["read_bag"]["us_per_message"])} '
            f'(peak RSS {fmt(c["read_bag"]["peak_rss_mib"])} MiB)',
            f'rosbags AnyReader + deserialize {fmt(c["rosbags"]["us_per_message"])}; mcap_ros2 '
            f'{fmt(c["mcap_ros2"]["us_per_message"])}; raw MCAP records '
            f'{fmt(c["mcap_raw"]["us_per_message"])}',
            f'{fmt(bag["ratios"]["rosbags"])}×; {fmt(bag["ratios"]["mcap_ros2"])}×; '
            f'{fmt(bag["ratios"]["mcap_raw"])}×')
    if isinstance(sweep, dict) and sweep.get('sweep'):
        s, k = sweep['sweep'], sweep.get('kernel') or {}
        ks = k.get('streamed')
        row(f'`cartpend sweep` end to end, {s["samples"]:,} samples of {fmt(s["duration_s"])} s '
            '(simulated s per wall s)',
            f'{fmt(s["sim_s_per_wall_s"])} ({100 * s["overhead_share"]:.1f} % of the wall time '
            f'outside the chunks, figures included; peak RSS {fmt(s["peak_rss_mb"])} MB)',
            f'kernel on the same samples, metrics streamed: {fmt(ks["sim_s_per_wall_s"])}'
            if ks else '', f'{sweep["sweep_vs_kernel"]:.2f}' if ks else '')
        c = sweep.get('cluster')
        if c:
            row('`cartpend sweep --scheduler`, LocalCluster of 2 workers (same samples)',
                f'{fmt(c["sim_s_per_wall_s"])} simulated s per wall s',
                f'local: {fmt(s["sim_s_per_wall_s"])}',
                f'{c["sim_s_per_wall_s"] / s["sim_s_per_wall_s"]:.2f}')
        for key, what in (('default_columns', 'every column (the default)'),
                          ('x_theta', 't, x, θ only')):
            if k.get(key):
                row(f'`simulate_batch`, 200 × 20 s, {what} (simulated s per wall s)',
                    fmt(k[key]['sim_s_per_wall_s']), '', '')
        r = sweep.get('rss')
        if r and r.get('by_samples'):
            bs = ', '.join(f'{x["samples"]:,} × {fmt(x["duration_s"])} s: '
                           f'{fmt(x["peak_rss_mb"])} MB' for x in r['by_samples'])
            bd = ', '.join(f'{x["samples"]:,} × {fmt(x["duration_s"])} s: '
                           f'{fmt(x["peak_rss_mb"])} MB' for x in r['by_duration'])
            me, ex = r.get('measured_100000_mb'), r.get('extrapolated_100000_mb')
            row('`cartpend sweep` peak RSS', f'{bs}; {bd}',
                f'100,000 samples, measured: {fmt(me)} MB' if me else
                f'100,000 samples, extrapolated: {fmt(ex)} MB' if ex else '', '')
    mitm = res.get('mitm')
    if isinstance(mitm, dict) and mitm:
        v, dr, a = mitm['via_attacker_us'], mitm['direct_us'], mitm['added_us']
        row(f'attacker as a man in the middle of a Float64MultiArray stream at '
            f'{fmt(mitm["rate_hz"])} Hz, realtime (latency per message, µs)',
            f'p50 {fmt(v["p50"])}, p99 {fmt(v["p99"])}',
            f'direct connection: p50 {fmt(dr["p50"])}, p99 {fmt(dr["p99"])}',
            f'+{fmt(a["p50"])} / +{fmt(a["p99"])} µs')
    d = res.get('design')
    if isinstance(d, dict):
        row('LMI design (55)-(56), decay 0.5', f'{fmt(d["median_s"] * 1e3)} ms '
            f'(first call with cvxpy set-up: {fmt(d["first_s"])} s)', '', '')
    head = (f'Measured {m["date"]} on {m["cpu"]}, {m["cores"]} cores, Python {m["python"]}, '
            f'numpy {m["numpy"]}, numba {m["numba"]}, rclpy {m["rclpy"]} ({m["executor"]}, '
            f'{m["rmw"]}). Reproduce: `make bench`.\n\n')
    lines = ['| figure | cartpend_ros | baseline (same run) | ratio |', '|---|---|---|---|']
    lines += [f'| {a} | {b} | {c} | {d} |' for a, b, c, d in rows]
    return head + '\n'.join(lines) + '\n'


def main() -> int:
    only = set(sys.argv[1:])
    unknown = only - {name for name, _, _ in SCRIPTS} - {'design'}
    if unknown:
        print(f'error: unknown benchmark(s) {sorted(unknown)}; choose from core, bag, graph, '
              'sweep, mitm, design (none: all)', file=sys.stderr)
        return 2
    res: dict[str, object] = {'machine': machine()}
    failed = []
    for name, cmd, out in SCRIPTS:
        if only and name not in only:
            path = BENCH / out
            if path.exists():
                res[name] = json.loads(path.read_text())
            continue
        print(f'== bench {name}', flush=True)
        t0 = time.monotonic()
        started = time.time()
        proc = subprocess.run([sys.executable, str(BENCH / cmd[0]), *cmd[1:],
                               '--out', str(BENCH / out)], cwd=REPO, check=False)
        print(f'   {name}: exit {proc.returncode} in {time.monotonic() - t0:.0f} s', flush=True)
        if proc.returncode != 0:
            failed.append(name)
            # what it measured before the failure, if it wrote it (bench_graph.py: a failed
            # realtime run beside its lockstep figures)
            written = (BENCH / out).exists() and (BENCH / out).stat().st_mtime >= started
            if not written:
                continue
        res[name] = json.loads((BENCH / out).read_text())
    if not only or 'design' in only:
        res['design'] = design_time()
    elif (BENCH / 'results.json').exists():  # a subset run keeps the last design time
        last = json.loads((BENCH / 'results.json').read_text())
        if 'design' in last:
            res['design'] = last['design']
    (BENCH / 'results.json').write_text(json.dumps(res, indent=2) + '\n')
    (BENCH / 'results.md').write_text(render(res))
    print((BENCH / 'results.md').read_text())
    if failed:
        print(f'error: could not measure: {", ".join(failed)}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
