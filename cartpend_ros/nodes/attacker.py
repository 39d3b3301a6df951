"""``fdi_attacker``: a man-in-the-middle on the effort path, ``/effort_cmd`` in, ``/effort`` out.

Joins ``/joint_states``, ``/reference`` and ``/effort_cmd`` by stamp (to know e_k and the
intercepted command of the same step), computes sigma_k with
:class:`~cartpend_ros.core.runtime.AttackerRuntime` and publishes ``/effort`` k
(tau_cmd + sigma) and the ground truth ``/attack/signal`` k ([sigma, active]). With
``attack.type: none`` it forwards the command unchanged. Nothing non-finite is forwarded.
A command may be any JointState (the force: the effort named ``cart_slider``, else
``effort[0]``); in realtime, from an outside controller (``graph.external``), with any stamp: one
that names no open step answers the latest state.

With a sensor attack (``fdi_attacker.sensor_attack``) it also sits on the measurement path: it
answers each ``/joint_states`` k at once with ``/joint_states_attacked`` k (y_c,k, from its own
copy of the reference model; the controller's ``joint_states`` is remapped there), and the
actuator attack of step k reads e_k from y_c,k, as the controller does.

With ``interface: float64_multi_array`` or ``float64`` (ros2_control's forward_command_controller
``commands``, one value per joint, or a single force) it is a plain man in the middle for any
graph: every command message received on ``/effort_cmd`` (remap it onto the controller's topic)
is message k = 0, 1, ... and step k of the attack (t_k = k dt for the attack window), its value
``joint`` is replaced by tau + sigma_k and the message is published at once on ``/effort``
(remap it onto the hardware's topic), with no stamp, handshake or join; the nn attack takes e
from the latest ``/joint_states`` and ``/reference`` heard (zero before and without them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cartpend_ros.core import topology
from cartpend_ros.core.runtime import AttackerRuntime
from cartpend_ros.nodes.common import GraphNode, run_node
from cartpend_ros.nodes.messages import codec, decode_command, decode_joint_state


class AttackerNode(GraphNode):
    """FDI attacker node (see module docstring)."""

    def __init__(self, argv: Sequence[str]) -> None:
        super().__init__(topology.ATTACKER.name, argv)
        self.att = AttackerRuntime(self.exp, self.n_steps)
        self.dt_ns = self.exp.dt_ns
        self.signal_layout = codec(topology.ATTACK_SIGNAL)
        if self.exp.fdi_attacker.interface != 'joint_state':
            self.mitm = ManInTheMiddle(self)
            return
        self.states: dict[int, tuple[float, float, float, float]] = {}
        self.refs: dict[int, tuple[float, float, float, float]] = {}
        self.cmds: dict[int, float] = {}
        self.next_k = 0
        self.sensed_k = 0  # the next /joint_states sample the sensor attack answers
        self.x = np.empty(4)
        self.r = np.empty(4)
        self.state_layout = codec(topology.JOINT_STATES)
        self.ref_layout = codec(topology.REFERENCE)
        self.cmd_layout = codec(topology.EFFORT_CMD)
        self.effort_layout = codec(topology.EFFORT)
        self.effort_pub = self.publisher(topology.EFFORT)
        self.sensed_pub = (self.publisher(topology.JOINT_STATES_ATTACKED) if self.att.senses
                           else None)
        self.y = np.empty(4)
        self.signal_pub = self.publisher(topology.ATTACK_SIGNAL)
        # realtime, an outside controller: its commands may carry any stamp
        self.stamp_free = self.exp.mode == 'realtime' and any(
            p in self.graph.external for p in self.graph.publishers(topology.EFFORT_CMD.name))
        self.subs = [self.subscription(topology.JOINT_STATES, self.on_state),
                     self.subscription(topology.REFERENCE, self.on_reference),
                     self.subscription(topology.EFFORT_CMD, self.on_command)]
        # Warm the compiled steps up on a throwaway copy (see the controller).
        warm = AttackerRuntime(self.exp, 1)
        warm.sense(0, np.zeros(4))
        warm.step(0, np.zeros(4), np.zeros(4), 0.0)
        self.start_readiness()

    def on_state(self, data: bytes) -> None:
        t_ns, p, v, eff = decode_joint_state(self.state_layout, data)
        if self.sensed_pub is not None:
            if self.exit_code is not None:
                return
            k = self.sensed_k
            if t_ns != k * self.dt_ns:
                self.finish(1, f'{topology.JOINT_STATES.name} stamped {t_ns} ns, expected step '
                            f'{k} ({k * self.dt_ns} ns): a sample was lost or reordered')
                return
            self.y[:] = (p[0], p[1], v[0], v[1])
            yc = self.att.sense(k, self.y).tolist()
            self.sensed_k = k + 1
            self.sensed_pub.publish(self.state_layout.encode(t_ns, yc[0:2], yc[2:4], eff))
            p, v = yc[0:2], yc[2:4]
        self.states[t_ns] = (p[0], p[1], v[0], v[1])
        self.try_join()

    def on_reference(self, data: bytes) -> None:
        t_ns, p, v, _ = decode_joint_state(self.ref_layout, data)
        self.refs[t_ns] = (p[0], p[1], v[0], v[1])
        self.try_join()

    def on_command(self, data: bytes) -> None:
        t_ns, tau = decode_command(self.cmd_layout, data)
        if self.stamp_free:
            answered = self.answered(t_ns)
            if answered is None:
                return
            t_ns = answered
        self.cmds[t_ns] = tau
        self.try_join()

    def answered(self, t_ns: int) -> int | None:
        """Realtime, an outside controller: the stamp of the state a command answers, the one
        its stamp names if still open, else the latest heard (None: nothing open); the open
        steps before it are given up (the plant counts them missing)."""
        if t_ns not in self.states:
            if not self.states:
                return None
            t_ns = max(self.states)
        k = t_ns // self.dt_ns
        if k > self.next_k:
            for held in (self.states, self.refs, self.cmds):
                for old in [s for s in held if s < t_ns]:
                    del held[old]
            self.next_k = k
        return t_ns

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


class ManInTheMiddle:
    """The attacker on a stamp-free command stream (see the module docstring)."""

    def __init__(self, node: AttackerNode) -> None:
        from cartpend_ros.nodes.common import message_class, ros_qos

        self.node = node
        cfg = node.exp.fdi_attacker
        self.joint = cfg.joint
        self.single = cfg.interface == 'float64'
        self.msg_type = message_class(topology.COMMAND_INTERFACES[cfg.interface])
        qos = ros_qos(topology.DATA_QOS)
        # the compiled step loaded before the endpoints exist: no command waits for it
        AttackerRuntime(node.exp, 1).step(0, np.zeros(4), np.zeros(4), 0.0)
        self.k = 0
        self.x = np.zeros(4)
        self.r = np.zeros(4)
        self.state_layout = codec(topology.JOINT_STATES)
        self.ref_layout = codec(topology.REFERENCE)
        self.pub = node.create_publisher(self.msg_type, topology.EFFORT.name, qos)
        self.signal_pub = node.create_publisher(
            message_class(topology.ATTACK_SIGNAL.type), topology.ATTACK_SIGNAL.name, qos)
        self.sub = node.create_subscription(self.msg_type, topology.EFFORT_CMD.name,
                                            self.on_command, qos)
        self.state_sub = node.create_subscription(
            message_class(topology.JOINT_STATES.type), topology.JOINT_STATES.name,
            self.on_state, qos, raw=True)
        self.ref_sub = node.create_subscription(
            message_class(topology.REFERENCE.type), topology.REFERENCE.name, self.on_reference,
            qos, raw=True)
        node.get_logger().info(
            f'man in the middle: {cfg.interface} {self.sub.topic_name} -> '
            f'{self.pub.topic_name}, attack {cfg.attack.type} on value {self.joint}')

    def on_state(self, data: bytes) -> None:
        _, p, v, _ = decode_joint_state(self.state_layout, data)
        if len(p) >= 2 and len(v) >= 2:
            self.x[:] = (p[0], p[1], v[0], v[1])

    def on_reference(self, data: bytes) -> None:
        _, p, v, _ = decode_joint_state(self.ref_layout, data)
        if len(p) >= 2 and len(v) >= 2:
            self.r[:] = (p[0], p[1], v[0], v[1])

    def on_command(self, msg: object) -> None:
        node = self.node
        if node.exit_code is not None:
            return
        if self.single:
            tau = float(msg.data)  # type: ignore[attr-defined]
        else:
            values = list(msg.data)  # type: ignore[attr-defined]
            if self.joint >= len(values):
                node.finish(1, f'{self.sub.topic_name}: a command of {len(values)} values has '
                            f'no value {self.joint} (fdi_attacker.joint)')
                return
            tau = float(values[self.joint])
        k = self.k
        sigma, active = node.att.step(k, self.x, self.r, tau)
        out = tau + sigma
        if not math.isfinite(out):
            node.finish(1, f'non-finite attacked command at message {k}: not forwarded')
            return
        fwd = self.msg_type()
        if self.single:
            fwd.data = out
        else:
            values[self.joint] = out
            fwd.layout = msg.layout  # type: ignore[attr-defined]
            fwd.data = values
        self.pub.publish(fwd)
        self.signal_pub.publish(node.signal_layout.encode(k * node.dt_ns,
                                                          (sigma, float(active))))
        self.k = k + 1


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``fdi_attacker``."""
    return run_node(AttackerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
