"""``recorder``: every topic of the graph into a rosbag2 bag (version 9, MCAP storage).

Subscriptions are raw (serialized CDR), written unchanged with ``rosbags``; each message's log
time is its simulation stamp (read from the CDR header without deserializing). The resolved
experiment (YAML) is the first message, on ``/experiment``, in a chunk of its own, and the
package version, git revision and seed go into the bag's metadata. Chunks are closed every
``recorder.chunk_size`` bytes and flushed to disk, so a crash loses at most the last chunk
(``rosbags`` writes ``metadata.yaml`` and the MCAP summary only at close; ``cartpend analyze``
salvages a bag without them).

The data subscriptions belong to a helper node, ``recorder_sink``, that no executor spins: a
timer of the recorder drains them every ``DRAIN_PERIOD_S`` (rclpy's ``take_message``) and writes
what it took in stamp order. An executor would wake for each message; on this kind of machine
that cost about 31 µs of CPU per message against 11 µs when drained in batches (measured with
8 topics at 1 kHz), and in realtime mode the recorder, below the loop's SCHED_FIFO threads,
fell behind until the plant's reliable publishers gave up (a 10-minute soak failed at 560 s).

When the plant announces ``done``, the recorder waits until every per-step topic holds one
message per step (or a grace period passes), closes the bag, reports the check and exits.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from operator import itemgetter
from pathlib import Path
from typing import Any

from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Int64

from cartpend_ros.core.errors import InputError
from cartpend_ros.nodes.common import DATA_QOS, LATCHED_QOS, STATUS_QOS, GraphNode, run_node
from cartpend_ros.nodes.messages import (
    EXPERIMENT_TOPIC,
    PER_STEP_TOPICS,
    PROGRESS_TOPIC,
    STATUS_LABELS,
    TOPICS,
    FixedJointState,
    decode_joint_state,
    raw_stamp_ns,
)

DRAIN_PERIOD_S = 0.01  # the data subscriptions are drained this often (steady clock)
GRACE_S = 10.0  # after done: wall time without a new message before the bag is closed


def git_revision() -> str:
    """Git revision of the package source, or 'unknown'."""
    try:
        out = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5, check=False)
        return out.stdout.strip() or 'unknown'
    except (OSError, subprocess.SubprocessError):
        return 'unknown'


def package_version() -> str:
    """Installed version of cartpend_ros."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version('cartpend_ros')
    except PackageNotFoundError:
        return 'unknown'


class RecorderNode(GraphNode):
    """Recorder node (see module docstring)."""

    realtime_role = 'background'

    def __init__(self, argv: Sequence[str]) -> None:
        super().__init__('recorder', argv)
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        from cartpend_ros.experiment import dump_experiment

        exp = self.file_experiment or self.exp
        out = self.exp.recorder.output or (
            f'bags/{datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")}-{exp.name}')
        self.path = Path(out)
        if self.path.exists():
            raise InputError(f'recorder.output: {self.path} exists; refusing to overwrite it')
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.chunk_size = self.exp.recorder.chunk_size
        typestore = get_typestore(Stores.ROS2_JAZZY)
        self.writer: Any = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.set_custom_data('cartpend_ros.version', package_version())
        self.writer.set_custom_data('cartpend_ros.git_revision', git_revision())
        self.writer.set_custom_data('cartpend_ros.seed', str(exp.seed))
        self.writer.set_custom_data('cartpend_ros.experiment', exp.name)
        self.writer.set_custom_data('cartpend_ros.n_steps', str(self.n_steps))
        self.writer.open()
        self.storage: Any = self.writer.storage  # rosbags' McapWriter (chunk control)
        self.topics = [t for t in TOPICS
                       if self.with_attacker or t not in ('/effort_cmd', '/attack/signal')]
        conn = self.writer.add_connection(EXPERIMENT_TOPIC, 'std_msgs/msg/String',
                                          typestore=typestore)
        from rclpy.serialization import serialize_message
        from std_msgs.msg import String

        self.writer.write(conn, 0, serialize_message(String(data=dump_experiment(exp))))
        self.conns = {t: self.writer.add_connection(t, TOPICS[t], typestore=typestore)
                      for t in self.topics}
        self._flush_chunk()
        self.counts = dict.fromkeys(self.topics, 0)
        self.status_layout = FixedJointState(STATUS_LABELS, len(STATUS_LABELS))
        # The data subscriptions live on a node that is never spun (see the module docstring);
        # global --ros-args (remappings) apply to it as to the recorder.
        self.sink = Node('recorder_sink', context=self.context)
        self.subs: list[tuple[str, Any, Any, Any]] = []  # topic, handle, type, connection
        for t in self.topics:
            msg_type = Clock if t == '/clock' else JointState
            qos = STATUS_QOS if t == '/plant/status' else DATA_QOS
            sub = self.sink.create_subscription(msg_type, t, _never_called, qos, raw=True)
            self.subs.append((t, sub.handle, msg_type, self.conns[t]))
            if t != '/plant/status':
                self.expect_publisher(sub)
        self.progress_msg = Int64()
        self.progress_pub = self.create_publisher(Int64, PROGRESS_TOPIC, LATCHED_QOS)
        self.done_at: float | None = None
        self._drained = 0  # messages recorded when on_timer last looked
        self.closed = False
        self.steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.drain_timer = self.create_timer(DRAIN_PERIOD_S, self.drain, clock=self.steady)
        self.timer = self.create_timer(0.05, self.on_timer, clock=self.steady)
        self.start_readiness()

    def drain(self) -> None:
        """Take every message waiting on the data subscriptions and write them, in stamp order
        (ties in the order of :data:`TOPICS`), into the bag."""
        if self.closed:
            return
        batch: list[tuple[int, int, Any, bytes]] = []
        counts = self.counts
        for i, (topic, handle, msg_type, conn) in enumerate(self.subs):
            n = 0
            while (got := handle.take_message(msg_type, True)) is not None:
                data = got[0]
                batch.append((raw_stamp_ns(data), i, conn, data))
                n += 1
                if topic == '/plant/status' and self.done_at is None and self._status_done(data):
                    self.done_at = time.monotonic()
            counts[topic] += n
        if not batch:
            return
        batch.sort(key=itemgetter(0, 1))  # stable: a topic's messages keep their order
        write = self.writer.write
        chunk = self.storage.chunk
        for stamp, _, conn, data in batch:
            write(conn, stamp, data)
            if chunk.bio.tell() >= self.chunk_size:
                self._flush_chunk()
                chunk = self.storage.chunk
        self.publish_progress()

    def publish_progress(self) -> None:
        """Steps fully recorded (the minimum over the per-step topics), for the plant."""
        done = min((self.counts[t] for t in PER_STEP_TOPICS if t in self.counts), default=0)
        if done != self.progress_msg.data:
            self.progress_msg.data = done
            self.progress_pub.publish(self.progress_msg)

    def _flush_chunk(self) -> None:
        if self.storage.chunk.bio.tell():
            self.storage.close_chunk()
        self.storage.bio.flush()

    def complete(self) -> bool:
        """Every per-step topic holds one message per step."""
        return all(self.counts[t] >= self.n_steps for t in PER_STEP_TOPICS if t in self.counts)

    def _status_done(self, data: bytes) -> bool:
        return bool(decode_joint_state(self.status_layout, data)[1][2] != 0.0)

    def on_timer(self) -> None:
        # drain() publishes the progress after every batch (the minimum over all per-step
        # topics, so a plant held back still sees the other topics catching up).
        if self.done_at is None or self.closed:
            return
        # The grace period runs from the last message, not from done: a recorder that lags
        # behind the loop is still draining when the plant announces done.
        total = sum(self.counts.values())
        now = time.monotonic()
        if total != self._drained:
            self._drained, self.done_at = total, now
        if self.complete() or now - self.done_at > GRACE_S:
            self.close()
            bad = {t: self.counts[t] for t in PER_STEP_TOPICS
                   if t in self.counts and self.counts[t] != self.n_steps}
            if bad:
                self.finish(1, f'bag {self.path} incomplete: expected {self.n_steps} messages '
                            f'per step topic, got {bad}')
            else:
                self.finish(0, f'bag {self.path} closed: every topic has one message per step '
                            f'({self.n_steps} steps)')

    def close(self) -> None:
        if not self.closed:
            self.drain()
            self.closed = True
            self.writer.close()

    def destroy_node(self) -> None:
        self.sink.destroy_node()
        super().destroy_node()


def _never_called(_: bytes) -> None:  # the sink node is not spun; drain() takes its messages
    raise AssertionError('recorder_sink is drained, not spun')


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``recorder``."""
    return run_node(RecorderNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
