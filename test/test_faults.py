"""Faults in the real ROS 2 graph: killed, hung and diverging nodes, signals to the supervisor.

Every test starts ``cartpend run`` (or :func:`cartpend_ros.graph.run_experiment_graph`) with
real processes, injects the fault from outside (SIGKILL, SIGSTOP to a node's process group,
SIGINT/SIGTERM to the supervisor) and checks what the issue promises: the exit code, the
message naming the node, a bounded stop, a readable bag, no process of the run left behind and
no shared-memory file of a killed node left in /dev/shm.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from cartpend_ros.core import topology

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'
CLI = [sys.executable, '-m', 'cartpend_ros.cli']
NODE_MODULES = {'plant': 'plant', 'ismc_controller': 'controller', 'fdi_attacker': 'attacker',
                'attack_detector': 'detector', 'recorder': 'recorder'}

pytestmark = [pytest.mark.ros, pytest.mark.slow]


# -- helpers (test_isolation imports them) ---------------------------------------------------
def env() -> dict[str, str]:
    e = dict(os.environ)
    e.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return e


def wait_for(cond: Callable[[], object], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f'timed out after {timeout} s waiting for {what}')
        time.sleep(0.02)


def run_pids(rundir: Path) -> dict[str, int]:
    """Node name -> PID of the live processes started with this run's config.yaml."""
    config = str(rundir / 'config.yaml')
    out: dict[str, int] = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            argv = (Path('/proc') / entry / 'cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        args = [a.decode(errors='replace') for a in argv if a]
        if config not in args:
            continue
        for name, module in NODE_MODULES.items():
            # a console script runs as `python .venv/bin/<name> ...`
            if name in (Path(a).name for a in args[:2]) or f'cartpend_ros.nodes.{module}' in args:
                out[name] = int(entry)
    return out


def start_run(rundir: Path, *extra: str, duration: float = 20.0) -> subprocess.Popen[str]:
    """``cartpend run config/paper.yaml`` in its own session (signals reach only it)."""
    cmd = [*CLI, 'run', str(PAPER), '--duration', repr(duration), '--out', str(rundir), *extra]
    return subprocess.Popen(cmd, env=env(), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def wait_running(rundir: Path, min_bytes: int = 600_000, timeout: float = 60.0) -> None:
    """Until the plant has started and the bag holds a few closed chunks (steps under way)."""
    bag = rundir / 'bag' / 'bag.mcap'
    plant_log = rundir / 'logs' / 'plant.log'
    wait_for(lambda: plant_log.exists() and 'graph ready' in plant_log.read_text(), timeout,
             'the plant to start stepping')
    try:
        wait_for(lambda: bag.exists() and bag.stat().st_size >= min_bytes, timeout,
                 f'{min_bytes} B of bag')
    except pytest.fail.Exception as exc:  # say where the run was: stalled, slow or ended
        size = bag.stat().st_size if bag.exists() else 0
        tails = {log.name: log.read_text(errors='replace').splitlines()[-4:]
                 for log in sorted((rundir / 'logs').glob('*.log'))}
        alive = sorted(run_pids(rundir))
        pytest.fail(f'{exc}: the bag has {size} B; processes alive: {alive}; last log lines: '
                    f'{tails}')


def signal_node(rundir: Path, name: str, sig: int) -> int:
    """Send ``sig`` to node ``name``'s process group; its PID."""
    pid = run_pids(rundir)[name]
    os.killpg(os.getpgid(pid), sig)
    return pid


def read_messages(bag: Path) -> dict[str, list[tuple[int, bytes]]]:
    """topic -> [(log_time_ns, CDR bytes)] of every message in the bag's MCAP file, reading a
    bag without summary (recorder killed) up to its last complete record."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    files = sorted(bag.glob('*.mcap'))
    assert files, f'no MCAP file in {bag}'
    topics: dict[int, str] = {}
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(files[0], 'rb') as f:
        records = StreamReader(f).records
        while True:
            try:
                r = next(records)
            except StopIteration:
                break
            except Exception:
                break
            if isinstance(r, Channel):
                topics[r.id] = r.topic
                out.setdefault(r.topic, [])
            elif isinstance(r, Message):
                out[topics[r.channel_id]].append((r.log_time, bytes(r.data)))
    return out


def decode(data: bytes, topic: str) -> object:
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    cls = {'/clock': Clock, '/experiment': String}.get(topic, JointState)
    return deserialize_message(data, cls)


def step_topics(msgs: dict[str, list[tuple[int, bytes]]]) -> list[str]:
    """The topics of the bag's graph with one message per step (its declaration: /plant/state
    and the sensor hop's /joint_states_attacked included, when the run has them)."""
    return [t.name for t in topology.Graph.from_recorded(msgs).per_step()]


def check_readable(bag: Path, dt_ns: int = 1_000_000) -> dict[str, list[tuple[int, bytes]]]:
    """The bag is readable: the experiment first, and every per-step topic of its graph a
    gapless run of steps 0, 1, ... with finite values (the part after a crash may be shorter;
    a step missing before a later one is not: that is data lost in the middle)."""
    msgs = read_messages(bag)
    assert len(msgs.get('/experiment', [])) == 1, 'the experiment is not in the bag'
    assert 'ros__parameters' in decode(msgs['/experiment'][0][1], '/experiment').data
    topics = step_topics(msgs)
    assert {'/joint_states', '/plant/state', '/effort'} <= set(topics), sorted(msgs)
    for topic in topics:
        stamps = [t for t, _ in msgs[topic]]
        if stamps != [k * dt_ns for k in range(len(stamps))]:
            steps = sorted({t // dt_ns for t in stamps})
            lost = sorted(set(range(steps[-1] + 1)) - set(steps))
            pytest.fail(f'{topic}: gaps or reordering: {len(stamps)} messages up to step '
                        f'{steps[-1]}, steps missing before it: {lost[:10]}'
                        f'{" ..." if len(lost) > 10 else ""}')
    for topic in ('/effort_cmd', '/effort'):
        for _, data in msgs.get(topic, []):
            assert all(math.isfinite(v) for v in decode(data, topic).effort), topic
    try:  # the project's reader (with salvage), when it is there
        from cartpend_ros.analysis.bag import read_bag
    except ImportError:
        return msgs
    data = read_bag(bag)
    assert len(data.columns['t']) <= len(msgs['/joint_states'])
    return msgs


def shm_of(pid: int) -> set[Path]:
    from cartpend_ros.graph import shm_files_held_by

    return shm_files_held_by({pid})


def shm_in_use(f: Path) -> bool:
    """Whether a live process holds the lock that guards Fast DDS file ``f``."""
    from cartpend_ros.graph.shm import lock_holders

    name = f.name
    if name.startswith('sem.') and name.endswith('_mutex'):
        name = name[4:-6]
    lock = f if name.endswith(('_el', '_sl')) else f.with_name(name + '_el')
    try:
        return bool(lock_holders().get(os.stat(lock).st_ino))
    except OSError:
        return False


def finish(proc: subprocess.Popen[str], timeout: float = 40.0) -> tuple[int, str, float]:
    t0 = time.monotonic()
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f'cartpend run did not end within {timeout} s')
    return proc.returncode, err, time.monotonic() - t0


def assert_no_leftovers(rundir: Path) -> None:
    left = run_pids(rundir)
    assert not left, f'processes of the run still alive: {left}'


# -- SIGKILL of a node -------------------------------------------------------------------------
@pytest.mark.parametrize('node', ['ismc_controller', 'fdi_attacker', 'attack_detector',
                                  'recorder', 'plant'])
def test_sigkill_node_stops_the_run(tmp_path: Path, node: str) -> None:
    rundir = tmp_path / 'run'
    proc = start_run(rundir)
    wait_running(rundir)
    pid = run_pids(rundir)[node]
    held = shm_of(pid)
    os.killpg(os.getpgid(pid), signal.SIGKILL)
    code, err, took = finish(proc)
    assert code == 1, err
    assert 'Traceback' not in err
    assert f"error: node '{node}' was killed by SIGKILL" in err
    assert f'logs/{node}.log' in err  # the tail of its log follows
    assert took < 15.0, f'the run took {took:.1f} s to stop after the kill'
    assert_no_leftovers(rundir)
    msgs = check_readable(rundir / 'bag')
    assert len(msgs['/joint_states']) > 100
    # the recorder closes the bag unless it was the one killed (then: salvage to the last chunk)
    assert (rundir / 'bag' / 'metadata.yaml').exists() == (node != 'recorder')
    assert held, f'{node} held no Fast DDS shared-memory file (is SHM transport off?)'
    # left behind: still there and locked by nobody (a port file that a process of another run
    # holds as well is that run's, test_faults_isolation runs one beside)
    left = sorted(str(f) for f in held if f.exists() and not shm_in_use(f))
    assert not left, f'shared-memory files of the killed {node} left behind: {left}'


# -- a hung node (lockstep watchdog) ---------------------------------------------------------
def test_sigstop_controller_trips_the_lockstep_watchdog(tmp_path: Path) -> None:
    rundir = tmp_path / 'run'
    proc = start_run(rundir, '--set', 'plant.effort_timeout=1.0')
    wait_running(rundir)
    signal_node(rundir, 'ismc_controller', signal.SIGSTOP)
    t0 = time.monotonic()
    code, err, _ = finish(proc)
    took = time.monotonic() - t0
    assert code == 1, err
    assert "error: node 'plant' stopped the run" in err
    assert 'hung: ismc_controller' in err
    assert '/effort silent for' in err
    assert took < 1.0 + 12.0, f'{took:.1f} s from the hang to the end of the run'
    assert_no_leftovers(rundir)
    check_readable(rundir / 'bag')
    assert (rundir / 'bag' / 'metadata.yaml').exists()


# -- realtime: missed commands, safe action --------------------------------------------------
def test_realtime_missed_commands_apply_the_safe_action(tmp_path: Path) -> None:
    from cartpend_ros.analysis.rundir import new_run_dir
    from cartpend_ros.experiment import load_experiment
    from cartpend_ros.graph import run_experiment_graph

    limit = 10
    exp = load_experiment(PAPER, {'mode': 'realtime', 'dt': 0.01, 'duration': 4.0,
                                  'plant.missed_limit': limit, 'plant.safe_action': 'zero'})
    rundir = new_run_dir(tmp_path / 'run', exp.name)
    paused = threading.Event()

    def inject() -> None:
        # a 0.6 s pause at 100 Hz: 60 steps without a command, > missed_limit in a row
        wait_running(rundir, min_bytes=1)
        time.sleep(0.5)
        pid = signal_node(rundir, 'ismc_controller', signal.SIGSTOP)
        paused.set()
        time.sleep(0.6)
        os.killpg(os.getpgid(pid), signal.SIGCONT)

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    injector = threading.Thread(target=inject, daemon=True)
    injector.start()
    res = run_experiment_graph(exp, rundir, quiet=True)
    injector.join(10.0)
    assert paused.is_set()
    assert res.exit_code == 0, res.message
    msgs = check_readable(res.bag, dt_ns=exp.dt_ns)
    n = exp.n_steps()
    assert all(len(msgs[t]) == n for t in step_topics(msgs)), 'a late command was lost'
    status = [decode(d, '/plant/status').position for _, d in msgs['/plant/status']]
    labels = decode(msgs['/plant/status'][0][1], '/plant/status').name
    i = {name: labels.index(name) for name in ('missing', 'late', 'safe_action', 'step')}
    safe_steps = [int(s[i['step']]) for s in status if s[i['safe_action']] == 1.0]
    assert safe_steps, 'the safe action was never flagged on /plant/status'
    assert max(s[i['late']] + s[i['missing']] for s in status) >= limit
    assert status[-1][i['safe_action']] == 0.0, 'the plant did not leave the safe action'
    # the force applied during the safe action is zero (joint_states effort = force of k-1)
    applied = {t // exp.dt_ns: decode(d, '/joint_states').effort[0]
               for t, d in msgs['/joint_states']}
    flagged = [k for k in safe_steps[1:] if k + 1 in applied]
    assert flagged and all(applied[k + 1] == 0.0 for k in flagged)


# -- non-finite values -------------------------------------------------------------------------
@pytest.mark.parametrize(('node', 'sets'), [
    ('ismc_controller', ['ismc_controller.C=[1.0e+200, 1.0e+200, 1.0e+200, 1.0e+200]']),
    ('fdi_attacker', ['fdi_attacker.attack.type=scale', 'fdi_attacker.attack.magnitude=1.0e+308']),
])
def test_non_finite_values_stop_the_run(tmp_path: Path, node: str, sets: list[str]) -> None:
    rundir = tmp_path / 'run'
    extra = [a for s in sets for a in ('--set', s)]
    proc = start_run(rundir, *extra, duration=1.0)
    code, err, _ = finish(proc)
    assert code == 1, err
    assert f"error: node '{node}' exited with code 1" in err
    assert 'non-finite' in err
    assert 'Traceback' not in err
    assert_no_leftovers(rundir)
    check_readable(rundir / 'bag')  # finite /effort_cmd and /effort only
    assert (rundir / 'bag' / 'metadata.yaml').exists()


# -- signals to the supervisor ---------------------------------------------------------------
@pytest.mark.parametrize(('sig', 'expected'), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_to_the_supervisor_stops_gracefully(tmp_path: Path, sig: int,
                                                   expected: int) -> None:
    rundir = tmp_path / 'run'
    proc = start_run(rundir)
    wait_running(rundir)
    proc.send_signal(sig)
    code, err, took = finish(proc)
    assert code == expected, err
    assert 'interrupted' in err
    assert 'Traceback' not in err
    assert took < 15.0
    assert_no_leftovers(rundir)
    msgs = check_readable(rundir / 'bag')
    assert len(msgs['/joint_states']) > 100
    assert (rundir / 'bag' / 'metadata.yaml').exists()
