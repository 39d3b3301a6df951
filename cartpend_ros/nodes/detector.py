"""``attack_detector``: residual tests on what the controller sees and sends (issue 15).

Joins, by stamp, the measured state the controller receives (``/joint_states``), the reference
state (``/reference``), the controller's state (``/ismc/state``: its weight estimate W_hat_k)
and its command (``/effort_cmd``; ``/effort`` when the graph has no attacker, where the
controller then publishes it), steps :class:`~cartpend_ros.core.detection.Detector` (the
compiled step the offline run table is computed with) once per step, and publishes
``/detector/residual`` k (r_k, z_k, the chi2 window sum, the CUSUM, sigma_hat_k) and
``/detector/alarm`` k (one flag per test). It only observes: nothing waits for it on the
loop's critical path (the recorder, and through it the plant's flow control, does). Its
subscriptions are drained in batches by a timer, as the recorder's are.

The experiment's ``attack_detector`` section holds the tests' parameters; with
``enabled: false`` the node refuses to start (exit 2): leave it out of the graph
(``-p graph.detector:=false`` on every node, ``cartpend run --no-detector``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from rclpy.node import Node

from cartpend_ros.core import topology
from cartpend_ros.core.detection import Detector
from cartpend_ros.core.errors import InputError
from cartpend_ros.nodes.common import GraphNode, message_class, run_node
from cartpend_ros.nodes.messages import codec, decode_command, decode_joint_state

_W1 = 'w_hat_1'
DRAIN_PERIOD_S = 0.005  # the inputs are drained this often (steady clock)


class DetectorNode(GraphNode):
    """Attack detector node (see module docstring)."""

    def __init__(self, argv: Sequence[str]) -> None:
        super().__init__(topology.DETECTOR.name, argv)
        if not self.exp.attack_detector.enabled:
            msg = ('attack_detector.enabled is false: the detector is not part of this run '
                   '(leave it out: -p graph.detector:=false on every node)')
            raise InputError(msg)
        self.det = Detector(self.exp)
        n = self.det.n
        self.dt_ns = self.exp.dt_ns
        self.states: dict[int, tuple[float, float, float, float]] = {}
        self.refs: dict[int, tuple[float, float, float, float]] = {}
        self.weights: dict[int, tuple[float, ...]] = {}
        self.cmds: dict[int, float] = {}
        self.next_k = 0
        self.y = np.empty(4)
        self.r = np.empty(4)
        self.w = np.empty(n)
        self.state_layout = codec(topology.JOINT_STATES)
        self.ref_layout = codec(topology.REFERENCE)
        self.ismc_layout = codec(topology.ISMC_STATE, n)
        ismc = topology.ISMC_STATE.layout
        assert ismc is not None
        self.w0 = ismc.expand(n).index(_W1)
        self.n = n
        cmd_topic = topology.topic(self.graph.subscribes_on(topology.EFFORT_CMD.name))
        self.cmd_layout = codec(cmd_topic)
        self.residual_layout = codec(topology.DETECTOR_RESIDUAL)
        self.alarm_layout = codec(topology.DETECTOR_ALARM)
        self.residual_pub = self.publisher(topology.DETECTOR_RESIDUAL)
        self.alarm_pub = self.publisher(topology.DETECTOR_ALARM)
        # The subscriptions live on a node that no executor spins; a timer drains them (as the
        # recorder does): one wake-up per batch, not four per step (realtime: the detector
        # runs beside the recorder, below the loop's threads, and must keep up).
        self.sink = Node(f'{topology.DETECTOR.name}_sink', context=self.context)
        self.inputs: list[tuple[Any, Any, Callable[[bytes], None]]] = []
        for topic, on in ((topology.JOINT_STATES, self.on_state),
                          (topology.REFERENCE, self.on_reference),
                          (topology.ISMC_STATE, self.on_ismc), (cmd_topic, self.on_command)):
            sub = self.subscription(topic, _never_called, node=self.sink)
            self.inputs.append((sub.handle, message_class(topic.type), on))
            if topic is topology.JOINT_STATES:
                self.mark_state_subscription(sub)
        # the compiled step loaded now (numba cache), on a throwaway copy
        Detector(self.exp).advance(np.zeros(4), np.zeros(4), np.zeros(n), 0.0)
        self.drain_timer = self.create_timer(DRAIN_PERIOD_S, self.drain, clock=self._steady())
        self.start_readiness()

    def drain(self) -> None:
        """Take every message waiting on the four inputs, then answer the steps complete."""
        for handle, msg_type, on in self.inputs:
            while (got := handle.take_message(msg_type, True)) is not None:
                on(got[0])
        self.try_join()

    def on_state(self, data: bytes) -> None:
        t_ns, p, v, _ = decode_joint_state(self.state_layout, data)
        self.states[t_ns] = (p[0], p[1], v[0], v[1])
        self.states_heard += 1

    def on_reference(self, data: bytes) -> None:
        t_ns, p, v, _ = decode_joint_state(self.ref_layout, data)
        self.refs[t_ns] = (p[0], p[1], v[0], v[1])

    def on_ismc(self, data: bytes) -> None:
        t_ns, p, _, _ = decode_joint_state(self.ismc_layout, data)
        self.weights[t_ns] = tuple(p[self.w0:self.w0 + self.n])

    def on_command(self, data: bytes) -> None:
        t_ns, tau = decode_command(self.cmd_layout, data)
        self.cmds[t_ns] = tau

    def try_join(self) -> None:
        """Answer every step, in order, whose four inputs have arrived."""
        states, refs, weights, cmds = self.states, self.refs, self.weights, self.cmds
        while self.exit_code is None:
            t_ns = self.next_k * self.dt_ns
            if t_ns not in cmds or t_ns not in states or t_ns not in refs or t_ns not in weights:
                return
            self.y[:] = states.pop(t_ns)
            self.r[:] = refs.pop(t_ns)
            self.w[:] = weights.pop(t_ns)
            out = self.det.advance(self.y, self.r, self.w, cmds.pop(t_ns)).tolist()
            self.residual_pub.publish(self.residual_layout.encode(t_ns, out[:8]))
            self.alarm_pub.publish(self.alarm_layout.encode(t_ns, out[8:]))
            self.next_k += 1

    def close(self) -> None:
        self.sink.destroy_node()


def _never_called(_: bytes) -> None:  # the sink node is not spun; drain() takes its messages
    raise AssertionError('attack_detector_sink is drained, not spun')


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``attack_detector``."""
    return run_node(DetectorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
