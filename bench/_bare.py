"""The readiness handshake of the bare floors (``bare_pipeline.py``, ``bare_graph.py``)."""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any


def handshake(node: Any, ex: Any, role: str, need: Iterable[tuple[Any, int]],
              subs: Iterable[Any], peers: set[str], seconds: float = 120.0) -> str:
    """Wait until every publisher of ``need`` sees its count of subscribers and every
    subscription of ``subs`` its publisher, then announce ``role`` on a latched
    ``/bare/ready``; the role that starts the loop also waits for every one of ``peers`` to
    have announced (a message sent before its reader matched would be lost and stall the
    loop). Returns '' when ready, else the error to print."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    need, subs = list(need), list(subs)
    latched = QoSProfile(depth=16, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    ready_pub = node.create_publisher(String, '/bare/ready', latched)
    heard: set[str] = set()
    node.create_subscription(String, '/bare/ready', lambda m: heard.add(m.data), latched)
    deadline = time.monotonic() + seconds
    while (any(p.get_subscription_count() < c for p, c in need)
           or any(s.get_publisher_count() < 1 for s in subs)):
        ex.spin_once(timeout_sec=0.01)
        if time.monotonic() > deadline:
            return f'error: {role}: peers never matched'
    ready_pub.publish(String(data=role))
    while not peers <= heard:
        ex.spin_once(timeout_sec=0.01)
        if time.monotonic() > deadline:
            return f'error: not ready: {sorted(peers - heard)}'
    return ''
