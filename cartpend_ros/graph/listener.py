"""The supervisor's status listener: a small rclpy node in the run's domain on /plant/status."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Mapping

from cartpend_ros.core import topology


class StatusListener:
    """A small rclpy node in the supervisor, in the run's domain, following /plant/status.

    Raw subscription, fixed-layout decoding, and no executor: :meth:`spin` sleeps, then takes
    every status queued meanwhile (rclpy's ``take_message``). In realtime mode the plant
    publishes a status every step, and an executor waking once per message would take CPU the
    graph needs (bench/bench_soak.py reports the supervisor's share).

    Only statuses stamped with ``run_id`` (the ``run`` label) count: a status of another run (an
    orphan of a crashed run, or a forged one) is counted in :attr:`foreign` and otherwise
    ignored. ``environment``: the variables its participant is created under (the run's DDS
    profile, see :mod:`cartpend_ros.graph.dds`).
    """

    def __init__(self, domain_id: int, run_id: int = 0,
                 environment: Mapping[str, str] | None = None) -> None:
        import rclpy
        from rclpy.context import Context
        from sensor_msgs.msg import JointState

        from cartpend_ros.graph.dds import process_environment
        from cartpend_ros.nodes.common import ros_qos
        from cartpend_ros.nodes.messages import codec

        self.ctx = Context()
        with process_environment(environment or {}):
            rclpy.init(args=[], context=self.ctx, domain_id=domain_id)  # no signal handlers
            self.node = rclpy.create_node(topology.SUPERVISOR.name, context=self.ctx,
                                          enable_rosout=False)
        self.run_id = run_id
        self.step = -1
        self.n_steps = 0
        self.done = False
        self.error = False
        self.received = 0
        self.foreign = 0
        self.last_at = time.monotonic()  # when the last status of this run arrived
        status = topology.PLANT_STATUS
        assert status.layout is not None and status.qos is not None
        self.layout = codec(status)
        labels = ('step', 'n_steps', 'done', 'error', 'run')
        self._at = {label: status.layout.index(label) for label in labels}
        self._sub = self.node.create_subscription(JointState, status.name, self._on_status,
                                                  ros_qos(status.qos), raw=True)

    def _on_status(self, data: bytes) -> None:
        from cartpend_ros.nodes.messages import decode_joint_state

        p = decode_joint_state(self.layout, data)[1]
        at = self._at
        if self.run_id and p[at['run']] != float(self.run_id):
            self.foreign += 1
            return
        self.received += 1
        self.last_at = time.monotonic()
        self.step, self.n_steps = int(p[at['step']]), int(p[at['n_steps']])
        self.done = self.done or p[at['done']] != 0.0
        self.error = self.error or p[at['error']] != 0.0

    def spin(self, timeout: float) -> None:
        """Wait ``timeout`` seconds, then take every status queued."""
        if timeout > 0.0:
            time.sleep(timeout)
        take = self._sub.handle.take_message
        while (got := take(self._sub.msg_type, True)) is not None:
            self._on_status(got[0])

    def drain(self, seconds: float) -> None:
        """Handle pending status messages for up to ``seconds`` (until done or an error)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end and not (self.done or self.error):
            self.spin(0.05)

    def close(self) -> None:
        import rclpy

        with contextlib.suppress(Exception):
            self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
