"""``ismc_controller``: reference model + adaptive integral sliding-mode controller.

Answers each ``/joint_states`` sample k with ``/effort_cmd`` k and ``/ismc/state`` k, and
publishes ``/reference`` k+1 right after (the reference model depends on time only; step 0's
goes out just before ``/effort_cmd`` 0), all computed by
:class:`~cartpend_ros.core.runtime.ControllerRuntime` (the compiled step of the offline loop).
Without an attacker, remap ``effort_cmd:=effort``. A non-finite command is never published:
the node reports it and exits 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from sensor_msgs.msg import JointState

from cartpend_ros.core.runtime import ControllerRuntime
from cartpend_ros.nodes.common import DATA_QOS, GraphNode, run_node
from cartpend_ros.nodes.messages import (
    CART,
    JOINTS,
    FixedJointState,
    decode_joint_state,
    ismc_labels,
)


class ControllerNode(GraphNode):
    """Controller node (see module docstring)."""

    def __init__(self, argv: Sequence[str]) -> None:
        super().__init__('ismc_controller', argv)
        self.ctrl = ControllerRuntime(self.exp)
        self.dt_ns = self.exp.dt_ns
        self.k = 0
        self.x = np.empty(4)
        self.js_layout = FixedJointState(JOINTS, 2, 2, 2)
        self.ref_layout = FixedJointState(JOINTS, 2, 2, 2)
        self.cmd_layout = FixedJointState(CART, 0, 0, 1)
        labels = ismc_labels(self.ctrl.n)
        self.state_layout = FixedJointState(labels, len(labels))
        self.ref_pub = self.create_publisher(JointState, '/reference', DATA_QOS)
        self.cmd_pub = self.create_publisher(JointState, '/effort_cmd', DATA_QOS)
        self.state_pub = self.create_publisher(JointState, '/ismc/state', DATA_QOS)
        self.js_sub = self.create_subscription(JointState, '/joint_states', self.on_state,
                                               DATA_QOS, raw=True)
        R = int(self.with_recorder)
        self.expect_subscribers(self.ref_pub, int(self.with_attacker) + R)
        self.expect_subscribers(self.cmd_pub, 1 + R)  # attacker, or the plant when remapped
        self.expect_subscribers(self.state_pub, R)
        self.expect_publisher(self.js_sub)
        # Load the compiled step (numba cache) now, on a throwaway copy, not in the first
        # callback: the plant's watchdog would count it against plant.effort_timeout.
        ControllerRuntime(self.exp).step(0, 0.0, np.array(self.exp.e0, dtype=np.float64))
        self.start_readiness()

    def on_state(self, data: bytes) -> None:
        if self.exit_code is not None:
            return
        t_ns, pos, vel, _ = decode_joint_state(self.js_layout, data)
        k = self.k
        if t_ns != k * self.dt_ns:
            self.finish(1, f'/joint_states stamped {t_ns} ns, expected step {k} '
                        f'({k * self.dt_ns} ns): a sample was lost or reordered')
            return
        x = self.x
        x[0], x[1] = pos[0], pos[1]
        x[2], x[3] = vel[0], vel[1]
        t = t_ns / 1e9
        tau_cmd, T = self.ctrl.step(k, t, x)
        out = self.ctrl.out
        if not math.isfinite(tau_cmd):
            self.finish(1, f'non-finite control at step {k} (t = {t:.9g} s): not published')
            return
        if k == 0:
            self.publish_reference(0, T)
        self.cmd_pub.publish(self.cmd_layout.encode(t_ns, (), (), (tau_cmd,)))
        o = out.tolist()
        self.state_pub.publish(self.state_layout.encode(
            t_ns, [o[4], *self.ctrl.w_hat.tolist(), o[6], o[7], o[1], o[2], o[3]]))
        self.ctrl.advance_reference(T)
        self.k = k + 1
        if self.k < self.n_steps:
            # r_(k+1) and T(t_(k+1)) depend on time only: /reference k+1 goes out now, while
            # the plant integrates, so that /effort_cmd is the controller's only publication
            # on the loop's critical path (/joint_states k+1 -> /effort k+1).
            self.publish_reference(self.k, self.ctrl.ref.input(self.k * self.dt_ns / 1e9))

    def publish_reference(self, k: int, T: float) -> None:
        """/reference k: the reference model's state r_k (held now) and T(t_k)."""
        r = self.ctrl.ref.r.tolist()
        self.ref_pub.publish(self.ref_layout.encode(k * self.dt_ns, r[0:2], r[2:4], (T, 0.0)))


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``ismc_controller``."""
    return run_node(ControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
