#!/usr/bin/env python3
"""CPU time per step of each process of a lockstep `cartpend run` (where the graph's time goes).

    python bench/graph_cpu.py [--short 10] [--long 30] [--no-detector]

Runs config/paper.yaml through the graph twice, ``--short`` and ``--long`` simulated seconds,
polls the CPU time (user + system, /proc/<pid>/stat) of the supervisor and of every node while
they live, and prints per process the CPU time per step of the difference of the two runs, so
that start-up (imports, the cache load, discovery) and the run directory's report cancel out.
CPU time, unlike wall time, is not inflated by other work on the machine waiting for a core,
though cache and frequency effects remain. Exit 1 when a run fails.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TICK = os.sysconf('SC_CLK_TCK')


def _cpu_of(marker: bytes) -> dict[str, float]:
    """CPU seconds of every process whose command line holds ``marker``, by program name."""
    out: dict[str, float] = {}
    for pid in os.listdir('/proc'):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
            fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if len(cmd) > 1 and marker in b' '.join(cmd):
            name = Path(cmd[1].decode()).name
            out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / TICK
    return out


def run(duration: float, extra: list[str]) -> tuple[dict[str, float], int]:
    """(CPU s per process name, steps) of one lockstep run of ``duration`` s."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'run'
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        cmd = [str(Path(sys.executable).parent / 'cartpend'), 'run',
               str(ROOT / 'config' / 'paper.yaml'), '--duration', str(duration), '--out',
               str(out), *extra]
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             env=env, text=True)
        last: dict[str, float] = {}
        while p.poll() is None:
            last.update(_cpu_of(str(out).encode()))
            time.sleep(0.2)
        err = p.stderr.read() if p.stderr else ''
        if p.returncode != 0:
            sys.exit(f'cartpend run exited {p.returncode}: {err.strip().splitlines()[-1:]}')
    return last, round(duration * 1000)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--short', type=float, default=10.0, help='simulated s of the first run')
    ap.add_argument('--long', type=float, default=30.0, help='simulated s of the second run')
    ap.add_argument('--no-detector', action='store_true', help='leave the detector out')
    args = ap.parse_args()
    extra = ['--no-detector'] if args.no_detector else []
    a, na = run(args.short, extra)
    b, nb = run(args.long, extra)
    steps = nb - na
    print(f'CPU time per step, {args.long:g} s run minus {args.short:g} s run ({steps} steps):')
    total = 0.0
    for name in sorted(b, key=lambda n: -(b[n] - a.get(n, 0.0))):
        us = (b[name] - a.get(name, 0.0)) / steps * 1e6
        total += us
        print(f'  {name:18s} {us:7.0f} µs')
    print(f'  {"total":18s} {total:7.0f} µs (2 cores: at most {2e6 / total:.0f} steps/s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
