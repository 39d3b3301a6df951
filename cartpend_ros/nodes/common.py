"""What the nodes share: experiment loading, QoS, endpoints, the readiness handshake, shutdown.

Readiness (interfaces.md, lockstep protocol): no step may be published before every
publisher and subscription of the graph has matched its peers, the recorder's included. Each
node creates its endpoints from the graph's declaration (:mod:`cartpend_ros.core.topology`),
which also says how many peers each must see for the nodes present; once they have matched it
announces its name and the values it runs on ``/graph/ready`` (transient-local; see
:mod:`cartpend_ros.nodes.announce`). The plant starts step 0 once it has heard every peer.

Runtime parameters that are not part of the experiment: ``graph.attacker`` (bool, default true;
false when the controller publishes ``/effort`` itself) and ``graph.recorder`` (bool, default
true), ``graph.detector`` (bool, default the experiment's ``attack_detector.enabled`` when no
seat is external: the attack detector is in the graph), ``graph.name`` (the experiment's name,
for the bag's metadata), ``graph.supervised`` (bool, default false; true when the graph
script follows ``/plant/status``, which the plant then waits for as well), ``graph.run_id``
(int, default 0: none; the run's identity, stamped into ``/plant/status`` and
``/graph/ready``: a node acts only on control messages of its own run)
and ``graph.supervisor_pid`` (int, default 0: none; the node ends when that process, its
parent, is gone: ``PR_SET_PDEATHSIG`` at start and a check of the parent on a timer);
``graph.external`` (string, default '': the seats taken by outside nodes, comma-separated, e.g.
``ismc_controller``; see ``topology.Graph``), ``graph.keep_spinning`` (bool, default false:
a node without a supervisor ends by itself after the run).

The supervisor gives its runtime parameters in a parameters file of their own whose first line
is :data:`RUNTIME_HEADER` (paths and names reach rcl quoted, never as ``-p name:=value``); such
a file is not an experiment and is not validated as one.
"""

from __future__ import annotations

import contextlib
import gc
import importlib
import os
import sys
import time
from collections.abc import Callable, Sequence
from functools import cache
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import String

from cartpend_ros.core import topology
from cartpend_ros.core.errors import CartpendError, InputError
from cartpend_ros.core.params import Experiment
from cartpend_ros.core.topology import Graph, Qos, Topic
from cartpend_ros.nodes.announce import (
    REFUSAL,
    Announcement,
    announcement,
    disagreement_error,
    missing_nodes,
    parse_announcement,
    waiting_text,
)
from cartpend_ros.nodes.delivery import deliver
from cartpend_ros.nodes.realtime import tune_threads
from cartpend_ros.nodes.startup import Interruptible, init_quietly, rcl_reason

RCLError = rclpy_implementation.RCLError

SUPERVISOR_PID = 'graph.supervisor_pid'
RUN_ID = 'graph.run_id'
EXTERNAL = 'graph.external'
KEEP_SPINNING = 'graph.keep_spinning'
DETECTOR = 'graph.detector'
RUNTIME_PARAMETERS = ('use_sim_time', 'graph.attacker', 'graph.recorder', 'graph.name',
                      'graph.supervised', RUN_ID, SUPERVISOR_PID, EXTERNAL, KEEP_SPINNING,
                      DETECTOR)
RUNTIME_HEADER = '# cartpend_ros: runtime parameters of a graph run (not an experiment)'
PARENT_CHECK_S = 0.5  # how often a supervised node checks that its supervisor still lives
# Lockstep flow control: wall s without /recorder/progress while the plant is held back.
RECORDER_SILENT_MIN_S = 30.0
# A node started by hand, after done: the plant lingers this long without a recorder (its last
# messages are delivered), and waits at most END_WAIT_S for the recorder to close the bag.
LINGER_S = 1.0
END_WAIT_S = 60.0
END_CHECK_S = 0.1
# A node that refuses to start (nodes/announce.py) stays until every node of ours has matched
# its refusal, plus a grace for the delivery, at most REFUSAL_WAIT_S.
REFUSAL_GRACE_S = 0.5
REFUSAL_WAIT_S = 30.0


def longest_plant_silence_s(exp: Experiment) -> float:
    """The longest a working plant stays without publishing /plant/status: waiting for a
    lagging recorder (lockstep), or for /effort until its watchdog reports."""
    effort_timeout = exp.plant.effort_timeout
    return max(RECORDER_SILENT_MIN_S, 5.0 * effort_timeout) + effort_timeout


@cache
def ros_qos(q: Qos) -> QoSProfile:
    """rclpy's profile for a declared QoS."""
    history = HistoryPolicy.KEEP_ALL if q.history == 'keep_all' else HistoryPolicy.KEEP_LAST
    durability = (DurabilityPolicy.TRANSIENT_LOCAL if q.durability == 'transient_local'
                  else DurabilityPolicy.VOLATILE)
    reliability = ReliabilityPolicy.RELIABLE if q.reliable else ReliabilityPolicy.BEST_EFFORT
    if history == HistoryPolicy.KEEP_ALL:
        return QoSProfile(reliability=reliability, history=history, durability=durability)
    return QoSProfile(reliability=reliability, history=history, depth=q.depth,
                      durability=durability)


def _qos_of(topic: Topic) -> QoSProfile:
    if topic.qos is None:
        msg = f'{topic.name} is written into the bag, not published'
        raise ValueError(msg)
    return ros_qos(topic.qos)


@cache
def message_class(type_name: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name``."""
    pkg, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def params_files(argv: Sequence[str]) -> list[str]:
    """Paths given with ``--params-file`` in the ``--ros-args`` sections, in order."""
    from cartpend_ros.experiment import ros_arguments

    return [v for o, v in ros_arguments(argv) if o == '--params-file']


def is_runtime_file(path: str) -> bool:
    """Whether ``path`` is a supervisor's runtime parameters file (:data:`RUNTIME_HEADER`)."""
    try:
        with open(path, encoding='utf-8', errors='replace') as f:
            return f.readline().rstrip('\n') == RUNTIME_HEADER
    except OSError:
        return False


def experiment_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` paths that are experiments (not runtime parameters)."""
    return [p for p in params_files(argv) if not is_runtime_file(p)]


def runtime_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` paths that are a supervisor's runtime parameters."""
    return [p for p in params_files(argv) if is_runtime_file(p)]


def supervisor_pid(argv: Sequence[str]) -> int:
    """``graph.supervisor_pid`` from the command line (``-p graph.supervisor_pid:=N``), 0 if
    absent: read before ``rclpy.init``, to die with the supervisor from the start."""
    prefix = f'{SUPERVISOR_PID}:='
    for a in argv:
        if a.startswith(prefix):
            with contextlib.suppress(ValueError):
                return int(a[len(prefix):])
    return 0


def die_with_parent(pid: int) -> bool:
    """Have the kernel send SIGTERM to this process when its parent dies (Linux
    ``PR_SET_PDEATHSIG``); whether the parent is still ``pid`` (it may have died before)."""
    import ctypes
    import signal

    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # 1: PR_SET_PDEATHSIG
    return os.getppid() == pid


def external_seats(value: str) -> list[str]:
    """The seats named in ``graph.external`` (comma-separated node names; '' for none)."""
    return [s.strip() for s in value.split(',') if s.strip()]


def ready_token(name: str, run_id: int) -> str:
    """What node ``name`` announces on /graph/ready: its name, and its run's identity."""
    return f'{name} {run_id}' if run_id else name


class GraphNode(Node):  # type: ignore[misc]  # rclpy is untyped here (mypy.ini)
    """Base of the nodes: validated experiment, declared endpoints, readiness, exit code."""

    def __init__(self, node_name: str, argv: Sequence[str]) -> None:
        super().__init__(node_name, allow_undeclared_parameters=True,
                         automatically_declare_parameters_from_overrides=True)
        self.seat = topology.node(node_name)
        self.exit_code: int | None = None
        self.done = Future()
        self.run_id = int(self._runtime(RUN_ID, 0))
        self.supervisor_pid = int(self._runtime(SUPERVISOR_PID, 0))
        self.keep_spinning = bool(self._runtime(KEEP_SPINNING, False))
        self.states_heard = 0  # /joint_states samples taken (ends a node started by hand)
        self.exp = self._load_experiment(node_name, argv)
        outside = external_seats(str(self._runtime(EXTERNAL, '')))
        detector = self._runtime(DETECTOR, None)
        self.graph = Graph.of(attacker=bool(self._runtime('graph.attacker', True)),
                              recorder=bool(self._runtime('graph.recorder', True)),
                              supervised=bool(self._runtime('graph.supervised', False)),
                              external=outside,
                              detector=(self.exp.attack_detector.enabled and not outside)
                              if detector is None else bool(detector),
                              sensing=self.exp.fdi_attacker.sensor_attack.type != 'none')
        self.n_steps = self.exp.n_steps()
        self._ready_checks: list[tuple[str, Callable[[], int], int]] = []
        self._ready_pub = self.create_publisher(String, topology.READY.name,
                                                ros_qos(topology.READY.qos))
        # what the other nodes of this run announce they run (nodes/announce.py)
        self.heard_tokens: set[str] = set()
        self.announced: dict[str, Announcement] = {}
        self.refused = False  # disagreed with another node: ends with exit 2, never starts
        self._announce_sub = self.subscription(topology.READY, self._on_announcement, raw=False)
        self._ready_timer: Any = None
        self._states_sub: Any = None
        self._end_timer: Any = None
        self._ready_sent = False
        self._waiting_logged = 0
        self._sched_logged = False
        if self.supervisor_pid:
            from rclpy.clock import Clock, ClockType

            self._parent_timer = self.create_timer(PARENT_CHECK_S, self._check_parent,
                                                   clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _check_parent(self) -> None:
        """End the node (exit 1) once its supervisor is gone (it was re-parented)."""
        if os.getppid() != self.supervisor_pid and self.exit_code is None:
            self.finish(1, f'the supervisor (PID {self.supervisor_pid}) is gone; stopping')

    # -- endpoints --------------------------------------------------------------------------
    def publisher(self, topic: Topic) -> Any:
        """A publisher on a declared topic (its type and QoS), with its readiness check."""
        pub = self.create_publisher(message_class(topic.type), topic.name, _qos_of(topic))
        self.expect_subscribers(pub, self.graph.expected_subscribers(pub.topic_name))
        return pub

    def subscription(self, topic: Topic, callback: Callable[[Any], None], *, raw: bool = True,
                     node: Any = None) -> Any:
        """A subscription to a declared topic (raw CDR bytes unless ``raw=False``), with its
        readiness check; on ``node`` instead of this node if given."""
        owner = self if node is None else node
        # counted only where it is used (a node started by hand ends by it): no extra call
        # per message on the 1 kHz path of a supervised run
        if topic is topology.JOINT_STATES and node is None and self.ends_by_itself():
            inner = callback

            def callback(msg: Any) -> None:
                self.states_heard += 1
                inner(msg)

        sub = owner.create_subscription(message_class(topic.type), topic.name, callback,
                                        _qos_of(topic), raw=raw)
        if topic is topology.JOINT_STATES and node is None:
            self._states_sub = sub
        self.expect_publisher(sub, self.graph.expected_publishers(sub.topic_name))
        return sub

    def mark_state_subscription(self, sub: Any) -> None:
        """``sub`` (on a helper node that counts :attr:`states_heard` itself) is this node's
        ``/joint_states``: a node started by hand ends when the plant leaves it."""
        self._states_sub = sub

    # -- scheduling -----------------------------------------------------------------------
    def tune_process(self) -> None:
        """Before stepping: freeze what start-up allocated out of the garbage collector's
        way (shorter collections), and in realtime mode set the scheduling of every thread."""
        gc.collect()
        gc.freeze()
        if self.exp.mode != 'realtime':
            return
        first = not self._sched_logged
        self._sched_logged = True
        level, line = tune_threads(self.seat.realtime == 'background', self.exp.rt_priority)
        if first and line:
            getattr(self.get_logger(), level)(line)

    # -- experiment ---------------------------------------------------------------------
    def _runtime(self, name: str, default: Any) -> Any:
        if self.has_parameter(name):
            return self.get_parameter(name).value
        return default

    def _load_experiment(self, node_name: str, argv: Sequence[str]) -> Experiment:
        """The experiment this node runs: its parameters files in order, then its ``-p`` values
        on top, each checked like a value in a file (:func:`experiment_from_ros_args`)."""
        from cartpend_ros.experiment import experiment_from_ros_args

        name = self._runtime('graph.name', None)
        return experiment_from_ros_args(node_name, argv, runtime_files=runtime_files(argv),
                                        runtime=RUNTIME_PARAMETERS,
                                        name=None if name is None else str(name))

    # -- readiness ------------------------------------------------------------------------
    def expect_subscribers(self, pub: Any, count: int) -> None:
        """Before readiness, ``pub`` must see at least ``count`` subscriptions."""
        if count > 0:
            self._ready_checks.append((f'{pub.topic_name} subscribers', pub.get_subscription_count,
                                       count))

    def expect_publisher(self, sub: Any, count: int = 1) -> None:
        """Before readiness, ``sub`` must see at least ``count`` publishers."""
        if count > 0:
            self._ready_checks.append((f'{sub.topic_name} publishers', sub.get_publisher_count,
                                       count))

    def start_readiness(self) -> None:
        """Poll the endpoint checks (20 ms timer) and announce readiness once they hold."""
        self._ready_timer = self.create_timer(0.02, self._check_ready)
        self.get_logger().info(f'{self.exp.name}: {self.n_steps} steps of '
                               f'{self.exp.dt_ns} ns ({self.exp.mode}); waiting for peers')

    def missing_endpoints(self) -> list[str]:
        """Checks that do not hold yet, e.g. ``'/effort subscribers 1/2'``."""
        return [f'{what} {f()}/{n}' for what, f, n in self._ready_checks if f() < n]

    def waiting_for(self) -> list[str]:
        """Peers whose readiness the node still waits for once its endpoints have matched."""
        return []

    def _log_waiting(self, missing: list[str]) -> None:
        self._waiting_logged += 1
        if self._waiting_logged % 250 != 0:  # every 5 s
            return
        try:
            nodes = (missing_nodes(self, self.graph, self._ready_checks) if missing
                     else self.waiting_for())
        except RCLError:
            nodes = []
        self.get_logger().info(f'waiting for peers: {waiting_text(missing, nodes)}')

    def _check_ready(self) -> None:
        if not self.context.ok():  # shut down (SIGINT) while waiting: the counts are gone
            return
        try:
            missing = self.missing_endpoints()
        except RCLError:
            if self.context.ok():
                raise
            return
        if missing:
            self._log_waiting(missing)
            return
        if self.refused:
            return
        if not self._ready_sent:
            if not self.may_announce():
                return
            self._ready_sent = True
            token = ready_token(self.get_name(), self.run_id)
            self._ready_pub.publish(String(data=announcement(token, self.seat.name, self.exp)))
        if not self.peers_ready():
            self._log_waiting([])
            return
        self._ready_timer.cancel()
        self.on_ready()
        self.tune_process()  # again: discovery and on_ready have started more threads
        if self.ends_by_itself() and self._states_sub is not None:
            self._end_timer = self.create_timer(END_CHECK_S, self._end_when_plant_left,
                                                clock=self._steady())

    def _on_announcement(self, msg: String) -> None:
        """A node's readiness and the values it runs: stop (exit 2) before step 0 if its
        shared values differ from this node's. Announcements of another run are ignored."""
        token, values = parse_announcement(msg.data)
        refusal = token.startswith(REFUSAL)
        name, _, run = token.removeprefix(REFUSAL).partition(' ')
        if run != (str(self.run_id) if self.run_id else ''):
            return
        if not refusal:
            self.heard_tokens.add(token)
        if values is None or name == self.seat.name:
            return
        self.announced[name] = values
        error = disagreement_error(self.seat.name, self.exp, {name: values})
        if error and self.exit_code is None and not self.refused:
            self.on_disagreement(error)

    def on_disagreement(self, error: str) -> None:
        """Another node runs different shared values: say so to every node (a refusal with this
        node's values, transient-local) and end with exit 2, before step 0 — once every node of
        ours has matched the refusal (a node that starts later still hears it), at the latest
        after :data:`REFUSAL_WAIT_S`."""
        if self.refused:
            return
        self.refused = True
        self.get_logger().error(error)
        token = ready_token(self.get_name(), self.run_id)
        self._ready_pub.publish(String(data=announcement(token, self.seat.name, self.exp,
                                                         refusal=True)))
        peers = {n for n in topology.READY.subscribers
                 if self.graph.ours(n) and n != self.seat.name}
        t0 = time.monotonic()
        matched: list[float] = []
        seen: set[str] = set()  # ever seen: a peer that matched and has left counts

        def check() -> None:
            now = time.monotonic()
            if not matched:
                with contextlib.suppress(RCLError):
                    seen.update(i.node_name for i in
                                self.get_subscriptions_info_by_topic(topology.READY.name))
                if peers <= seen:
                    matched.append(now)
            if (matched and now - matched[0] >= REFUSAL_GRACE_S) or now - t0 >= REFUSAL_WAIT_S:
                self.finish(2)

        self._end_timer = self.create_timer(END_CHECK_S, check, clock=self._steady())

    def may_announce(self) -> bool:
        """Whether the node may announce its readiness once its endpoints have matched (the
        recorder first opens its bag, from the other nodes' announcements)."""
        return True

    def peers_ready(self) -> bool:
        """Whether the node may start (the plant also waits for the other nodes)."""
        return True

    def on_ready(self) -> None:
        """Called once, when every endpoint has matched."""

    # -- ending by itself (started by hand) --------------------------------------------------
    def ends_by_itself(self) -> bool:
        """Whether the node ends once the run is over: started by hand (no supervisor, which
        stops the nodes itself) and not told ``-p graph.keep_spinning:=true``."""
        return not self.graph.has(topology.SUPERVISOR.name) and not self.keep_spinning

    @staticmethod
    def _steady() -> Any:
        from rclpy.clock import Clock, ClockType

        return Clock(clock_type=ClockType.STEADY_TIME)

    def _end_when_plant_left(self) -> None:
        """A node downstream of the plant: end once the plant has left the graph; exit 0 if
        every step reached this node, else 1."""
        if (self.exit_code is not None or self.refused
                or self._states_sub.get_publisher_count() > 0):
            return  # a refusing node ends with exit 2 by itself
        keep = ' (-p graph.keep_spinning:=true keeps a node spinning)'
        if self.states_heard >= self.n_steps:
            self.finish(0, f'the plant has finished ({self.states_heard} steps); ending{keep}')
        else:
            self.finish(1, f'the plant left after {self.states_heard} of {self.n_steps} steps')

    def end_after_done(self, recorder_gone: Callable[[], bool]) -> None:
        """The plant, after ``done``: end (exit 0) once the recorder has closed its bag and
        left (``recorder_gone``), or after :data:`LINGER_S` without a recorder; at the latest
        after :data:`END_WAIT_S`."""
        if not self.ends_by_itself():
            return
        t0 = time.monotonic()
        has_recorder = self.graph.has(topology.RECORDER.name)

        def check() -> None:
            waited = time.monotonic() - t0
            if self.exit_code is not None:
                return
            if has_recorder and recorder_gone():
                self.finish(0, 'done; the recorder has closed the bag: ending')
            elif not has_recorder and waited >= LINGER_S:
                self.finish(0, 'done: ending')
            elif waited >= END_WAIT_S:
                self.finish(0, f'done; the recorder has not left after {END_WAIT_S:.0f} s: '
                            'ending')

        self._end_timer = self.create_timer(END_CHECK_S, check, clock=self._steady())

    # -- ending ---------------------------------------------------------------------------
    def request_stop(self, signum: int) -> None:
        """SIGINT or SIGTERM once the node is built: end the spin (exit 0 unless the node has
        failed already); the context stays valid for what comes after the spin
        (:func:`~cartpend_ros.nodes.delivery.deliver`)."""
        if not self.done.done():
            self.done.set_result(self.exit_code)

    def close(self) -> None:
        """Release what the node holds (the recorder closes its bag) before destruction."""

    def finish(self, code: int, message: str = '') -> None:
        """End spinning with an exit code (0 done, 1 failure)."""
        if message:
            (self.get_logger().error if code else self.get_logger().info)(message)
        if self.exit_code is None:
            self.exit_code = code
            self.done.set_result(code)


def run_node(factory: Callable[[Sequence[str]], GraphNode], args: Sequence[str] | None = None
             ) -> int:
    """The Jazzy node main: init, build, spin until done, destroy, try_shutdown.

    Bad configuration exits 2 with one ``error:`` line; a node that fails (non-finite values,
    a silent peer, its supervisor gone) exits 1; Ctrl-C and external shutdown exit 0 after a
    clean teardown, also while the node is being built or waits for its peers.
    """
    from rclpy.experimental import EventsExecutor

    argv = list(sys.argv if args is None else args)
    parent = supervisor_pid(argv)
    if parent and not die_with_parent(parent):
        print(f'error: the supervisor (PID {parent}) is gone; not starting', file=sys.stderr)
        return 1
    # The project's loader first: rcl's own parser would end a bad file with a traceback.
    try:
        from cartpend_ros.experiment import experiment_file_values

        for path in experiment_files(argv):
            experiment_file_values(path)
    except InputError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    try:
        init_quietly(argv)
    except RCLError as exc:  # malformed --ros-args (a rule, a -p value rcl cannot parse)
        print(f"error: bad ROS arguments {' '.join(argv[1:])!r}: {rcl_reason(exc)}",
              file=sys.stderr)
        return 2
    node: GraphNode | None = None
    code = 0
    building = Interruptible()
    try:
        try:
            from cartpend_ros.core import compile_notice

            if notice := compile_notice():
                print(notice, file=sys.stderr, flush=True)
            with building:
                node = factory(argv)
                building.then = node.request_stop  # SIGINT/SIGTERM from now on
        except InputError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 2
        except CartpendError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 1
        except Exception:
            if building.signum:  # interrupted: whatever the interruption broke
                return 0
            raise
        executor = EventsExecutor()
        executor.add_node(node)
        node.tune_process()
        # spin_once in a loop, not spin_until_future_complete: this EventsExecutor never
        # returns from the latter on SIGINT/SIGTERM (measured), and the loop lets Python's
        # signal handling run between events.
        while not node.done.done() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        code = node.exit_code or 0
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
        if node is not None and node.exit_code:
            code = node.exit_code
    except RCLError as exc:
        if not rclpy.ok():  # shut down (a signal) in the middle of a call: a clean stop
            code = node.exit_code or 0 if node is not None else 0
        else:
            # A publish that failed: with keep-all reliable QoS, Fast DDS gives up after its
            # max_blocking_time when a subscriber (the recorder) is max_samples (5000) behind.
            text = ' '.join(str(exc).split())
            hint = (' (a subscriber, probably the recorder, fell too far behind)'
                    if 'publish' in text else '')
            print(f"error: {node.get_name() if node else 'node'}: {text}{hint}",
                  file=sys.stderr)
            code = 1
    finally:
        if node is not None:
            try:
                deliver(node)
            finally:
                node.close()
                node.destroy_node()
        rclpy.try_shutdown()
    return code
