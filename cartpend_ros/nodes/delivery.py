"""Before a node goes: what it published reaches the recorder.

A reliable writer keeps every message until each reader has acknowledged it, and resends what
the transport dropped when the reader asks (after the writer's next heartbeat,
``graph/dds.py``). It can do so only while it lives. A recorder that was stopped (SIGSTOP) or
starved on a loaded machine misses messages the transport dropped for it (a full shared-memory
port, buffers reused); a writer destroyed before it resent them takes them with it, and the
reader then hands over the later ones it had held back: a hole in the middle of the bag. So
every node, before it is destroyed, waits (bounded) until what it published on a topic the
recorder still subscribes to is acknowledged. Nothing to wait for once the recorder has left
(a run that ended normally).
"""

from __future__ import annotations

import time
from typing import Any

from cartpend_ros.core import topology

__all__ = ['DELIVER_S', 'RECORDER_SINK', 'deliver']

# wall s in all a node waits (a stopped reader never acknowledges; the supervisor escalates its
# SIGINT to SIGTERM after 5 s)
DELIVER_S = 2.0
RECORDER_SINK = 'recorder_sink'  # the recorder's helper node that holds its data subscriptions


def deliver(node: Any, timeout: float = DELIVER_S) -> bool:
    """Wait, at most ``timeout`` s in all, until every reader has acknowledged what ``node`` (a
    GraphNode, its context valid) published on each topic the recorder still subscribes to;
    whether all was acknowledged (a warning in the node's log if not)."""
    from rclpy.duration import Duration
    from rclpy.impl.implementation_singleton import rclpy_implementation

    if not node.context.ok() or node.seat.name == topology.RECORDER.name:
        return True
    deadline = time.monotonic() + timeout
    acked = True
    try:
        for pub in list(node.publishers):
            infos = node.get_subscriptions_info_by_topic(pub.topic_name)
            if not any(i.node_name == RECORDER_SINK for i in infos):
                continue
            left = deadline - time.monotonic()
            if left <= 0 or not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                acked = False
    except rclpy_implementation.RCLError:  # shut down meanwhile
        return False
    if not acked:
        node.get_logger().warning('stopping with messages the recorder may not have: not '
                                  f'acknowledged within {timeout:.1f} s')
    return acked
