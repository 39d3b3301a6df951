"""Realtime scheduling helpers of the nodes (nodes/common.py), without starting ROS.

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

from cartpend_ros.nodes import common
from cartpend_ros.nodes.realtime import CpuLatencyRequest, process_threads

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
    why = common.set_realtime_priority(100)
    assert 'SCHED_FIFO 100 refused' in why
