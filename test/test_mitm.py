"""The attacker on a ros2_control command stream (std_msgs/Float64MultiArray, Float64).

A real ``fdi_attacker`` process in realtime mode, remapped between a source and a sink in this
process (bench/bench_mitm.py's harness): every command is forwarded once, in order, with the
attacked value changed by exactly the attack and the other values untouched.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytest.importorskip('rclpy')

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'bench'))

import bench_mitm  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _run(tmp_path: Path, interface: str, n: int) -> list[list[float]]:
    """The README's recipe (the paper file, node-specific -p) with the window opening at
    0.01 s, between a source and a sink."""
    from cartpend_ros.graph import allocate_domain, graph_environment

    lease = allocate_domain()
    env = graph_environment(lease.domain_id)
    args = ['-p', 'mode:=realtime', '-p', f'fdi_attacker:interface:={interface}',
            '-p', 'fdi_attacker:joint:=0', '-p', 'fdi_attacker:attack.type:=bias',
            '-p', 'fdi_attacker:attack.magnitude:=2.0', '-p', 'fdi_attacker:attack.start:=0.01',
            '-r', 'effort_cmd:=/arm/commands_raw', '-r', 'effort:=/arm/commands']
    proc = bench_mitm.start_attacker(REPO / 'config' / 'paper.yaml', env,
                                     tmp_path / 'attacker.log', args)
    try:
        if interface == 'float64':
            ends = bench_mitm.Endpoints(lease.domain_id, '/arm/commands_raw', '/arm/commands',
                                        msg='Float64')
        else:
            ends = bench_mitm.Endpoints(lease.domain_id, '/arm/commands_raw', '/arm/commands')
        try:
            assert ends.wait_matched(60.0), (tmp_path / 'attacker.log').read_text()
            for i in range(n):
                ends.send([float(i), -7.5] if interface != 'float64' else [float(i)])
            assert ends.wait_received(n, 30.0), (len(ends.received), n)
            return [v for _, v in ends.received]
        finally:
            ends.close()
    finally:
        proc.terminate()
        proc.wait(10)
        lease.close()


def test_a_float64_multi_array_stream_is_attacked_in_order(tmp_path: Path) -> None:
    got = _run(tmp_path, 'float64_multi_array', 300)
    # dt = 1 ms: messages 0 ... 9 are before the window opens at 0.01 s
    assert got == [[float(i) + (2.0 if i >= 10 else 0.0), -7.5] for i in range(300)]


def test_a_float64_stream_is_attacked_in_order(tmp_path: Path) -> None:
    got = _run(tmp_path, 'float64', 100)
    assert got == [[float(i) + (2.0 if i >= 10 else 0.0)] for i in range(100)]
