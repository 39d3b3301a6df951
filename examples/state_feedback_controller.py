#!/usr/bin/env python3
"""An outside controller for the seat of ``ismc_controller``: rclpy and standard messages only.

It implements the project's plain state-feedback law (``ismc_controller.control:
state_feedback``, core/ismc.py): with the error e_k = x_k - r_k,

    tau_cmd,k = T(t_k) + C e_k      (feedforward: true; C e_k alone with feedforward: false)

where x_k = [x, θ, ẋ, θ̇] comes from ``/joint_states`` k (position [x, θ], velocity [ẋ, θ̇])
and the reference model's r_k = [x_d, θ_d, ẋ_d, θ̇_d] and T(t_k) from ``/reference`` k
(position, velocity, effort[0]), which the graph publishes also when this seat is outside. Each
sample k is answered, once both have arrived, by ``/effort_cmd`` (a JointState: effort of
``cart_slider`` = the force in N; the pendulum joint is not actuated) stamped with the stamp of
the ``/joint_states`` sample it answers, as lockstep requires. It ends by itself once the plant
has left the graph (``cartpend run`` stops it after ``done``, once the bag is complete).

Run it beside ``cartpend run CONFIG --external ismc_controller`` in the environment that run
prints (``source RUN/ros_env.sh``)::

    python examples/state_feedback_controller.py RUN/config.yaml

The gains C (4 numbers) and ``feedforward`` are read from the ``ismc_controller`` section of the
experiment file given (PyYAML); ROS parameters ``C``, ``feedforward`` override them
(``--ros-args -p C:=[...]``), and ``stamp`` (``state``, the default; ``zero``; ``now``) chooses
the stamp of the commands (``zero`` and ``now`` only in realtime, where any stamp is accepted).
"""

from __future__ import annotations

import sys
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

CART, PENDULUM = 'cart_slider', 'pendulum_joint'
PAPER_C = [-1.3575, 16.3959, -4.5989, 0.009]  # config/paper.yaml, N per unit of e


def gains_from_file(path: str | None) -> tuple[list[float], bool]:
    """(C, feedforward) from an experiment file's ``ismc_controller`` section (else the
    paper's C, feedforward on)."""
    if path is None:
        return list(PAPER_C), True
    import yaml

    doc = yaml.safe_load(Path(path).read_text(encoding='utf-8')) or {}
    own = (doc.get('ismc_controller') or {}).get('ros__parameters') or {}
    return [float(c) for c in own.get('C', PAPER_C)], bool(own.get('feedforward', True))


def stamp_ns(msg: JointState) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


class StateFeedbackController(Node):
    """u = C (x - r), plus T(t) as feed-forward, answered per sample (see the module doc)."""

    def __init__(self, experiment: str | None) -> None:
        super().__init__('state_feedback_controller')
        C, feedforward = gains_from_file(experiment)
        self.C = [float(c) for c in self.declare_parameter('C', C).value]
        self.feedforward = bool(self.declare_parameter('feedforward', feedforward).value)
        self.stamp = str(self.declare_parameter('stamp', 'state').value)
        if len(self.C) != 4 or self.stamp not in ('state', 'zero', 'now'):
            msg = f'C needs 4 values (got {self.C}); stamp is state, zero or now ({self.stamp})'
            raise ValueError(msg)
        # reliable, and deep enough that no sample is lost while a callback runs
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.states: dict[int, JointState] = {}
        self.refs: dict[int, JointState] = {}
        self.answered = 0
        self.done = False
        self.pub = self.create_publisher(JointState, 'effort_cmd', qos)
        self.state_sub = self.create_subscription(JointState, 'joint_states', self.on_state, qos)
        self.create_subscription(JointState, 'reference', self.on_reference, qos)
        self.create_timer(0.2, self.check_plant)
        self.get_logger().info(f'state feedback: C = {self.C}, feedforward {self.feedforward}, '
                               f'stamp {self.stamp}')

    def on_state(self, msg: JointState) -> None:
        self.states[stamp_ns(msg)] = msg
        self.answer(stamp_ns(msg))

    def on_reference(self, msg: JointState) -> None:
        self.refs[stamp_ns(msg)] = msg
        self.answer(stamp_ns(msg))

    def answer(self, t_ns: int) -> None:
        """Publish the command of sample ``t_ns`` once its state and reference are in."""
        if t_ns not in self.states or t_ns not in self.refs:
            return
        state, ref = self.states.pop(t_ns), self.refs.pop(t_ns)
        for held in (self.states, self.refs):  # older samples never answered: give them up
            for old in [t for t in held if t < t_ns]:
                del held[old]
        x = [*state.position[0:2], *state.velocity[0:2]]
        r = [*ref.position[0:2], *ref.velocity[0:2]]
        u = 0.0
        for c, xi, ri in zip(self.C, x, r, strict=True):
            u += c * (xi - ri)
        tau = (ref.effort[0] + u) if self.feedforward else u
        cmd = JointState()
        if self.stamp == 'state':
            cmd.header.stamp = state.header.stamp
        elif self.stamp == 'now':
            cmd.header.stamp = self.get_clock().now().to_msg()
        cmd.name = [CART, PENDULUM]
        cmd.effort = [tau, 0.0]
        self.pub.publish(cmd)
        self.answered += 1

    def check_plant(self) -> None:
        """Done once the plant, having published, has left the graph."""
        if self.answered and self.state_sub.get_publisher_count() == 0:
            self.done = True


def main(argv: list[str] | None = None) -> int:
    args = sys.argv if argv is None else argv
    rclpy.init(args=args)
    plain = rclpy.utilities.remove_ros_args(args)[1:]
    node = None
    try:
        node = StateFeedbackController(plain[0] if plain else None)
        executor = EventsExecutor()  # about a tenth of the overhead per message of spin_once
        executor.add_node(node)
        while rclpy.ok() and not node.done:
            executor.spin_once(timeout_sec=0.1)
        node.get_logger().info(f'done: {node.answered} commands')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
