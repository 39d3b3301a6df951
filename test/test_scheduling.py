"""Realtime scheduling helpers of the nodes (nodes/realtime.py), without starting ROS.

Each case that changes a scheduling attribute runs in a child interpreter: a process cannot
raise its own niceness back, and SCHED_FIFO must not leak into the test process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cartpend_ros.nodes.realtime import (
    BACKGROUND_BELOW,
    CpuLatencyRequest,
    background_priority,
    process_threads,
    set_realtime_priority,
)

pytestmark = pytest.mark.skipif(not sys.platform.startswith('linux'), reason='Linux only')


def _child(code: str) -> dict[str, object]:
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, timeout=60)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_process_threads_lists_this_process() -> None:
    tids = process_threads()
    assert os.getpid() in tids


def test_cpu_latency_request_writes_a_32_bit_value_and_releases_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    dev = tmp_path / 'cpu_dma_latency'
    dev.write_bytes(b'')
    monkeypatch.setattr(CpuLatencyRequest, 'PATH', str(dev))
    req = CpuLatencyRequest(7)
    assert req.error == '' and req.fd is not None
    assert dev.read_bytes() == (7).to_bytes(4, sys.byteorder, signed=True)
    req.close()
    assert req.fd is None
    req.close()  # twice is harmless


def test_cpu_latency_request_that_cannot_be_made_says_why(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    missing = tmp_path / 'no' / 'cpu_dma_latency'
    monkeypatch.setattr(CpuLatencyRequest, 'PATH', str(missing))
    req = CpuLatencyRequest(0)
    assert req.fd is None
    assert str(missing) in req.error


def test_background_lowers_every_thread() -> None:
    got = _child(
        'import json, os, threading, time\n'
        'from cartpend_ros.nodes.realtime import set_background, process_threads\n'
        'ev = threading.Event(); t = threading.Thread(target=ev.wait); t.start()\n'
        'set_background(10)\n'
        'n = {tid: os.getpriority(os.PRIO_PROCESS, tid) for tid in process_threads()}\n'
        'ev.set(); t.join(); print(json.dumps({"nice": list(n.values())}))\n')
    nice = got['nice']
    assert isinstance(nice, list) and len(nice) >= 2
    assert all(v == 10 for v in nice)


def test_realtime_priority_is_applied_to_every_thread_or_refused_with_a_reason() -> None:
    got = _child(
        'import json, os, threading\n'
        'from cartpend_ros.nodes.realtime import set_realtime_priority, process_threads\n'
        'ev = threading.Event(); t = threading.Thread(target=ev.wait); t.start()\n'
        'why = set_realtime_priority(10)\n'
        'pol = [os.sched_getscheduler(tid) for tid in process_threads()]\n'
        'ev.set(); t.join()\n'
        'print(json.dumps({"why": why, "fifo": [p == os.SCHED_FIFO for p in pol]}))\n')
    if got['why']:
        assert 'SCHED_FIFO 10 refused' in str(got['why'])
        assert 'CAP_SYS_NICE' in str(got['why'])
    else:
        fifo = got['fifo']
        assert isinstance(fifo, list) and len(fifo) >= 2 and all(fifo)


def test_an_impossible_priority_is_reported_not_raised() -> None:
    # 100 is outside SCHED_FIFO's 1..99 (the experiment loader refuses it earlier)
    why = set_realtime_priority(100)
    assert 'SCHED_FIFO 100 refused' in why


@pytest.mark.parametrize(('loop', 'background'), [(50, 40), (99, 89), (11, 1), (5, 1), (2, 1),
                                                  (1, 0), (0, 0)])
def test_background_seats_run_strictly_under_the_loop(loop: int, background: int) -> None:
    """The recorder and the detector under SCHED_FIFO ``BACKGROUND_BELOW`` levels under the
    loop, never at or above it (the loop must preempt them), and normal scheduling where
    there is no level below the loop."""
    assert BACKGROUND_BELOW == 10
    assert background_priority(loop) == background
    assert background == 0 or 1 <= background < loop


@pytest.mark.parametrize(('background', 'rt'), [(True, 50), (True, 1), (False, 50), (False, 0)])
def test_tune_threads_sets_and_says_the_seats_scheduling(background: bool, rt: int) -> None:
    """What a node logs at its start in realtime mode is what its threads then run at: a
    background seat SCHED_FIFO 10 under the loop or, where refused or without a level below
    the loop, nice 10 with the reason; a loop seat SCHED_FIFO at rt_priority, or a warning and
    normal scheduling; nothing at rt_priority 0."""
    got = _child(
        'import json, os\n'
        'from cartpend_ros.nodes.realtime import tune_threads, process_threads\n'
        f'level, line = tune_threads({background}, {rt})\n'
        'tids = process_threads()\n'
        'print(json.dumps({"level": level, "line": line,\n'
        '  "fifo": [os.sched_getscheduler(t) == os.SCHED_FIFO for t in tids],\n'
        '  "prio": [os.sched_getparam(t).sched_priority for t in tids],\n'
        '  "nice": [os.getpriority(os.PRIO_PROCESS, t) for t in tids]}))')
    line, fifo, prio, nice = got['line'], got['fifo'], got['prio'], got['nice']
    assert isinstance(line, str) and isinstance(fifo, list)
    assert isinstance(prio, list) and isinstance(nice, list)
    want = background_priority(rt) if background else rt
    base = os.getpriority(os.PRIO_PROCESS, 0)  # the child's niceness before (inherited)
    if want and got['level'] == 'info':  # SCHED_FIFO granted
        assert all(fifo) and set(prio) == {want}
        assert f'SCHED_FIFO priority {want} on {len(fifo)} threads' in line
        assert ('background' in line) == background
    elif want:  # refused: the reason, and a background seat at nice 10
        assert got['level'] == 'warning' and f'SCHED_FIFO {want} refused' in line
        assert not any(fifo)
        assert set(nice) == ({max(base, 10)} if background else {base})
        assert line.endswith('running at nice 10' if background
                             else 'running with normal scheduling')
    elif background:
        assert (got['level'], line) == ('info', 'realtime: background, nice 10')
        assert not any(fifo) and set(nice) == {max(base, 10)}
    else:
        assert (got['level'], line) == ('', '') and not any(fifo) and set(nice) == {base}
