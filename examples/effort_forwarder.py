#!/usr/bin/env python3
"""An outside node for the seat of ``fdi_attacker``: rclpy and standard messages only.

The plainest man in the middle: every ``/effort_cmd`` (sensor_msgs/JointState) is republished
unchanged on ``/effort``, stamp included, as lockstep requires (a real attacker would change
the effort on the way). It ends by itself once the plant has left the graph. Run it beside
``cartpend run CONFIG --external fdi_attacker`` in the environment that run prints::

    source RUN/ros_env.sh && python examples/effort_forwarder.py
"""

from __future__ import annotations

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState


class EffortForwarder(Node):
    def __init__(self) -> None:
        super().__init__('effort_forwarder')
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.forwarded = 0
        self.done = False
        self.pub = self.create_publisher(JointState, 'effort', qos)
        self.create_subscription(JointState, 'effort_cmd', self.on_command, qos)
        self.create_timer(0.2, self.check_plant)

    def on_command(self, msg: JointState) -> None:
        self.pub.publish(msg)
        self.forwarded += 1

    def check_plant(self) -> None:
        """Done once the plant, its subscriber on /effort, has left the graph."""
        if self.forwarded and self.pub.get_subscription_count() == 0:
            self.done = True


def main() -> int:
    rclpy.init()
    node = None
    try:
        node = EffortForwarder()
        executor = EventsExecutor()
        executor.add_node(node)
        while rclpy.ok() and not node.done:
            executor.spin_once(timeout_sec=0.1)
        node.get_logger().info(f'done: {node.forwarded} commands forwarded')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
