"""``ismc_controller``: reference model + adaptive integral sliding-mode controller.

Answers each ``/joint_states`` sample k with ``/effort_cmd`` k and ``/ismc/state`` k, and
publishes ``/reference`` k+1 right after (the reference model depends on time only; step 0's
goes out just before ``/effort_cmd`` 0), all computed by
:class:`~cartpend_ros.core.runtime.ControllerRuntime` (the compiled step of the offline loop).
Without an attacker, remap ``effort_cmd:=effort``; with a sensor attack
(``fdi_attacker.sensor_attack``), ``joint_states:=joint_states_attacked`` (checked: the node
refuses to start, exit 2, when the remap and the experiment disagree). A non-finite command
is never published: the node reports it and exits 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cartpend_ros.core import topology
from cartpend_ros.core.errors import InputError
from cartpend_ros.core.runtime import ControllerRuntime
from cartpend_ros.nodes.common import GraphNode, run_node
from cartpend_ros.nodes.messages import codec, decode_joint_state


class ControllerNode(GraphNode):
    """Controller node (see module docstring)."""

    def __init__(self, argv: Sequence[str]) -> None:
        super().__init__(topology.CONTROLLER.name, argv)
        self.ctrl = ControllerRuntime(self.exp)
        self.dt_ns = self.exp.dt_ns
        self.k = 0
        self.x = np.empty(4)
        self.js_layout = codec(topology.JOINT_STATES)
        self.ref_layout = codec(topology.REFERENCE)
        self.cmd_layout = codec(topology.EFFORT_CMD)
        state = topology.ISMC_STATE.layout
        assert state is not None
        self.state_layout = codec(topology.ISMC_STATE, self.ctrl.n)
        self.report = self.ctrl.reporter(state.expand(self.ctrl.n).names)
        self.ref_pub = self.publisher(topology.REFERENCE)
        self.cmd_pub = self.publisher(topology.EFFORT_CMD)
        self.state_pub = self.publisher(topology.ISMC_STATE)
        self.js_sub = self.subscription(topology.JOINT_STATES, self.on_state)
        hop = topology.JOINT_STATES_ATTACKED.name
        if self.graph.sensing != self.js_sub.topic_name.endswith(hop):
            kind = self.exp.fdi_attacker.sensor_attack.type
            raise InputError(
                f'fdi_attacker.sensor_attack.type is {kind}, so the controller reads {hop}: '
                f'start it with -r {topology.JOINT_STATES.name[1:]}:={hop[1:]}'
                if self.graph.sensing else
                f'the controller subscribes {self.js_sub.topic_name}, but the experiment has no '
                f'sensor attack (fdi_attacker.sensor_attack.type none): drop the remap')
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
            self.finish(1, f'{self.js_sub.topic_name} stamped {t_ns} ns, expected step {k} '
                        f'({k * self.dt_ns} ns): a sample was lost or reordered')
            return
        x = self.x
        x[0], x[1] = pos[0], pos[1]
        x[2], x[3] = vel[0], vel[1]
        t = t_ns / 1e9
        tau_cmd, T = self.ctrl.step(k, t, x)
        if not math.isfinite(tau_cmd):
            self.finish(1, f'non-finite control at step {k} (t = {t:.9g} s): not published')
            return
        if k == 0:
            self.publish_reference(0, T)
        self.cmd_pub.publish(self.cmd_layout.encode(t_ns, (), (), (tau_cmd,)))
        self.state_pub.publish(self.state_layout.encode(t_ns, self.report()))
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
