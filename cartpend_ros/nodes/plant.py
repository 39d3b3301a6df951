"""``plant``: the cart-pendulum simulator and time master of the graph.

Lockstep (default): publishes ``/joint_states`` and ``/clock`` for step k, waits for ``/effort``
stamped t_k, integrates one period (RK4, zero-order hold) and publishes step k+1; after step
n-1 it announces ``done`` on ``/plant/status``. A watchdog timer (steady clock) ends the run
with exit 1 when ``/effort`` stays silent for ``plant.effort_timeout`` seconds. Besides every
``PROGRESS_EVERY`` steps, the status goes out at least every ``HEARTBEAT_S`` while the plant
advances, so the supervisor can tell a slow plant from a hung one.

Realtime: a steady-clock timer at 1/dt integrates with the latest effort held; the latency from
publishing ``/joint_states`` k to receiving ``/effort`` k, and every late or missing command,
are measured and published per step on ``/plant/status``; after ``plant.missed_limit`` misses
in a row the safe action (zero force or hold) is applied and flagged.

An outside controller (``graph.external``): the plant publishes ``/reference`` k, from its own
copy of the reference model, just before ``/joint_states`` k. In realtime a command on
``/effort`` from an outside node may carry any stamp: one that names no earlier step answers
the latest state.

Only readiness and recorder progress of its own run (``graph.run_id``) count: a
``/recorder/progress`` of another run (``[recorded, run]``) never releases a held plant.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from std_msgs.msg import Int64MultiArray

from cartpend_ros.core import topology
from cartpend_ros.core.runtime import PlantSim
from cartpend_ros.nodes.common import (
    RECORDER_SILENT_MIN_S,
    GraphNode,
    ready_token,
    run_node,
)
from cartpend_ros.nodes.messages import clock_bytes, codec, decode_command
from cartpend_ros.nodes.realtime import CpuLatencyRequest

PROGRESS_EVERY = 1000  # steps between progress reports on /plant/status (lockstep)
HEARTBEAT_S = 1.0  # lockstep: wall s after which a step that advanced gets a status anyway
# Lockstep flow control: the plant holds step k back while the recorder has recorded fewer than
# k - RECORDER_LAG_MAX steps, so a slow recorder slows the loop instead of overflowing the
# publishers' keep-all histories (Fast DDS gives up on a publish once a reliable reader is
# max_samples = 5000 messages behind).
RECORDER_LAG_MAX = 1000


class PlantNode(GraphNode):
    """Plant simulator node (see module docstring)."""

    def __init__(self, argv: Sequence[str]) -> None:
        super().__init__(topology.PLANT.name, argv)
        exp = self.exp
        self.dt_ns = exp.dt_ns
        self.sim = PlantSim(exp, self.n_steps)
        self.realtime = exp.mode == 'realtime'
        self.k = 0  # the step whose state was published last
        self.applied = 0.0  # force applied over the previous step
        self.js_layout = codec(topology.JOINT_STATES)
        self.effort_layout = codec(topology.EFFORT)
        self.status_layout = codec(topology.PLANT_STATUS)
        assert topology.PLANT_STATUS.layout is not None
        self.status_labels = topology.PLANT_STATUS.layout.names
        self.js_pub = self.publisher(topology.JOINT_STATES)
        self.state_pub = self.publisher(topology.PLANT_STATE)
        self.clock_pub = self.publisher(topology.CLOCK_TOPIC)
        self.status_pub = self.publisher(topology.PLANT_STATUS)
        self.effort_sub = self.subscription(topology.EFFORT, self.on_effort)
        # an outside controller's seat: the plant publishes /reference k (its own copy of the
        # reference model, the same bits as the controller's) before /joint_states k
        self.ref_layout = codec(topology.REFERENCE)
        self.ref_pub = (self.publisher(topology.REFERENCE)
                        if topology.REFERENCE in self.graph.stands_in(self.seat.name) else None)
        # realtime, /effort straight from an outside node: its stamps may be anything
        self.stamp_free = self.realtime and any(
            p in self.graph.external for p in self.graph.publishers(self.effort_sub.topic_name))
        self.peers = {ready_token(p, self.run_id) for p in self.graph.peers()}
        self.steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.started = False
        self.cpu_latency: CpuLatencyRequest | None = None
        self.last_publish = time.monotonic()
        self.status_k = -1  # the step of the last status (a step gets at most one)
        self.status_at = time.monotonic()
        # realtime bookkeeping
        self.late = 0
        self.missing = 0
        self.in_a_row = 0
        self.safe = False
        self.pending: float | None = None  # effort of step k, if it arrived on time
        self.pub_time = 0.0
        self.latency = math.nan
        self.stray = 0
        self.recorded = 0
        self.held_back = False
        self.holds = 0  # lockstep: times the recorder's lag held a step back
        self.held_s = 0.0  # and the wall time those holds lasted
        self.held_at = 0.0
        self.last_progress = time.monotonic()
        self.foreign_progress = 0  # /recorder/progress messages of another run, ignored
        self.t_first = time.monotonic()
        self.progress_sub = self.subscription(topology.PROGRESS, self.on_progress, raw=False)
        # Warm the compiled integrator up on a throwaway copy: the first step must not count
        # its loading against the watchdog.
        PlantSim(exp, 1).advance(0, 0.0, 0.0)
        self.start_readiness()

    # -- start ------------------------------------------------------------------------------
    def peers_ready(self) -> bool:
        return self.peers <= self.heard_tokens and self.exit_code is None

    def on_disagreement(self, error: str) -> None:
        self.publish_status(error=True)
        super().on_disagreement(error)

    def recorder_gone(self) -> bool:
        """Whether the recorder has left the graph (it closes its bag first)."""
        return bool(self.progress_sub.get_publisher_count() == 0)

    def waiting_for(self) -> list[str]:
        return sorted(p.split(' ')[0] for p in self.peers - self.heard_tokens)

    def on_ready(self) -> None:
        self.started = True
        self.t_first = time.monotonic()
        self.get_logger().info(f'graph ready; {self.exp.mode} run of {self.n_steps} steps')
        if self.n_steps == 0:
            self.publish_status(done=True)
            self.end_after_done(self.recorder_gone)
            return
        self.publish_step()
        if self.realtime:
            if self.exp.rt_cpu_latency >= 0:
                self.cpu_latency = CpuLatencyRequest(self.exp.rt_cpu_latency)
                if self.cpu_latency.error:
                    self.get_logger().warning(
                        f'realtime: no CPU latency request ({self.cpu_latency.error}); '
                        'idle CPUs may wake up late')
            self.timer = self.create_timer(self.exp.dt, self.on_tick, clock=self.steady)
        else:
            self.watchdog = self.create_timer(0.1, self.on_watchdog, clock=self.steady)

    # -- stepping -------------------------------------------------------------------------
    def publish_step(self) -> None:
        """Publish the measured state of step self.k (and /clock)."""
        x = self.sim.measure(self.k)
        t_ns = self.k * self.dt_ns
        xs = x.tolist()
        js = self.js_layout.encode(t_ns, xs[0:2], xs[2:4], (self.applied, 0.0))
        if self.ref_pub is not None:
            ref = self.sim.ref
            r = ref.r.tolist()
            self.ref_pub.publish(self.ref_layout.encode(t_ns, r[0:2], r[2:4],
                                                        (ref.input(t_ns / 1e9), 0.0)))
        self.pub_time = time.monotonic()
        self.last_publish = self.pub_time
        self.js_pub.publish(js)
        self.clock_pub.publish(clock_bytes(t_ns))
        if not self.realtime and self.k % PROGRESS_EVERY == 0 and self.status_k != self.k:
            self.publish_status()

    def integrate(self, tau: float) -> None:
        """Advance from step k to k+1 with tau_tilde_k held; /plant/state k: the true x_k and
        the force the actuator applied."""
        k = self.k
        xs = self.sim.x.tolist()
        self.sim.advance(k, (k * self.dt_ns) / 1e9, tau)
        self.applied = self.sim.applied
        self.state_pub.publish(self.js_layout.encode(
            k * self.dt_ns, xs[0:2], xs[2:4], (self.applied, float(self.sim.saturated))))
        self.k = k + 1

    def on_effort(self, data: bytes) -> None:
        t_ns, tau = decode_command(self.effort_layout, data)
        if not self.started or self.exit_code is not None:
            return
        if not math.isfinite(tau):
            self.publish_status(error=True)
            self.finish(1, f'{self.effort_sub.topic_name} of t = {t_ns / 1e9:.9g} s is not a '
                        'finite force')
            return
        if self.realtime:
            self.on_effort_realtime(t_ns, tau)
            return
        if t_ns != self.k * self.dt_ns or self.k >= self.n_steps:
            self.stray += 1
            self.get_logger().warning(f'ignored {self.effort_sub.topic_name} stamped {t_ns} ns '
                                     f'at step {self.k}')
            return
        self.integrate(tau)
        if self.k >= self.n_steps:
            self.publish_status(done=True)
            self.end_after_done(self.recorder_gone)
            wall = time.monotonic() - self.t_first
            self.get_logger().info(f'done: {self.n_steps} steps in {wall:.3f} s '
                                   f'({self.n_steps / wall:.0f} steps/s; held back by the '
                                   f'recorder {self.holds} times, {self.held_s:.3f} s)')
            self.watchdog.cancel()
            return
        if self.graph.has(topology.RECORDER.name) and self.k - self.recorded > RECORDER_LAG_MAX:
            self.held_back = True  # resumed by on_progress
            self.holds += 1
            self.held_at = time.monotonic()
            return
        self.publish_step()

    def on_progress(self, msg: Int64MultiArray) -> None:
        """The recorder's progress, [steps fully recorded, run]: flow control for lockstep.
        Progress of another run (an orphan recorder's latched one, a forged one) is ignored."""
        if len(msg.data) != 2 or int(msg.data[1]) != self.run_id:
            self.foreign_progress += 1
            if self.foreign_progress == 1:
                self.get_logger().warning(f'ignoring {self.progress_sub.topic_name} of another '
                                          f'run: {list(msg.data)}')
            return
        self.recorded = int(msg.data[0])
        self.last_progress = time.monotonic()
        if self.held_back and self.k - self.recorded <= RECORDER_LAG_MAX // 2:
            self.held_back = False
            self.held_s += time.monotonic() - self.held_at
            self.publish_step()

    def on_watchdog(self) -> None:
        if self.k >= self.n_steps or self.exit_code is not None:
            return
        now = time.monotonic()
        if self.k != self.status_k and now - self.status_at >= HEARTBEAT_S:
            self.publish_status()
        if self.held_back:
            silent = now - max(self.last_progress, self.last_publish)
            # a recorder draining a backlog on a loaded machine gets more slack than /effort
            if silent > max(RECORDER_SILENT_MIN_S, 5.0 * self.exp.plant.effort_timeout):
                self.publish_status(error=True)
                self.finish(1, f'{self.progress_sub.topic_name} silent for {silent:.1f} s at '
                            f'step {self.k}: the recorder stopped recording ({self.recorded} '
                            'steps recorded)')
            return
        silent = now - self.last_publish
        if silent > self.exp.plant.effort_timeout:
            self.publish_status(error=True)
            self.finish(1, f'{self.effort_sub.topic_name} silent for {silent:.1f} s at step '
                        f'{self.k} (t = {self.k * self.dt_ns / 1e9:.9g} s)')

    # -- realtime -------------------------------------------------------------------------
    def on_effort_realtime(self, t_ns: int, tau: float) -> None:
        k_msg = t_ns // self.dt_ns
        if self.stamp_free and not (0 < k_msg < self.k and t_ns % self.dt_ns == 0):
            k_msg = self.k  # stamp 0, a wall-clock stamp, ...: the answer to the latest state
        if k_msg == self.k and self.pending is None:
            self.pending = tau
            self.latency = time.monotonic() - self.pub_time
        elif k_msg < self.k:
            # arrived after the plant's next step: late, no longer missing
            self.late += 1
            self.missing -= 1

    def on_tick(self) -> None:
        if self.k >= self.n_steps or self.exit_code is not None:
            return
        if self.pending is not None:
            tau = self.pending
            self.in_a_row = 0
            self.safe = False
        else:
            self.missing += 1
            self.in_a_row += 1
            if self.in_a_row >= self.exp.plant.missed_limit:
                if not self.safe:
                    self.get_logger().warning(
                        f'{self.in_a_row} commands missed in a row: safe action '
                        f'{self.exp.plant.safe_action!r}')
                self.safe = True
            hold = self.applied
            tau = 0.0 if (self.safe and self.exp.plant.safe_action == 'zero') else hold
        # The status of step k (its latency, counters, safe action) goes out after the state
        # of step k+1: the critical path first.
        k, latency = self.k, self.latency
        self.pending = None
        self.latency = math.nan
        self.integrate(tau)
        if self.k >= self.n_steps:
            self.timer.cancel()
            self.publish_status(step=k, latency=latency)
            self.publish_status(done=True)
            self.end_after_done(self.recorder_gone)
            self.get_logger().info(f'done: {self.n_steps} steps, {self.late} late, '
                                   f'{self.missing} missing')
            return
        self.publish_step()
        self.publish_status(step=k, latency=latency)

    def close(self) -> None:
        if self.cpu_latency is not None:
            self.cpu_latency.close()

    # -- status ---------------------------------------------------------------------------
    def publish_status(self, *, done: bool = False, error: bool = False,
                       step: int | None = None, latency: float | None = None) -> None:
        """[step, n_steps, done, late, missing, safe_action, latency (s), error, run], of the
        current step or of ``step`` (realtime: with that step's ``latency``)."""
        cur = self.k if step is None else step
        k = min(cur, max(self.n_steps - 1, 0)) if not done else self.n_steps
        lat = self.latency if latency is None else latency
        status = {'step': float(cur), 'n_steps': float(self.n_steps), 'done': float(done),
                  'late': float(self.late), 'missing': float(self.missing),
                  'safe_action': float(self.safe), 'latency': lat, 'error': float(error),
                  'run': float(self.run_id)}
        values = [status[label] for label in self.status_labels]
        self.status_k, self.status_at = cur, time.monotonic()
        self.status_pub.publish(self.status_layout.encode(k * self.dt_ns, values))


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``plant``."""
    return run_node(PlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
