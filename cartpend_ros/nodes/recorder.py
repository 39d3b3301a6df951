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
what it took in stamp order. An executor would wake for each message, which costs about three
times the CPU per message of a batch drain here; in realtime mode the recorder runs below the
loop's SCHED_FIFO threads and must keep up with what they leave it (docs/faults.md, "Stopping,
signals, and data in flight", has the measurements).

Only the statuses of its own run (``graph.run_id``, the ``run`` label) are recorded and
obeyed: a ``done`` of another run (an orphan's latched status, a forged one) is dropped. Its
progress on ``/recorder/progress`` carries the same identity, ``[recorded, run]``.

When the plant announces ``done``, the recorder waits until every per-step topic holds one
message per step (or a grace period passes), closes the bag, reports the check and exits.
Progress and completeness are per step, not counts (:mod:`~cartpend_ros.nodes.steps`): a step
that never arrived while later ones did is a hole in the middle of the bag; the recorder logs it
when it sees it, names it in the bag's ``custom_data`` (``cartpend_ros.missing_steps``) and in
its final check, which then fails (exit 1).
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
from std_msgs.msg import Int64MultiArray, String

from cartpend_ros.core import topology
from cartpend_ros.core.errors import InputError
from cartpend_ros.core.params import Experiment
from cartpend_ros.nodes.announce import recorded_experiment
from cartpend_ros.nodes.common import GraphNode, RCLError, message_class, run_node
from cartpend_ros.nodes.delivery import RECORDER_SINK
from cartpend_ros.nodes.messages import codec, decode_joint_state, raw_stamp_ns
from cartpend_ros.nodes.steps import StepLedger, describe_holes
from cartpend_ros.thirdparty import ChunkedMcapWriter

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

    def __init__(self, argv: Sequence[str]) -> None:
        super().__init__(topology.RECORDER.name, argv)
        exp = self.exp
        out = self.exp.recorder.output or (
            f'bags/{datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")}-{exp.name}')
        self.path = Path(out)
        if self.path.exists():
            raise InputError(f'recorder.output: {self.path} exists; refusing to overwrite it')
        self.chunk_size = self.exp.recorder.chunk_size
        # The bag is opened once every node has announced what it runs (may_announce).
        self.writer: Any = None
        self.bag: Any = None
        self.recorded_exp: Experiment | None = None
        self.announcers = {p for p in (*self.graph.peers(), topology.TIME_MASTER)
                           if p != self.seat.name}
        recorded = self.graph.recorded()
        self.recorded_topics = recorded
        self.topics = [t.name for t in recorded]
        self.per_step = [t.name for t in self.graph.per_step(self.exp.mode == 'realtime')]
        self.conns: dict[str, Any] = {}
        self.counts = dict.fromkeys(self.topics, 0)
        self.ledgers = {t: StepLedger(exp.dt_ns, self.n_steps) for t in self.per_step}
        self.holes_logged: set[str] = set()
        self.status_layout = codec(topology.PLANT_STATUS)
        assert topology.PLANT_STATUS.layout is not None
        self.done_index = topology.PLANT_STATUS.layout.index('done')
        self.run_index = topology.PLANT_STATUS.layout.index('run')
        self.foreign = 0  # statuses of another run, dropped
        # The data subscriptions live on a node that is never spun (see the module docstring);
        # global --ros-args (remappings) apply to it as to the recorder.
        self.sink = Node(RECORDER_SINK, context=self.context)
        self.subs: list[tuple[str, Any, Any]] = []  # topic, handle, type
        for t in recorded:
            sub = self.subscription(t, _never_called, node=self.sink)
            self.subs.append((t.name, sub.handle, message_class(t.type)))
        self.progress_msg = Int64MultiArray(data=[0, self.run_id])  # [recorded, run]
        self.progress_pub = self.publisher(topology.PROGRESS)
        self.done_at: float | None = None
        self._drained = 0  # messages recorded when on_timer last looked
        self.closed = False
        self.steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.drain_timer = self.create_timer(DRAIN_PERIOD_S, self.drain, clock=self.steady)
        self.timer = self.create_timer(0.05, self.on_timer, clock=self.steady)
        self.start_readiness()

    # -- the record is the run (nodes/announce.py) ------------------------------------------
    def waiting_for(self) -> list[str]:
        return sorted(self.announcers - set(self.announced))

    def may_announce(self) -> bool:
        """Open the bag once every node of ours has announced what it runs (they all agree on
        the shared values: else exit 2, nothing written)."""
        if self.writer is not None:
            return True
        if self.exit_code is not None:
            return False
        if not self.announcers <= set(self.announced):
            self._log_waiting([])
            return False
        self.open_bag(recorded_experiment(self.exp, self.announced, self.graph))
        return True

    def open_bag(self, exp: Experiment) -> None:
        """Open the bag: the experiment that runs (``/experiment``) in a chunk of its own, then
        a connection per recorded topic."""
        from rclpy.serialization import serialize_message
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        from cartpend_ros.experiment import dump_experiment

        self.recorded_exp = exp
        self.path.parent.mkdir(parents=True, exist_ok=True)
        typestore = get_typestore(Stores.ROS2_JAZZY)
        writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.set_custom_data('cartpend_ros.version', package_version())
        writer.set_custom_data('cartpend_ros.git_revision', git_revision())
        writer.set_custom_data('cartpend_ros.seed', str(exp.seed))
        writer.set_custom_data('cartpend_ros.experiment', exp.name)
        writer.set_custom_data('cartpend_ros.n_steps', str(self.n_steps))
        if self.graph.external:  # seats whose nodes announce nothing: not our record of them
            writer.set_custom_data('cartpend_ros.external', ','.join(sorted(self.graph.external)))
        writer.open()
        self.writer = writer
        self.bag = ChunkedMcapWriter(writer, self.chunk_size)
        conn = writer.add_connection(topology.EXPERIMENT.name, topology.EXPERIMENT.type,
                                     typestore=typestore)
        writer.write(conn, 0, serialize_message(String(data=dump_experiment(exp))))
        self.conns = {t.name: writer.add_connection(t.name, t.type, typestore=typestore)
                      for t in self.recorded_topics}
        self.bag.close_chunk()

    def drain(self) -> None:
        """Take every message waiting on the data subscriptions and write them, in stamp order
        (ties in the order of :data:`~cartpend_ros.core.topology.TOPICS`), into the bag."""
        if self.closed or self.writer is None:
            return
        batch: list[tuple[int, int, Any, bytes]] = []
        counts = self.counts
        status = topology.PLANT_STATUS.name
        for i, (topic, handle, msg_type) in enumerate(self.subs):
            conn = self.conns[topic]
            ledger = self.ledgers.get(topic)
            n = 0
            while (got := handle.take_message(msg_type, True)) is not None:
                data = got[0]
                if topic == status:
                    values = decode_joint_state(self.status_layout, data)[1]
                    if self.run_id and values[self.run_index] != float(self.run_id):
                        self.foreign += 1
                        continue
                    if self.done_at is None and values[self.done_index] != 0.0:
                        self.done_at = time.monotonic()
                stamp = raw_stamp_ns(data)
                if ledger is not None and ledger.add(stamp) and topic not in self.holes_logged:
                    self.holes_logged.add(topic)
                    self.get_logger().error(
                        f'{topic}: step {stamp // self.exp.dt_ns} arrived while step '
                        f'{ledger.prefix} never did: a hole in the bag (see the final check)')
                batch.append((stamp, i, conn, data))
                n += 1
            counts[topic] += n
        if not batch:
            return
        batch.sort(key=itemgetter(0, 1))  # stable: a topic's messages keep their order
        write = self.bag.write
        for stamp, _, conn, data in batch:
            write(conn, stamp, data)
        self.publish_progress()

    def publish_progress(self) -> None:
        """Steps fully recorded (the minimum over the per-step topics) and the run identity,
        for the plant."""
        done = min((led.prefix for led in self.ledgers.values()), default=0)
        if done != self.progress_msg.data[0]:
            self.progress_msg.data[0] = done
            try:
                self.progress_pub.publish(self.progress_msg)
            except RCLError:
                if self.context.ok():
                    raise  # after a shutdown (SIGTERM) nobody waits for the progress

    def complete(self) -> bool:
        """Every per-step topic holds every step."""
        return all(led.complete() for led in self.ledgers.values())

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
            if self.foreign:
                self.get_logger().warning(f'{self.foreign} status message(s) of another run '
                                          'dropped')
            bad = {t: self.counts[t] for t in self.per_step
                   if self.counts[t] != self.n_steps or not self.ledgers[t].complete()}
            if bad:
                holes = describe_holes(self.ledgers, self.per_step)
                self.finish(1, f'bag {self.path} incomplete: expected {self.n_steps} messages '
                            f'per step topic, got {bad}'
                            + (f'; missing in the middle: {holes}' if holes else ''))
            else:
                self.finish(0, f'bag {self.path} closed: every topic has one message per step '
                            f'({self.n_steps} steps)')

    def close(self) -> None:
        """Write what is still queued and close the bag (also after a shutdown: SIGTERM); the
        holes found, if any, go into the log and the bag's ``custom_data``."""
        if not self.closed:
            try:
                self.drain()
            finally:
                self.closed = True
                if self.writer is not None:
                    if holes := describe_holes(self.ledgers, self.per_step):
                        self.get_logger().error(f'bag {self.path}: steps missing in the '
                                                f'middle: {holes}')
                        self.writer.set_custom_data('cartpend_ros.missing_steps', holes)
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
