"""``attack_detector``: residual tests on what the controller sees and sends (issue 15).

Joins, by stamp, the measured state the controller receives (``/joint_states``), the reference
state (``/reference``), the controller's state (``/ismc/state``: its weight estimate W_hat_k)
and its command (``/effort_cmd``; ``/effort`` when the graph has no attacker, where the
controller then publishes it), steps :class:`~cartpend_ros.core.detection.Detector` (the
compiled step the offline run table is computed with) once per step, and publishes
``/detector/residual`` k (r_k, z_k, the chi2 window sum, the CUSUM, sigma_hat_k) and
``/detector/alarm`` k (one flag per test). It only observes: nothing waits for it on the
loop's critical path (the recorder, and through it the plant's flow control, does).

The experiment's ``attack_detector`` section holds the tests' parameters; with
``enabled: false`` the node refuses to start (exit 2): leave it out of the graph
(``-p graph.detector:=false`` on every node, ``cartpend run --no-detector``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cartpend_ros.core import topology
from cartpend_ros.core.detection import Detector
from cartpend_ros.core.errors import InputError
from cartpend_ros.nodes.common import GraphNode, run_node
from cartpend_ros.nodes.messages import codec, decode_command, decode_joint_state

_W1 = 'w_hat_1'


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
        self.subs = [self.subscription(topology.JOINT_STATES, self.on_state),
                     self.subscription(topology.REFERENCE, self.on_reference),
                     self.subscription(topology.ISMC_STATE, self.on_ismc),
                     self.subscription(cmd_topic, self.on_command)]
        # the compiled step loaded now (numba cache), on a throwaway copy
        Detector(self.exp).advance(np.zeros(4), np.zeros(4), np.zeros(n), 0.0)
        self.start_readiness()

    def on_state(self, data: bytes) -> None:
        t_ns, p, v, _ = decode_joint_state(self.state_layout, data)
        self.states[t_ns] = (p[0], p[1], v[0], v[1])
        self.try_join()

    def on_reference(self, data: bytes) -> None:
        t_ns, p, v, _ = decode_joint_state(self.ref_layout, data)
        self.refs[t_ns] = (p[0], p[1], v[0], v[1])
        self.try_join()

    def on_ismc(self, data: bytes) -> None:
        t_ns, p, _, _ = decode_joint_state(self.ismc_layout, data)
        self.weights[t_ns] = tuple(p[self.w0:self.w0 + self.n])
        self.try_join()

    def on_command(self, data: bytes) -> None:
        t_ns, tau = decode_command(self.cmd_layout, data)
        self.cmds[t_ns] = tau
        self.try_join()

    def try_join(self) -> None:
        """Answer every step, in order, whose four inputs have arrived."""
        while self.exit_code is None:
            t_ns = self.next_k * self.dt_ns
            if (t_ns not in self.cmds or t_ns not in self.states or t_ns not in self.refs
                    or t_ns not in self.weights):
                return
            self.y[:] = self.states.pop(t_ns)
            self.r[:] = self.refs.pop(t_ns)
            self.w[:] = self.weights.pop(t_ns)
            out = self.det.advance(self.y, self.r, self.w, self.cmds.pop(t_ns)).tolist()
            self.residual_pub.publish(self.residual_layout.encode(t_ns, out[:8]))
            self.alarm_pub.publish(self.alarm_layout.encode(t_ns, out[8:]))
            self.next_k += 1


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``attack_detector``."""
    return run_node(DetectorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
