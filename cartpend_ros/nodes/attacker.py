"""``fdi_attacker``: a man-in-the-middle on the effort path, ``/effort_cmd`` in, ``/effort`` out.

Joins ``/joint_states``, ``/reference`` and ``/effort_cmd`` by stamp (to know e_k and the
intercepted command of the same step), computes sigma_k with
:class:`~cartpend_ros.core.runtime.AttackerRuntime` and publishes ``/effort`` k
(tau_cmd + sigma) and the ground truth ``/attack/signal`` k ([sigma, active]). With
``attack.type: none`` it forwards the command unchanged. Nothing non-finite is forwarded.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from sensor_msgs.msg import JointState

from cartpend_ros.core.runtime import AttackerRuntime
from cartpend_ros.nodes.common import DATA_QOS, GraphNode, run_node
from cartpend_ros.nodes.messages import (
    ATTACK_LABELS,
    CART,
    JOINTS,
    FixedJointState,
    decode_joint_state,
)


class AttackerNode(GraphNode):
    """FDI attacker node (see module docstring)."""

    def __init__(self, argv: Sequence[str]) -> None:
        super().__init__('fdi_attacker', argv)
        self.att = AttackerRuntime(self.exp, self.n_steps)
        self.dt_ns = self.exp.dt_ns
        self.states: dict[int, tuple[float, float, float, float]] = {}
        self.refs: dict[int, tuple[float, float, float, float]] = {}
        self.cmds: dict[int, float] = {}
        self.next_k = 0
        self.x = np.empty(4)
        self.r = np.empty(4)
        self.state_layout = FixedJointState(JOINTS, 2, 2, 2)  # /joint_states and /reference
        self.cmd_layout = FixedJointState(CART, 0, 0, 1)  # /effort_cmd and /effort
        self.signal_layout = FixedJointState(ATTACK_LABELS, 2)
        self.effort_pub = self.create_publisher(JointState, '/effort', DATA_QOS)
        self.signal_pub = self.create_publisher(JointState, '/attack/signal', DATA_QOS)
        subs = [
            self.create_subscription(JointState, '/joint_states', self.on_state, DATA_QOS,
                                     raw=True),
            self.create_subscription(JointState, '/reference', self.on_reference, DATA_QOS,
                                     raw=True),
            self.create_subscription(JointState, '/effort_cmd', self.on_command, DATA_QOS,
                                     raw=True),
        ]
        R = int(self.with_recorder)
        self.expect_subscribers(self.effort_pub, 1 + R)
        self.expect_subscribers(self.signal_pub, R)
        for s in subs:
            self.expect_publisher(s)
        self.subs = subs
        # Warm the compiled step up on a throwaway copy (see the controller).
        AttackerRuntime(self.exp, 1).step(0, np.zeros(4), np.zeros(4), 0.0)
        self.start_readiness()

    def on_state(self, data: bytes) -> None:
        t_ns, p, v, _ = decode_joint_state(self.state_layout, data)
        self.states[t_ns] = (p[0], p[1], v[0], v[1])
        self.try_join()

    def on_reference(self, data: bytes) -> None:
        t_ns, p, v, _ = decode_joint_state(self.state_layout, data)
        self.refs[t_ns] = (p[0], p[1], v[0], v[1])
        self.try_join()

    def on_command(self, data: bytes) -> None:
        t_ns, _, _, e = decode_joint_state(self.cmd_layout, data)
        self.cmds[t_ns] = e[0]
        self.try_join()

    def try_join(self) -> None:
        """Answer every step, in order, whose three inputs have arrived."""
        while self.exit_code is None:
            t_ns = self.next_k * self.dt_ns
            if t_ns not in self.cmds or t_ns not in self.states or t_ns not in self.refs:
                return
            k = self.next_k
            self.x[:] = self.states.pop(t_ns)
            self.r[:] = self.refs.pop(t_ns)
            tau_cmd = self.cmds.pop(t_ns)
            sigma, active = self.att.step(k, self.x, self.r, tau_cmd)
            tau = tau_cmd + sigma
            if not math.isfinite(tau):
                self.finish(1, f'non-finite attacked force at step {k} '
                            f'(t = {t_ns / 1e9:.9g} s): not forwarded')
                return
            self.effort_pub.publish(self.cmd_layout.encode(t_ns, (), (), (tau,)))
            self.signal_pub.publish(self.signal_layout.encode(t_ns, (sigma, float(active))))
            self.next_k = k + 1


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``fdi_attacker``."""
    return run_node(AttackerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
