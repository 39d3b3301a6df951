#!/usr/bin/env python3
"""The attacker as a man in the middle of a ros2_control command stream: its added latency.

    python bench/bench_mitm.py [--messages N] [--rate HZ] [--out bench/results_mitm.json]

A source publishes ``std_msgs/Float64MultiArray`` commands (two values, the second the send
time) at ``--rate`` for ``--messages`` messages; a sink measures, per message, the time from
publishing to receiving. Measured side by side in one run: the sink subscribed to the source's
topic directly, and the sink behind ``fdi_attacker`` with ``interface: float64_multi_array``
in realtime mode (a separate process, attack ``bias``). The difference of the percentiles is
what the attacker adds. Source and sink share one process and one executor thread; streaming
starts ``SETTLE_S`` after the endpoints match (the attacker's start-up, e.g. its scheduling
set-up, is not a per-message cost).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SETTLE_S = 2.0  # after the match, before streaming: the attacker finishes starting up


def attacker_config(tmp: Path, overrides: dict[str, object]) -> Path:
    """A params file for the attacker: the paper experiment with ``overrides``."""
    from cartpend_ros.experiment import dump_experiment, load_experiment

    exp = load_experiment(REPO / 'config' / 'paper.yaml', overrides, name='mitm')
    path = tmp / 'mitm.yaml'
    path.write_text(dump_experiment(exp))
    return path


def start_attacker(config: Path, env: dict[str, str], log: Path, remaps: list[str]
                   ) -> subprocess.Popen[bytes]:
    """``fdi_attacker`` with ``config`` and the remappings, logging to ``log``."""
    exe = Path(sys.executable).parent / 'fdi_attacker'
    cmd = [str(exe), '--ros-args', '--params-file', str(config), *remaps]
    with open(log, 'wb') as f:
        return subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=f,
                                stderr=subprocess.STDOUT, start_new_session=True)


class Endpoints:
    """A source publisher and a sink subscription (std_msgs ``msg``: Float64MultiArray or
    Float64), spun in a thread."""

    def __init__(self, domain_id: int, out_topic: str, in_topic: str,
                 msg: str = 'Float64MultiArray') -> None:
        import rclpy
        import std_msgs.msg
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        self.ctx = Context()
        rclpy.init(args=[], context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node('mitm_bench', context=self.ctx, enable_rosout=False)
        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_ALL)
        self.msg_type = getattr(std_msgs.msg, msg)
        self.scalar = msg == 'Float64'
        self.pub = self.node.create_publisher(self.msg_type, out_topic, qos)
        self.received: list[tuple[int, list[float]]] = []
        self.sub = self.node.create_subscription(self.msg_type, in_topic, self._on, qos)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on(self, msg: Any) -> None:
        data = [msg.data] if self.scalar else list(msg.data)
        self.received.append((time.monotonic_ns(), data))

    def _spin(self) -> None:
        while not self._stop:
            self.executor.spin_once(timeout_sec=0.05)

    def wait_matched(self, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.pub.get_subscription_count() >= 1 and self.sub.get_publisher_count() >= 1:
                return True
            time.sleep(0.02)
        return False

    def send(self, values: list[float]) -> None:
        msg = self.msg_type()
        msg.data = values[0] if self.scalar else values
        self.pub.publish(msg)

    def stream(self, n: int, rate: float, value: float = 1.0) -> None:
        """``n`` commands [value + i, send time in ns] at ``rate`` Hz (steady clock)."""
        period = 1.0 / rate
        t0 = time.monotonic()
        for i in range(n):
            wait = t0 + i * period - time.monotonic()
            if wait > 0.0:
                time.sleep(wait)  # releases the GIL to the sink's executor thread
            self.send([value + i, float(time.monotonic_ns())])

    def wait_received(self, n: int, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while len(self.received) < n and time.monotonic() < end:
            time.sleep(0.02)
        return len(self.received) >= n

    def close(self) -> None:
        import rclpy

        self._stop = True
        self.thread.join(2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def latencies_us(received: list[tuple[int, list[float]]]) -> np.ndarray:
    return np.array([(t - v[1]) / 1e3 for t, v in received])


def measure(n: int, rate: float) -> dict[str, Any]:
    from cartpend_ros.graph import allocate_domain, graph_environment

    lease = allocate_domain()
    env = graph_environment(lease.domain_id)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = env['ROS_AUTOMATIC_DISCOVERY_RANGE']
    out: dict[str, Any] = {'messages': n, 'rate_hz': rate}
    try:
        direct = Endpoints(lease.domain_id, '/commands', '/commands')
        try:
            assert direct.wait_matched(20.0), 'direct endpoints did not match'
            time.sleep(SETTLE_S)
            direct.stream(n, rate)
            assert direct.wait_received(n, 20.0), 'direct: messages lost'
            out['direct_us'] = _stats(latencies_us(direct.received))
        finally:
            direct.close()
        with tempfile.TemporaryDirectory() as tmp:
            cfg = attacker_config(Path(tmp), {
                'mode': 'realtime', 'fdi_attacker.interface': 'float64_multi_array',
                'fdi_attacker.attack.type': 'bias', 'fdi_attacker.attack.magnitude': 2.0})
            proc = start_attacker(cfg, env, Path(tmp) / 'attacker.log',
                                  ['-r', 'effort_cmd:=/commands_raw', '-r', 'effort:=/commands'])
            ends = Endpoints(lease.domain_id, '/commands_raw', '/commands')
            try:
                assert ends.wait_matched(60.0), 'attacker did not match'
                time.sleep(SETTLE_S)
                ends.stream(n, rate)
                assert ends.wait_received(n, 30.0), 'via attacker: messages lost'
                got = ends.received
                assert all(v[0] == 1.0 + i + 2.0 for i, (_, v) in enumerate(got)), \
                    'the attacker did not add the bias to every command in order'
                out['via_attacker_us'] = _stats(latencies_us(got))
            finally:
                ends.close()
                proc.terminate()
                proc.wait(10)
    finally:
        lease.close()
    out['added_us'] = {k: out['via_attacker_us'][k] - out['direct_us'][k]
                       for k in ('p50', 'p99')}
    return out


def _stats(lat: np.ndarray) -> dict[str, float]:
    return {'p50': float(np.percentile(lat, 50)), 'p99': float(np.percentile(lat, 99)),
            'max': float(lat.max())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--messages', type=int, default=5000)
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--out', default=str(REPO / 'bench' / 'results_mitm.json'))
    args = ap.parse_args()
    res = measure(args.messages, args.rate)
    Path(args.out).write_text(json.dumps(res, indent=2) + '\n')
    print(json.dumps(res, indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
