"""The harness of the bad-input probes (issue 18): ``cartpend`` in a bounded subprocess.

:func:`probe` runs one command line in a scratch directory under ``RLIMIT_AS`` = 500 MB with a
timeout, and :func:`assert_refused` checks what every refusal promises (docs/faults.md, "Bad
input"): exit 2, exactly one stderr line ``error: ...`` naming the culprit, no traceback,
nothing written, changed or deleted in the scratch directory, within the time and memory bound.
The time bound is the promise's 5 s as CPU time of the probe (user + system, imports
included): the work a refusal does, which the suite's loaded 2-core machine does not stretch.
The timeout is a bound, not a measured wall time: it is generous for the same reason.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

MEMORY = 500 * 2**20  # bytes of address space a refusal may use
CPU_S = 5.0  # CPU seconds a refusal may use
TIMEOUT = 20.0  # s

_WRAPPER = '''
import atexit, os, resource, runpy, sys
limit = int(os.environ.pop('PROBE_MEMORY'))
if limit:
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
out = os.environ.pop('PROBE_RSS')
def _peak():  # VmHWM: this program's peak RSS (ru_maxrss would include the parent's at fork)
    with open('/proc/self/status') as f:
        kb = next(line.split()[1] for line in f if line.startswith('VmHWM:'))
    t = os.times()
    with open(out, 'w') as f:
        f.write(f'{kb} {t.user + t.system!r}')
atexit.register(_peak)
sys.argv = ['cartpend', *sys.argv[1:]]
runpy.run_module('cartpend_ros.cli', run_name='__main__', alter_sys=True)
'''


@dataclass
class Probe:
    """What one probe did."""

    code: int
    stdout: str
    stderr: str
    seconds: float
    max_rss: int  # bytes
    cpu_s: float = -1.0  # CPU time of the probe, user + system

    @property
    def lines(self) -> list[str]:
        return self.stderr.strip().splitlines()


def tree(root: Path) -> dict[str, tuple[int, int]]:
    """Every path under ``root`` with its size and mtime (what "nothing written" compares)."""
    return {str(p.relative_to(root)): (p.lstat().st_size, p.lstat().st_mtime_ns)
            for p in root.rglob('*')}


def probe(argv: list[str], cwd: Path, *, env: dict[str, str] | None = None,
          timeout: float = TIMEOUT, bounded: bool = True) -> Probe:
    """Run ``cartpend ARGV`` in ``cwd`` under the memory bound (unless not ``bounded``: a
    good run that compiles numba kernels needs more) and the timeout."""
    rss = cwd.parent / f'.rss-{cwd.name}-{os.getpid()}'
    full = dict(os.environ)
    full.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    full.update(env or {})
    full['PROBE_MEMORY'] = str(MEMORY if bounded else 0)
    full['PROBE_RSS'] = str(rss)
    start = time.monotonic()
    proc = subprocess.run([sys.executable, '-c', _WRAPPER, *argv], cwd=cwd, env=full,
                          capture_output=True, text=True, timeout=timeout, check=False)
    seconds = time.monotonic() - start
    try:
        kb, cpu = rss.read_text().split()
        max_rss, cpu_s = int(kb) * 1024, float(cpu)
        rss.unlink()
    except (OSError, ValueError):
        max_rss, cpu_s = -1, -1.0
    return Probe(proc.returncode, proc.stdout, proc.stderr, seconds, max_rss, cpu_s)


def assert_refused(p: Probe, culprit: str | tuple[str, ...]) -> str:
    """Exit 2, one ``error:`` line naming every culprit, no traceback, bounded; the line."""
    assert p.code == 2, p.stderr[-3000:]
    assert 'Traceback' not in p.stderr, p.stderr[-3000:]
    assert len(p.lines) == 1, p.stderr[-3000:]
    line = p.lines[0]
    assert line.startswith('error: '), line
    for c in (culprit,) if isinstance(culprit, str) else culprit:
        assert c in line, f'{c!r} not named in {line!r}'
    assert p.stdout == ''
    assert 0 < p.max_rss < MEMORY, p.max_rss
    assert 0 < p.cpu_s < CPU_S, f'{p.cpu_s:.1f} s of CPU for the refusal (bound {CPU_S} s)'
    return line


def refused_cleanly(argv: list[str], cwd: Path, culprit: str | tuple[str, ...], *,
                    env: dict[str, str] | None = None) -> str:
    """:func:`probe`, then :func:`assert_refused` and nothing under ``cwd`` changed."""
    before = tree(cwd)
    line = assert_refused(probe(argv, cwd, env=env), culprit)
    after = tree(cwd)
    assert after == before, f'written or changed: {sorted(set(after) ^ set(before))}'
    return line


# -- the harness itself -------------------------------------------------------------------------
def test_the_probe_bounds_memory(tmp_path: Path) -> None:
    """An allocation over the bound fails inside the probe (it is not the machine's memory)."""
    full = dict(os.environ, PROBE_MEMORY=str(MEMORY), PROBE_RSS=str(tmp_path / 'rss'))
    code = ('import os, resource, sys\n'
            "limit = int(os.environ['PROBE_MEMORY'])\n"
            'resource.setrlimit(resource.RLIMIT_AS, (limit, limit))\n'
            'try:\n    bytearray(2 * limit)\nexcept MemoryError:\n    sys.exit(7)\n')
    proc = subprocess.run([sys.executable, '-c', code], env=full, timeout=TIMEOUT, check=False)
    assert proc.returncode == 7


def test_the_probe_sees_a_good_command(tmp_path: Path) -> None:
    p = probe(['--help'], tmp_path)
    assert p.code == 0 and 'cartpend' in p.stdout
    assert 0 < p.max_rss < MEMORY
    assert 0 < p.cpu_s < CPU_S


@pytest.mark.parametrize('argv', [['sim', 'nosuch.yaml', '--out', 'out']])
def test_the_probe_sees_a_refusal(tmp_path: Path, argv: list[str]) -> None:
    refused_cleanly(argv, tmp_path, 'nosuch.yaml')
