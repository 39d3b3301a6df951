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

from cartpend_ros.core import topology
from cartpend_ros.core.runtime import AttackerRuntime
from cartpend_ros.nodes.common import GraphNode, run_node
from cartpend_ros.nodes.messages import codec, decode_joint_state


class AttackerNode(GraphNode):
    """FDI attacker node (see module docstring)."""

    def __init__(self, argv: Sequence[str]) -> None:
        super().__init__(topology.ATTACKER.name, argv)
        self.att = AttackerRuntime(self.exp, self.n_steps)
        self.dt_ns = self.exp.dt_ns
        self.states: dict[int, tuple[float, float, float, float]] = {}
        self.refs: dict[int, tuple[float, float, float, float]] = {}
        self.cmds: dict[int, float] = {}
        self.next_k = 0
        self.x = np.empty(4)
        self.r = np.empty(4)
        self.state_layout = codec(topology.JOINT_STATES)
        self.ref_layout = codec(topology.REFERENCE)
        self.cmd_layout = codec(topology.EFFORT_CMD)
        self.effort_layout = codec(topology.EFFORT)
        self.signal_layout = codec(topology.ATTACK_SIGNAL)
        self.effort_pub = self.publisher(topology.EFFORT)
        self.signal_pub = self.publisher(topology.ATTACK_SIGNAL)
        self.subs = [self.subscription(topology.JOINT_STATES, self.on_state),
                     self.subscription(topology.REFERENCE, self.on_reference),
                     self.subscription(topology.EFFORT_CMD, self.on_command)]
        # Warm the compiled step up on a throwaway copy (see the controller).
        AttackerRuntime(self.exp, 1).step(0, np.zeros(4), np.zeros(4), 0.0)
        self.start_readiness()

    def on_state(self, data: bytes) -> None:
        t_ns, p, v, _ = decode_joint_state(self.state_layout, data)
        self.states[t_ns] = (p[0], p[1], v[0], v[1])
        self.try_join()

    def on_reference(self, data: bytes) -> None:
        t_ns, p, v, _ = decode_joint_state(self.ref_layout, data)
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
            self.effort_pub.publish(self.effort_layout.encode(t_ns, (), (), (tau,)))
            self.signal_pub.publish(self.signal_layout.encode(t_ns, (sigma, float(active))))
            self.next_k = k + 1


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``fdi_attacker``."""
    return run_node(AttackerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
