"""What the nodes share: experiment loading, QoS, endpoints, the readiness handshake, shutdown.

Readiness (interfaces.md, lockstep protocol): no step may be published before every
publisher and subscription of the graph has matched its peers, the recorder's included. Each
node creates its endpoints from the graph's declaration (:mod:`cartpend_ros.core.topology`),
which also says how many peers each must see for the nodes present; once they have matched it
announces its name on ``/graph/ready`` (transient-local, so a late plant still hears it). The
plant, the time master, starts step 0 once it has heard every peer and its own endpoints have
matched.

Runtime parameters that are not part of the experiment: ``graph.attacker`` (bool, default true;
false when the controller publishes ``/effort`` itself) and ``graph.recorder`` (bool, default
true), ``graph.name`` (the experiment's name, for the bag's metadata), ``graph.supervised``
(bool, default false; true when the graph script follows ``/plant/status``, which the plant
then waits for as well), ``graph.run_id`` (int, default 0: none; the run's identity, stamped
into ``/plant/status`` and ``/graph/ready``: a node acts only on control messages of its own run)
and ``graph.supervisor_pid`` (int, default 0: none; the node ends when that process, its
parent, is gone: ``PR_SET_PDEATHSIG`` at start and a check of the parent on a timer).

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
from collections.abc import Callable, Sequence
from dataclasses import replace
from functools import cache
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions, install_signal_handlers
from rclpy.task import Future
from std_msgs.msg import String

from cartpend_ros.core import topology
from cartpend_ros.core.errors import CartpendError, InputError
from cartpend_ros.core.params import Experiment
from cartpend_ros.core.topology import Graph, Qos, Topic

RCLError = rclpy_implementation.RCLError

SUPERVISOR_PID = 'graph.supervisor_pid'
RUN_ID = 'graph.run_id'
RUNTIME_PARAMETERS = ('use_sim_time', 'graph.attacker', 'graph.recorder', 'graph.name',
                      'graph.supervised', RUN_ID, SUPERVISOR_PID)
RUNTIME_HEADER = '# cartpend_ros: runtime parameters of a graph run (not an experiment)'
PARENT_CHECK_S = 0.5  # how often a supervised node checks that its supervisor still lives
# Lockstep flow control: wall s without /recorder/progress while the plant is held back.
RECORDER_SILENT_MIN_S = 30.0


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
    """Paths given with ``--params-file`` among the ROS arguments."""
    out = []
    for i, a in enumerate(argv):
        if a == '--params-file' and i + 1 < len(argv):
            out.append(argv[i + 1])
    return out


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


def ready_token(name: str, run_id: int) -> str:
    """What node ``name`` announces on /graph/ready: its name, and its run's identity."""
    return f'{name} {run_id}' if run_id else name


def _parameter_value(v: Any) -> Any:
    """A parameter's value as the loader takes it (arrays as lists)."""
    if isinstance(v, (str, bool, int, float)):
        return v
    return list(v)


def process_threads() -> list[int]:
    """Thread ids of this process (Linux: /proc/self/task)."""
    try:
        return [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        return [0]


def set_realtime_priority(priority: int) -> str:
    """Put every thread of this process (the executor's and the DDS threads) under SCHED_FIFO
    at ``priority``; '' on success, else why not (the caller warns and runs on).

    Linux scheduling policy is per thread and threads inherit it when they are created, so the
    threads that exist are set one by one; call again after threads have been started.
    """
    if not hasattr(os, 'sched_setscheduler'):
        return 'this platform has no sched_setscheduler'
    param = os.sched_param(priority)
    for tid in process_threads():
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except OSError as exc:
            return (f'SCHED_FIFO {priority} refused ({exc.strerror}); needs root or '
                    'CAP_SYS_NICE (e.g. an rtprio limit in /etc/security/limits.conf)')
    return ''


class CpuLatencyRequest:
    """A PM QoS request for at most ``us`` microseconds of CPU wake-up latency, held while the
    object is open (the kernel drops it when /dev/cpu_dma_latency is closed).

    With 0 the idle CPUs poll instead of halting. On a virtual machine a halted vCPU costs a
    trip through the hypervisor to wake up; measured here on a realtime 1 kHz run: 98.5 % of
    the periods on time without the request, 99.5 % with it. The price is idle CPUs that spin.
    """

    PATH = '/dev/cpu_dma_latency'

    def __init__(self, us: int) -> None:
        self.fd: int | None = None
        self.error = ''
        try:
            self.fd = os.open(self.PATH, os.O_WRONLY)
            os.write(self.fd, int(us).to_bytes(4, sys.byteorder, signed=True))
        except OSError as exc:
            self.error = f'{self.PATH}: {exc.strerror}'
            self.close()

    def close(self) -> None:
        if self.fd is not None:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = None


def set_background(niceness: int) -> None:
    """Lower the priority of every thread of this process to ``niceness`` (nice is per thread
    on Linux)."""
    for tid in process_threads():
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) < niceness:
                os.setpriority(os.PRIO_PROCESS, tid, niceness)
        except OSError:
            continue


class GraphNode(Node):  # type: ignore[misc]  # rclpy is untyped here (mypy.ini)
    """Base of the nodes: validated experiment, declared endpoints, readiness, exit code."""

    BACKGROUND_NICE = 10  # realtime mode: the niceness of 'background' seats (the recorder)

    def __init__(self, node_name: str, argv: Sequence[str]) -> None:
        super().__init__(node_name, allow_undeclared_parameters=True,
                         automatically_declare_parameters_from_overrides=True)
        self.seat = topology.node(node_name)
        self.exit_code: int | None = None
        self.done = Future()
        self.run_id = int(self._runtime(RUN_ID, 0))
        self.supervisor_pid = int(self._runtime(SUPERVISOR_PID, 0))
        self.graph = Graph.of(attacker=bool(self._runtime('graph.attacker', True)),
                              recorder=bool(self._runtime('graph.recorder', True)),
                              supervised=bool(self._runtime('graph.supervised', False)))
        self.exp, self.file_experiment = self._load_experiment(node_name, argv)
        self.n_steps = self.exp.n_steps()
        self._ready_checks: list[tuple[str, Callable[[], int], int]] = []
        self._ready_pub = self.create_publisher(String, topology.READY.name,
                                                ros_qos(topology.READY.qos))
        self._ready_timer: Any = None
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
        sub = owner.create_subscription(message_class(topic.type), topic.name, callback,
                                        _qos_of(topic), raw=raw)
        self.expect_publisher(sub, self.graph.expected_publishers(sub.topic_name))
        return sub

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
        if self.seat.realtime == 'background':
            set_background(self.BACKGROUND_NICE)
            if first:
                self.get_logger().info(f'realtime: background, nice {self.BACKGROUND_NICE}')
        elif self.exp.rt_priority > 0:
            why = set_realtime_priority(self.exp.rt_priority)
            if why and first:
                self.get_logger().warning(f'realtime: {why}; running with normal scheduling')
            elif first:
                self.get_logger().info(f'realtime: SCHED_FIFO priority {self.exp.rt_priority} '
                                       f'on {len(process_threads())} threads')

    # -- experiment ---------------------------------------------------------------------
    def _runtime(self, name: str, default: Any) -> Any:
        if self.has_parameter(name):
            return self.get_parameter(name).value
        return default

    def _load_experiment(self, node_name: str, argv: Sequence[str]
                         ) -> tuple[Experiment, Experiment | None]:
        from cartpend_ros.experiment import experiment_from_node_parameters, load_experiment

        whole = None
        for path in experiment_files(argv):
            whole = load_experiment(path)  # validates the whole file, every node's section
        names = self.list_parameters([], 0).names
        values = {n: _parameter_value(self.get_parameter(n).value) for n in names
                  if n not in RUNTIME_PARAMETERS}
        name = str(self._runtime('graph.name', whole.name if whole is not None else 'experiment'))
        if whole is not None:
            whole = replace(whole, name=name)
        return experiment_from_node_parameters(node_name, values, name=name), whole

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
            self._waiting_logged += 1
            if self._waiting_logged % 250 == 0:  # every 5 s
                self.get_logger().info('waiting for peers: ' + ', '.join(missing))
            return
        if not self._ready_sent:
            self._ready_sent = True
            self._ready_pub.publish(String(data=ready_token(self.get_name(), self.run_id)))
        if self.peers_ready():
            self._ready_timer.cancel()
            self.on_ready()
            self.tune_process()  # again: discovery and on_ready have started more threads

    def peers_ready(self) -> bool:
        """Whether the node may start (the plant also waits for the other nodes)."""
        return True

    def on_ready(self) -> None:
        """Called once, when every endpoint has matched."""

    # -- ending ---------------------------------------------------------------------------
    def close(self) -> None:
        """Release what the node holds (the recorder closes its bag) before destruction."""

    def finish(self, code: int, message: str = '') -> None:
        """End spinning with an exit code (0 done, 1 failure)."""
        if message:
            (self.get_logger().error if code else self.get_logger().info)(message)
        if self.exit_code is None:
            self.exit_code = code
            self.done.set_result(code)


def _rcl_reason(exc: Exception) -> str:
    """The readable head of an rcl error: without rcl's source locations and lexer detail."""
    text = ' '.join(str(exc).split())
    text = text.removeprefix('failed to initialize rcl: ')
    for cut in ('. Error:', ', at /'):
        text = text.split(cut, 1)[0]
    return text


def _init_quietly(argv: Sequence[str]) -> None:
    """``rclpy.init(args=argv)`` with rcl's own stderr output held back while it parses.

    On malformed ``--ros-args`` rcl logs its own error line before rclpy raises, which would
    make two lines of one error; the caller prints the one. On success whatever rcl wrote is
    passed on unchanged. A file, not a pipe, holds it: nothing can block on a full buffer.
    """
    import tempfile

    sys.stderr.flush()
    with tempfile.TemporaryFile() as held:
        saved = os.dup(2)
        os.dup2(held.fileno(), 2)
        try:
            # rclpy's signal handlers once the node is built (see _Interruptible)
            rclpy.init(args=list(argv), signal_handler_options=SignalHandlerOptions.NO)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        held.seek(0)
        if text := held.read():
            os.write(2, text)


class _Interruptible:
    """SIGINT and SIGTERM raise KeyboardInterrupt while the node is built (rclpy's handlers,
    installed after, would only shut the context down and let a first-start compilation of the
    core run on for seconds); an interruption is remembered, and what it breaks (numba's
    half-done compilation) is not reported."""

    SIGNALS = ('SIGINT', 'SIGTERM')

    def __init__(self) -> None:
        import signal

        self.signum = 0
        self.old = {getattr(signal, s): signal.getsignal(getattr(signal, s)) for s in self.SIGNALS}

    def __enter__(self) -> _Interruptible:
        import signal

        for s in self.old:
            signal.signal(s, self._on_signal)
        return self

    def _on_signal(self, signum: int, frame: Any) -> None:
        if not self.signum:
            self.signum = signum
            sys.unraisablehook = lambda _: None  # "Exception ignored in ctypes callback"
        raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        import signal

        for s, h in self.old.items():
            signal.signal(s, h)
        install_signal_handlers(SignalHandlerOptions.ALL)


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
        from cartpend_ros.experiment import load_experiment

        for path in experiment_files(argv):
            load_experiment(path)
    except InputError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    try:
        _init_quietly(argv)
    except RCLError as exc:  # malformed --ros-args (a rule, a -p value rcl cannot parse)
        print(f"error: bad ROS arguments {' '.join(argv[1:])!r}: {_rcl_reason(exc)}",
              file=sys.stderr)
        return 2
    node: GraphNode | None = None
    code = 0
    building = _Interruptible()
    try:
        try:
            from cartpend_ros.core import compile_notice

            if notice := compile_notice():
                print(notice, file=sys.stderr, flush=True)
            with building:
                node = factory(argv)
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
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
