"""Start, supervise and stop the ROS 2 graph; then analyse its bag into the run directory.

The one place that knows about domain IDs, discovery ranges, process groups, process death and
shutdown order. A run:

1. resolves the experiment (file + ``--set``), creates the run directory and writes
   ``config.yaml`` (the file every node is given with ``--params-file``);
2. allocates a ``ROS_DOMAIN_ID`` no other run on this machine holds (an exclusive lock file
   per ID, kept for the whole run) and sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
   unless the user set it;
3. starts ``recorder``, ``fdi_attacker``, ``ismc_controller`` and ``plant`` as separate
   processes, each in its own process group, logging to ``logs/<node>.log``;
4. follows ``/plant/status`` (progress, ``done``) and the processes: a node that exits early
   stops the run (exit 1, naming the node, with the tail of its log);
5. after ``done`` stops plant, controller and attacker (SIGINT, then SIGTERM, then SIGKILL, to
   their own process groups only), lets the recorder close the bag and exit, and analyses the
   bag into ``table.csv``, ``metrics.json``, ``figures/`` and ``report.md``.

Ctrl-C (SIGINT) or SIGTERM stop the graph the same way, recorder last, and exit 130 (143).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from cartpend_ros.core import topology
from cartpend_ros.core.errors import GraphError, InputError
from cartpend_ros.core.params import Experiment
from cartpend_ros.core.topology import Graph
from cartpend_ros.progress import Progress

NODES = tuple(n.name for n in topology.PROCESS_NODES)  # start order
# after done: the loop's nodes, the time master first; the recorder last, once it has drained
STOP_ORDER = tuple(reversed([n for n in NODES if n != topology.RECORDER.name]))
LOCK_DIR = Path(os.environ.get('CARTPEND_LOCK_DIR', '/tmp/cartpend_ros-domains'))
READY_TIMEOUT_S = 60.0  # wall time for the graph to match and publish step 0
RECORDER_CLOSE_S = 30.0  # wall time for the recorder to drain, close and exit after done


class Interrupted(Exception):  # noqa: N818 (a signal, not an error)
    """SIGINT or SIGTERM reached the supervisor."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


# -- domain IDs --------------------------------------------------------------------------------
@dataclass
class DomainLease:
    """An exclusive ROS_DOMAIN_ID for one run (released on close)."""

    domain_id: int
    fd: IO[str] = field(repr=False)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            self.fd.close()


def allocate_domain(lock_dir: Path = LOCK_DIR, first: int = 1, last: int = 101) -> DomainLease:
    """Lease the first ROS_DOMAIN_ID in [first, last] that no other run on this machine holds.

    Each ID is an ``flock``-ed file in ``lock_dir``; the lock dies with the process that holds
    it, so a crashed run never keeps its ID. Starts at a PID-dependent offset so concurrent
    starts rarely contend.
    """
    lock_dir.mkdir(parents=True, exist_ok=True)
    ids = list(range(first, last + 1))
    off = os.getpid() % len(ids)
    for d in ids[off:] + ids[:off]:
        f = open(lock_dir / f'{d}.lock', 'a')  # noqa: SIM115 (held for the run)
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        return DomainLease(d, f)
    raise GraphError(f'no free ROS_DOMAIN_ID in {first}..{last} (locks in {lock_dir})')


def graph_environment(domain_id: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of every node of a run: own domain, localhost discovery, Fast DDS."""
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_LOGGING_BUFFERED_STREAM'] = '0'  # a node's last words reach its log
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    return env


# -- executables -------------------------------------------------------------------------------
def node_command(name: str) -> list[str]:
    """How to start executable ``name``: the venv's console script, else the ament index
    (``<prefix>/lib/cartpend_ros/<name>``, as ``ros2 run`` resolves it), else ``python -m``."""
    exe = Path(sys.executable).parent / name
    if exe.is_file() and os.access(exe, os.X_OK):
        return [str(exe)]
    try:
        from ament_index_python.packages import get_package_prefix

        exe = Path(get_package_prefix('cartpend_ros')) / 'lib' / 'cartpend_ros' / name
        if exe.is_file():
            return [str(exe)]
    except (ImportError, LookupError, ValueError):
        pass
    return [sys.executable, '-m', f'cartpend_ros.nodes.{topology.node(name).module}']


# -- processes ---------------------------------------------------------------------------------
@dataclass
class NodeProcess:
    """One node of the graph, in its own process group."""

    name: str
    popen: subprocess.Popen[bytes]
    log: Path
    killed: bool = False

    def alive(self) -> bool:
        return self.popen.poll() is None

    def signal_group(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.popen.pid, sig)

    def stop(self, timeout: float = 5.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL to this node's process group; its exit code.

        Each signal is followed by SIGCONT, so a stopped (SIGSTOP-ed, hung) node handles it.
        Bounded: at most ``timeout`` + 6 s.
        """
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0),
                          (signal.SIGKILL, 3.0)):
            if not self.alive():
                break
            if sig == signal.SIGKILL:
                self.killed = True
            self.signal_group(sig)
            self.signal_group(signal.SIGCONT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.popen.wait(wait)
        return self.popen.wait()

    def state(self) -> str:
        """The kernel's process state letter (``R``, ``S``, ``T`` stopped, ...), '' if gone."""
        try:
            stat = Path(f'/proc/{self.popen.pid}/stat').read_text()
        except OSError:
            return ''
        return stat.rsplit(')', 1)[-1].split()[0]

    def died_by_signal(self) -> bool:
        """Whether the node ended by a signal (SIGKILL, SIGSEGV, ...): it could not clean up."""
        code = self.popen.poll()
        return self.killed or (code is not None and code < 0)

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log.read_text(errors='replace').splitlines()
        except OSError:
            return ''
        return '\n'.join(text[-lines:])


def start_node(name: str, params_file: Path, logdir: Path, env: dict[str, str],
               extra: Sequence[str] = ()) -> NodeProcess:
    """Start executable ``name`` with the run's parameters file, in a new process group."""
    logdir.mkdir(parents=True, exist_ok=True)
    log = logdir / f'{name}.log'
    cmd = [*node_command(name), '--ros-args', '--params-file', str(params_file), *extra]
    with open(log, 'wb') as f:
        popen = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=f,
                                 stderr=subprocess.STDOUT, start_new_session=True)
    return NodeProcess(name, popen, log)


# -- status listener ---------------------------------------------------------------------------
class StatusListener:
    """A small rclpy node in the supervisor, in the run's domain, following /plant/status.

    Raw subscription, fixed-layout decoding, and no executor: :meth:`spin` sleeps, then takes
    every status queued meanwhile (rclpy's ``take_message``). In realtime mode the plant
    publishes a status every step, and an executor waking once per message would take CPU the
    graph needs (bench/bench_soak.py reports the supervisor's share).
    """

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context
        from sensor_msgs.msg import JointState

        from cartpend_ros.nodes.common import ros_qos
        from cartpend_ros.nodes.messages import codec

        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.ctx = Context()
        rclpy.init(args=[], context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node(topology.SUPERVISOR.name, context=self.ctx,
                                      enable_rosout=False)
        self.step = -1
        self.n_steps = 0
        self.done = False
        self.error = False
        self.received = 0
        status = topology.PLANT_STATUS
        assert status.layout is not None and status.qos is not None
        self.layout = codec(status)
        self._at = {label: status.layout.index(label)
                    for label in ('step', 'n_steps', 'done', 'error')}
        self._sub = self.node.create_subscription(JointState, status.name, self._on_status,
                                                  ros_qos(status.qos), raw=True)

    def _on_status(self, data: bytes) -> None:
        from cartpend_ros.nodes.messages import decode_joint_state

        self.received += 1
        p = decode_joint_state(self.layout, data)[1]
        at = self._at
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


# -- the run -----------------------------------------------------------------------------------
@dataclass
class GraphRun:
    """What a finished (or failed) graph run left behind."""

    rundir: Path
    bag: Path
    exit_code: int
    message: str = ''
    node_codes: dict[str, int | None] = field(default_factory=dict)
    shm_removed: list[Path] = field(default_factory=list)  # Fast DDS files of killed nodes
    domain_id: int = -1  # the run's ROS_DOMAIN_ID


def _progress(n: int, dt: float, tty: bool, quiet: bool) -> Progress:
    """The supervisor's progress line: the simulated time of the step the plant reports."""

    def text(step: int, total: int, elapsed_s: float) -> str:
        return f'  t = {step * dt:8.2f} s of {total * dt:.2f} s ({100.0 * step / total:5.1f} %)'

    return Progress(n, text, tty=tty, enabled=not quiet)


def run_experiment_graph(exp: Experiment, rundir: Path, *, attacker: bool = True,
                         quiet: bool = False) -> GraphRun:
    """Run ``exp`` through the real graph into ``rundir`` (which holds ``config.yaml``).

    Returns the :class:`GraphRun`; raises :class:`Interrupted` on SIGINT/SIGTERM after the graph
    has been stopped cleanly (the bag is closed and readable).
    """
    from cartpend_ros.experiment import dump_experiment

    config = rundir / 'config.yaml'
    if not config.exists():
        config.write_text(dump_experiment(exp))
    bag = rundir / 'bag'
    lease = allocate_domain()
    env = graph_environment(lease.domain_id)
    procs: dict[str, NodeProcess] = {}
    shm = ShmTracker(procs)
    listener: StatusListener | None = None
    tty = sys.stderr.isatty() and not quiet
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def on_signal(signum: int, frame: Any) -> None:
        raise Interrupted(signum)

    result = GraphRun(rundir, bag, 1)
    try:
        for s in old:
            signal.signal(s, on_signal)
        runtime = ['-p', f'graph.attacker:={"true" if attacker else "false"}',
                   '-p', f'graph.name:={exp.name}', '-p', 'graph.supervised:=true']
        graph = Graph.of(attacker=attacker, recorder=True, supervised=True)
        # The listener first: the plant waits for it (graph.supervised) before step 0.
        listener = StatusListener(lease.domain_id)
        for name in NODES:
            if not graph.has(name):
                continue
            extra = [*runtime, *graph.remap_args(name)]
            if name == topology.RECORDER.name:
                extra += ['-p', f'{name}:output:={bag}']  # node-specific: beats the file
            procs[name] = start_node(name, config, rundir / 'logs', env, extra)
        result = _supervise(exp, procs, listener, tty, quiet, shm)
        result.rundir, result.bag = rundir, bag
    except Interrupted:
        _stop_all(procs)
        raise
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _stop_all(procs)
        if listener is not None:
            listener.close()
        if any(p.died_by_signal() for p in procs.values()):
            result.shm_removed = remove_shm_files(shm.files)
        lease.close()
        result.node_codes = {n: p.popen.poll() for n, p in procs.items()}
        result.domain_id = lease.domain_id
    return result


def _supervise(exp: Experiment, procs: dict[str, NodeProcess], listener: StatusListener,
               tty: bool, quiet: bool, shm: ShmTracker) -> GraphRun:
    t0 = time.monotonic()
    n = exp.n_steps()
    bar = _progress(n, exp.dt, tty, quiet)
    recorder = procs[topology.RECORDER.name]
    started = False
    while True:
        listener.spin(0.05)
        # once stepping has begun every endpoint has matched: the nodes hold all their SHM
        # files, note them now (a node killed before the next poll would leave them behind)
        shm.poll(force=not started and listener.step >= 0)
        started = started or listener.step >= 0
        exited = [(p, c) for p in procs.values() if (c := p.popen.poll()) is not None]
        if exited:
            # A node's last status (done, or the watchdog's error) may still be in flight:
            # read it before judging the exit.
            listener.drain(1.0)
            p, code0 = exited[0]
            code: int | None = code0
            if not (p is recorder and code == 0 and listener.done):
                master = procs.get(topology.TIME_MASTER)
                if listener.error and master is not None:
                    p, code = master, master.popen.poll()
                return _failure(procs, p, code, listener)
            # the recorder exits by itself once the bag is complete
        if listener.error:
            plant = procs[topology.TIME_MASTER]
            with contextlib.suppress(subprocess.TimeoutExpired):
                plant.popen.wait(5.0)
            return _failure(procs, plant, plant.popen.poll(), listener)
        bar.show(listener.step)
        if listener.done:
            break
        if listener.step < 0 and time.monotonic() - t0 > READY_TIMEOUT_S:
            waiting = ', '.join(p.name for p in procs.values())
            raise GraphError(f'the graph did not start within {READY_TIMEOUT_S:.0f} s '
                             f'(nodes: {waiting}); see {recorder.log.parent}')
    if tty:
        print(file=sys.stderr)
    # The recorder closes the bag by itself once every per-step topic is complete. Until then
    # the other nodes stay up: a publisher stopped now would drop what it has not yet
    # delivered to a recorder that lags behind the loop (measured: ~10 % of a 2 s run).
    code = _wait_recorder(recorder, RECORDER_CLOSE_S)
    for name in STOP_ORDER:
        if name in procs:
            procs[name].stop()
    if code is None:
        code = recorder.stop()
    if code != 0:
        return GraphRun(Path(), Path(), 1, f'recorder exited with {code}:\n{recorder.tail()}')
    return GraphRun(Path(), Path(), 0, f'{n} steps in {time.monotonic() - t0:.1f} s')


def _wait_recorder(recorder: NodeProcess, timeout: float) -> int | None:
    """Wait (bounded) for the recorder to exit by itself; None if it is still running."""
    try:
        return recorder.popen.wait(timeout)
    except subprocess.TimeoutExpired:
        return None


def _failure(procs: dict[str, NodeProcess], p: NodeProcess, code: int | None,
             listener: StatusListener) -> GraphRun:
    hung = ''
    if p.name == topology.TIME_MASTER:
        # The plant's watchdog fired (or it died): name the peers that are not running.
        stopped = [q.name for q in procs.values()
                   if q is not p and q.alive() and q.state() in ('T', 't')]
        if stopped:
            hung = f' (hung: {", ".join(stopped)}, process stopped)'
    _stop_all(procs)
    what = f'exited with code {code}' if code is not None else 'reported a failure'
    if listener.error and p.name == topology.TIME_MASTER:
        what = 'stopped the run'
    if code is not None and code < 0:
        what = f'was killed by {signal.Signals(-code).name}'
    msg = (f'node {p.name!r} {what} at step {max(listener.step, 0)}{hung}; last lines of '
           f'{p.log}:\n{p.tail()}')
    return GraphRun(Path(), Path(), 2 if code == 2 else 1, msg)


def _stop_all(procs: dict[str, NodeProcess]) -> None:
    for name in (*STOP_ORDER, topology.RECORDER.name):
        if name in procs:
            procs[name].stop()


# -- Fast DDS shared memory ---------------------------------------------------------------------
# Fast DDS's SHM transport keeps, per participant, a segment ``fastrtps_<16 hex>`` and per port
# ``fastrtps_port<N>`` (+ ``sem.fastrtps_port<N>_mutex``), each with a lock file ``<name>_el``
# (or ``_sl``) that the owner holds with flock for its lifetime. A SIGKILL-ed process leaves them
# behind. ``fastdds shm clean`` deletes every unlocked set machine-wide, which races with a run
# that is just starting (a new segment exists before its lock is taken) and so is not used here:
# the supervisor notes which files the run's own processes hold (``/proc/locks``) while they
# live, and removes only those, once no process holds their lock. See docs/faults.md.
SHM_DIR = Path('/dev/shm')
_SHM_LOCK = ('_el', '_sl')


def _lock_holders() -> dict[int, set[int]]:
    """inode -> PIDs holding a lock on it, from /proc/locks."""
    out: dict[int, set[int]] = {}
    try:
        lines = Path('/proc/locks').read_text().splitlines()
    except OSError:
        return out
    for line in lines:
        f = line.split()
        if len(f) > 1 and f[1] == '->':  # a waiter on the lock above
            f = f[1:]
        if len(f) < 6 or not f[4].isdigit():
            continue
        with contextlib.suppress(ValueError):
            out.setdefault(int(f[5].rsplit(':', 1)[1]), set()).add(int(f[4]))
    return out


def shm_files_held_by(pids: set[int], shm_dir: Path = SHM_DIR) -> set[Path]:
    """The Fast DDS files in ``shm_dir`` whose lock file one of ``pids`` holds, with the
    segment (or port) and the port's mutex they lock."""
    holders = _lock_holders()
    out: set[Path] = set()
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return out
    for name in names:
        if not name.startswith('fastrtps_') or name[-3:] not in _SHM_LOCK:
            continue
        try:
            ino = os.stat(shm_dir / name).st_ino
        except OSError:
            continue
        if holders.get(ino, set()) & pids:
            base = name[:-3]
            out |= {shm_dir / name, shm_dir / base}
            if base.startswith('fastrtps_port'):
                out.add(shm_dir / f'sem.{base}_mutex')
    return out


def remove_shm_files(files: set[Path]) -> list[Path]:
    """Remove those of ``files`` that no live process holds a lock on (the run's zombies)."""
    holders = _lock_holders()
    removed = []
    for f in sorted(files):
        try:
            if holders.get(os.stat(f).st_ino):
                continue
            f.unlink()
        except OSError:
            continue
        removed.append(f)
    return removed


class ShmTracker:
    """Notes, every few seconds while the run lives, the SHM files its processes hold."""

    def __init__(self, procs: dict[str, NodeProcess], every_s: float = 2.0) -> None:
        self.procs = procs
        self.files: set[Path] = set()
        self.every_s = every_s
        self._next = time.monotonic() + 1.0

    def poll(self, force: bool = False) -> None:
        now = time.monotonic()
        if now < self._next and not force:
            return
        self._next = now + self.every_s
        pids = {p.popen.pid for p in self.procs.values() if p.alive()}
        self.files |= shm_files_held_by(pids)


# -- the command -------------------------------------------------------------------------------
def run_graph(args: Any) -> int:
    """``cartpend run CONFIG [--duration S] [--mode M] [--set ...] [--out DIR]``."""
    from cartpend_ros.analysis.rundir import new_run_dir
    from cartpend_ros.experiment import load_experiment, parse_override

    overrides: dict[str, object] = dict(parse_override(s) for s in (args.set or []))
    if getattr(args, 'duration', None) is not None:
        overrides['duration'] = float(args.duration)
    if getattr(args, 'mode', None):
        overrides['mode'] = args.mode
    exp = load_experiment(args.config, overrides)
    rundir = new_run_dir(args.out, exp.name)
    print(f'run directory: {rundir}', file=sys.stderr)
    try:
        res = run_experiment_graph(exp, rundir, attacker=not getattr(args, 'no_attacker', False))
    except Interrupted as exc:
        print(f'\ninterrupted ({exc}); graph stopped, bag closed in {rundir / "bag"}',
              file=sys.stderr)
        return 130 if exc.signum == signal.SIGINT else 143
    if res.exit_code != 0:
        print(f'error: {res.message}', file=sys.stderr)
        return res.exit_code
    print(f'graph: {res.message}', file=sys.stderr)
    return analyze_into(res.bag, rundir)


def analyze_into(bag: Path, rundir: Path) -> int:
    """Read the bag of a run and write its table, metrics, figures and report into rundir."""
    from cartpend_ros.analysis.bag import read_bag
    from cartpend_ros.analysis.rundir import write_run_dir

    data = read_bag(bag)
    for w in data.warnings:
        print(f'warning: {w}', file=sys.stderr)
    write_run_dir(rundir, data.experiment, data.columns, extra_notes=data.warnings)
    print(f'wrote {rundir}', file=sys.stderr)
    return 0


__all__ = ['GraphError', 'InputError', 'allocate_domain', 'run_experiment_graph', 'run_graph']
