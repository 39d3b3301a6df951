"""One run of the graph: start the nodes, supervise them, stop them; then analyse the bag."""

from __future__ import annotations

import contextlib
import os
import secrets
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

from cartpend_ros.core import topology
from cartpend_ros.core.errors import GraphError, InputError
from cartpend_ros.core.params import Experiment
from cartpend_ros.core.topology import Graph
from cartpend_ros.graph.dds import dds_variables, graph_environment, lease_ms, write_profile
from cartpend_ros.graph.domains import allocate_domain
from cartpend_ros.graph.listener import StatusListener
from cartpend_ros.graph.processes import NodeProcess, start_node, write_runtime_params
from cartpend_ros.graph.seats import Seat, instructions, seats, write_run_info
from cartpend_ros.graph.shm import ShmTracker, remove_shm_files
from cartpend_ros.progress import Progress

NODES = tuple(n.name for n in topology.PROCESS_NODES)  # start order
# after done: the loop's nodes, the time master first; the recorder last, once it has drained
STOP_ORDER = tuple(reversed([n for n in NODES if n != topology.RECORDER.name]))
READY_TIMEOUT_S = 60.0  # wall time for the graph to match and publish step 0
RECORDER_CLOSE_S = 30.0  # wall time for the recorder to drain, close and exit after done
# A node seen stopped (SIGSTOP) this long beyond plant.effort_timeout hangs the run: the plant's
# own watchdog names a stopped controller or attacker first; this names a stopped plant or
# recorder, which nothing else would see for long (the plant waits 30 s for a recorder).
STOPPED_MIN_S = 3.0
STATE_CHECK_S = 0.5  # how often the supervisor reads its nodes' process states (and seats)
SEAT_REMINDER_S = 30.0  # while an outside seat is empty: how often the supervisor says so
SILENCE_MARGIN_S = 15.0  # beyond the plant's longest silence of its own (load, scheduling)
RUNTIME_PARAMS = 'graph_params.yaml'  # in logs/: the runtime parameters every node is given


class Interrupted(Exception):  # noqa: N818 (a signal, not an error)
    """SIGINT or SIGTERM reached the supervisor."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class SignalGuard:
    """SIGINT and SIGTERM raise :class:`Interrupted` once; while the graph is being stopped
    (after :meth:`hold`) further signals are only noted, so that stopping is never itself
    interrupted. A signal noted during a stop that was not an interruption is raised when the
    block ends; the previous handlers are restored then."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.holding = False
        self.pending: int | None = None
        self.old: dict[int, Any] = {}

    def __enter__(self) -> SignalGuard:
        self.old = {s: signal.getsignal(s) for s in self.SIGNALS}
        for s in self.SIGNALS:
            signal.signal(s, self._on_signal)
        return self

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if self.pending is None:
            self.pending = signum
        if not self.holding:
            self.holding = True
            raise Interrupted(signum)

    def hold(self) -> None:
        """From now on, note signals instead of raising them."""
        self.holding = True

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for s, h in self.old.items():
            signal.signal(s, h)
        if kind is None and self.pending is not None:
            raise Interrupted(self.pending)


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
    run_id: int = 0  # the run's identity on /plant/status and /graph/ready


def new_run_id() -> int:
    """A random run identity, exact as a float64 (it travels in a labelled vector)."""
    return secrets.randbelow(2**52) + 1


def plant_silence_limit(exp: Experiment) -> float:
    """Wall seconds without a status of this run after which the plant counts as hung: its
    longest silence of its own (a watchdog then reports), plus a margin for a loaded machine."""
    from cartpend_ros.nodes.common import longest_plant_silence_s

    return longest_plant_silence_s(exp) + SILENCE_MARGIN_S


def _progress(n: int, dt: float, tty: bool, quiet: bool) -> Progress:
    """The supervisor's progress line: the simulated time of the step the plant reports."""

    def text(step: int, total: int, elapsed_s: float) -> str:
        return f'  t = {step * dt:8.2f} s of {total * dt:.2f} s ({100.0 * step / total:5.1f} %)'

    return Progress(n, text, tty=tty, enabled=not quiet)


def run_experiment_graph(exp: Experiment, rundir: Path, *, attacker: bool = True,
                         external: Sequence[str] = (), quiet: bool = False,
                         detector: bool | None = None) -> GraphRun:
    """Run ``exp`` through the real graph into ``rundir`` (which holds ``config.yaml``).

    ``detector``: run the attack detector (default: ``exp.attack_detector.enabled``, and not
    with outside seats, which need not publish the controller's state it reads).

    ``external``: seats left to outside nodes (``ismc_controller``, ``fdi_attacker``): the rest
    is started, the run's domain and each seat's contract printed, and the run waits (without
    a time limit, until Ctrl-C) for the DDS graph to show them (:mod:`~cartpend_ros.graph.seats`).
    ``rundir/run.json`` holds the domain either way. Returns the :class:`GraphRun`; raises
    :class:`Interrupted` on SIGINT/SIGTERM after the graph has been stopped cleanly (the bag is
    closed and readable).
    """
    from cartpend_ros.experiment import dump_experiment
    from cartpend_ros.nodes.common import DETECTOR, EXTERNAL, SUPERVISOR_PID

    config = rundir / 'config.yaml'
    if not config.exists():
        config.write_text(dump_experiment(exp))
    bag, logs = rundir / 'bag', rundir / 'logs'
    run_id = new_run_id()
    # the lease outlasts every silence a watchdog waits out (graph/dds.py)
    profile = write_profile(logs, lease_ms(plant_silence_limit(exp)))
    if detector is None:
        detector = exp.attack_detector.enabled and not external
    detector = bool(detector)
    graph = Graph.of(attacker=attacker, recorder=True, supervised=True, external=external,
                     detector=detector, sensing=exp.fdi_attacker.sensor_attack.type != 'none')
    runtime = write_runtime_params(logs / RUNTIME_PARAMS, {
        '/**': {'graph.attacker': attacker, 'graph.name': exp.name, 'graph.supervised': True,
                'graph.run_id': run_id, EXTERNAL: ','.join(sorted(graph.external)),
                DETECTOR: detector},
        topology.RECORDER.name: {'output': str(bag)},  # node-specific: beats the experiment
    })
    lease = allocate_domain()
    env = graph_environment(lease.domain_id, profile=profile)
    variables = dds_variables(lease.domain_id, profile)
    outside = seats(graph)
    write_run_info(rundir, lease.domain_id, run_id, [s.name for s in outside], variables)
    if outside or not quiet:
        print(instructions(rundir, config, lease.domain_id, variables, outside,
                           exp.mode == 'lockstep'), file=sys.stderr, flush=True)
    supervisor = f'{SUPERVISOR_PID}:={os.getpid()}'  # an integer: safe on the command line
    procs: dict[str, NodeProcess] = {}
    shm = ShmTracker(lambda: [p.popen.pid for p in procs.values() if p.alive()])
    listener: StatusListener | None = None
    tty = sys.stderr.isatty() and not quiet
    result = GraphRun(rundir, bag, 1)
    with SignalGuard() as guard:
        try:
            # The listener first: the plant waits for it (graph.supervised) before step 0.
            listener = StatusListener(lease.domain_id, run_id, variables)
            for name in NODES:
                if graph.ours(name):
                    extra = [*graph.remap_args(name), '-p', supervisor]
                    procs[name] = start_node(name, (config, runtime), logs, env, extra,
                                             pass_fds=(lease.fd,))
            result = _supervise(exp, procs, listener, tty, quiet, shm, outside)
            result.rundir, result.bag = rundir, bag
        finally:
            guard.hold()
            _stop_all(procs)
            if listener is not None:
                listener.close()
            if any(p.died_by_signal() for p in procs.values()):
                result.shm_removed = remove_shm_files(shm.files)
            lease.close()  # the nodes' inherited copies are closed: they have exited
            result.node_codes = {n: p.popen.poll() for n, p in procs.items()}
            result.domain_id, result.run_id = lease.domain_id, run_id
    return result


def _supervise(exp: Experiment, procs: dict[str, NodeProcess], listener: StatusListener,
               tty: bool, quiet: bool, shm: ShmTracker, outside: Sequence[Seat] = ()
               ) -> GraphRun:
    t0 = time.monotonic()
    empty = list(outside)  # outside seats not taken yet: no start timeout meanwhile
    reminded = t0
    n = exp.n_steps()
    bar = _progress(n, exp.dt, tty, quiet)
    recorder = procs[topology.RECORDER.name]
    plant = procs[topology.TIME_MASTER]
    silence_s = plant_silence_limit(exp)
    stopped_s = STOPPED_MIN_S + exp.plant.effort_timeout
    next_check = t0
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
                if listener.error:
                    p, code = plant, plant.popen.poll()
                return _failure(procs, p, code, listener)
            # the recorder exits by itself once the bag is complete
        if listener.error:
            with contextlib.suppress(subprocess.TimeoutExpired):
                plant.popen.wait(5.0)
            return _failure(procs, plant, plant.popen.poll(), listener)
        now = time.monotonic()
        if now >= next_check:
            next_check = now + STATE_CHECK_S
            if empty:
                # once stepping has begun the seats are taken (the plant's counts hold)
                for seat in [s for s in empty if s.check(listener.node) or started]:
                    empty.remove(seat)
                    print(f'outside {seat.name}: seen ({", ".join(seat.seen_as) or "stepping"})',
                          file=sys.stderr, flush=True)
                if not empty:
                    t0 = now  # the start timeout runs from the last seat taken
                elif now - reminded >= SEAT_REMINDER_S:
                    reminded = now
                    print('still waiting for outside ' + '; '.join(
                        f'{s.name} ({s.describe()})' for s in empty), file=sys.stderr,
                        flush=True)
            for p in procs.values():
                if (held := p.stopped_for(now)) >= stopped_s:
                    return _failure(procs, p, None, listener,
                                    f'hung (process stopped for {held:.0f} s)')
        bar.show(listener.step)
        if listener.done:
            break
        if started and now - listener.last_at > silence_s:
            return _failure(procs, plant, None, listener,
                            f'made no progress: no {topology.PLANT_STATUS.name} for '
                            f'{now - listener.last_at:.0f} s')
        if not started and not empty and now - t0 > READY_TIMEOUT_S:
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
             listener: StatusListener, what: str = '') -> GraphRun:
    hung = ''
    if p.name == topology.TIME_MASTER and not what:
        # The plant's watchdog fired (or it died): name the peers that are not running.
        stopped = [q.name for q in procs.values()
                   if q is not p and q.alive() and q.state() in ('T', 't')]
        if stopped:
            hung = f' (hung: {", ".join(stopped)}, process stopped)'
    _stop_all(procs)
    if not what:
        what = f'exited with code {code}' if code is not None else 'reported a failure'
        if listener.error and p.name == topology.TIME_MASTER:
            what = 'stopped the run'
        if code is not None and code < 0:
            what = f'was killed by {signal.Signals(-code).name}'
    msg = (f'node {p.name!r} {what} at step {max(listener.step, 0)}{hung}; last lines of '
           f'{p.log}:\n{p.tail()}')
    return GraphRun(Path(), Path(), 2 if code == 2 else 1, msg)


def _stop_all(procs: dict[str, NodeProcess]) -> None:
    """Stop every node, the recorder last. A stopped (SIGSTOP-ed) recorder is resumed first:
    each node, before it goes, waits (bounded) for the recorder to acknowledge what it
    published, and resends what the recorder's transport dropped meanwhile
    (``nodes/delivery.py``); stopped writers first and a recorder resumed last would leave
    holes in the middle of the bag."""
    recorder = procs.get(topology.RECORDER.name)
    if recorder is not None and recorder.alive():
        recorder.signal_group(signal.SIGCONT)
    for name in (*STOP_ORDER, topology.RECORDER.name):
        if name in procs:
            procs[name].stop()


# -- the command -------------------------------------------------------------------------------
def run_graph(args: Any) -> int:
    """``cartpend run CONFIG [--duration S] [--mode M] [--no-attacker] [--no-detector]
    [--external NODE ...] [--set ...] [--out DIR]``.

    Unlike ``sim``, ``analyze`` and ``compare``, the run directory is written in place while
    the graph runs, so that its logs and bag can be followed; bad input is refused before it
    is created (nothing written), and a failed or interrupted run keeps its bag and logs.
    """
    from cartpend_ros.analysis.rundir import new_run_dir
    from cartpend_ros.core import compile_notice
    from cartpend_ros.experiment import load_experiment, parse_override

    overrides: dict[str, object] = dict(parse_override(s) for s in (args.set or []))
    if getattr(args, 'duration', None) is not None:
        overrides['duration'] = float(args.duration)
    if getattr(args, 'mode', None):
        overrides['mode'] = args.mode
    exp = load_experiment(args.config, overrides)
    attacker = not getattr(args, 'no_attacker', False)
    external = list(dict.fromkeys(getattr(args, 'external', None) or []))
    if not attacker and topology.ATTACKER.name in external:
        msg = f'--external {topology.ATTACKER.name} and --no-attacker: the seat is left out'
        raise InputError(msg)
    detector = (exp.attack_detector.enabled and not external
                and not getattr(args, 'no_detector', False))
    rundir = new_run_dir(args.out, exp.name)
    print(f'run directory: {rundir}', file=sys.stderr)
    if notice := compile_notice():
        print(f'{notice} (each node, before the graph starts)', file=sys.stderr, flush=True)
    try:
        res = run_experiment_graph(exp, rundir, attacker=attacker, external=external,
                                   detector=detector)
    except Interrupted as exc:
        for s in SignalGuard.SIGNALS:  # the graph is down: more Ctrl-C only cut the message
            signal.signal(s, signal.SIG_IGN)
        print(f'\ninterrupted ({exc}); graph stopped, bag closed in {rundir / "bag"}',
              file=sys.stderr)
        return 130 if exc.signum == signal.SIGINT else 143
    if res.exit_code != 0:
        print(f'error: {res.message}', file=sys.stderr)
        return res.exit_code
    print(f'graph: {res.message}', file=sys.stderr)
    return analyze_into(res.bag, rundir, exp.n_steps())


def analyze_into(bag: Path, rundir: Path, n_steps: int | None = None, *,
                 quiet: bool = False) -> int:
    """Read the bag of a run and write its table, metrics, figures and report into rundir.

    ``n_steps``: the steps the run ran; a table with fewer rows, or (lockstep, where every
    step topic has one message per step) rows without a message of a topic in the middle, is a
    failed run (exit 1, the run directory is still written), never a warning only.
    """
    from cartpend_ros.analysis.bag import read_bag
    from cartpend_ros.analysis.rundir import write_run_dir

    data = read_bag(bag)
    for w in data.warnings:
        print(f'warning: {w}', file=sys.stderr)
    write_run_dir(rundir, data.experiment, data.columns, extra_notes=data.warnings)
    if not quiet:
        print(f'wrote {rundir}', file=sys.stderr)
    rows = len(data.columns['t'])
    if n_steps is not None and rows != n_steps:
        if not quiet:
            print(f'error: the bag holds {rows} of the {n_steps} steps the graph ran; '
                  f'see {rundir / "table.csv"}', file=sys.stderr)
        return 1
    if n_steps is not None and data.experiment.mode == 'lockstep' and data.missing_steps:
        if not quiet:
            holes = ', '.join(f'{t} {k}' for t, k in data.missing_steps.items())
            print(f'error: the bag lacks steps the graph ran, in the middle (steps without a '
                  f'message: {holes}); see {rundir / "table.csv"}', file=sys.stderr)
        return 1
    return 0
