"""Isolation through real processes (issue 18): loopback only, and a run identity.

- no process of a run (supervisor and nodes) has a socket bound to a non-loopback address, and
  every node receives its data on a shared-memory port;
- a status of another run in the same domain (done, error: an orphan's latched one, or a
  forged one) neither ends the run nor reaches its bag;
- a node killed while another graph runs on the machine leaves no shared-memory file that
  nobody holds (a port file another run's process holds is that run's, and stays).
"""

from __future__ import annotations

import ipaddress
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from test_faults import (
    PAPER,
    ROOT,
    assert_no_leftovers,
    check_readable,
    decode,
    env,
    finish,
    run_pids,
    shm_in_use,
    shm_of,
    start_run,
    wait_for,
    wait_running,
)

pytestmark = [pytest.mark.ros, pytest.mark.slow]


# -- sockets ---------------------------------------------------------------------------------
def _socket_inodes(pid: int) -> set[int]:
    out = set()
    for fd in os.listdir(f'/proc/{pid}/fd'):
        try:
            target = os.readlink(f'/proc/{pid}/fd/{fd}')
        except OSError:
            continue
        if target.startswith('socket:['):
            out.add(int(target[8:-1]))
    return out


def _address(hex_addr: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    raw = bytes.fromhex(hex_addr)
    if len(raw) == 4:
        return ipaddress.IPv4Address(raw[::-1])
    # /proc/net/*6: four 32-bit words, each in host (little-endian) order
    return ipaddress.IPv6Address(b''.join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))


def bound_addresses(pid: int) -> list[tuple[str, str, int]]:
    """(protocol, local address, port) of every inet socket process ``pid`` holds."""
    mine = _socket_inodes(pid)
    out = []
    for proto in ('udp', 'udp6', 'tcp', 'tcp6'):
        try:
            lines = Path(f'/proc/{pid}/net/{proto}').read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if int(f[9]) in mine:
                host, port = f[1].split(':')
                out.append((proto, str(_address(host)), int(port, 16)))
    return out


def test_a_run_listens_on_loopback_only(tmp_path: Path) -> None:
    rundir = tmp_path / 'run'
    proc = start_run(rundir, duration=30.0)
    try:
        wait_running(rundir)
        pids = {'supervisor': proc.pid, **run_pids(rundir)}
        assert len(pids) == 6  # the supervisor and its five nodes
        sockets = {name: bound_addresses(pid) for name, pid in pids.items()}
        ports = {name: sorted(f.name for f in shm_of(pid) if f.name.startswith('fastrtps_port')
                              and f.name.endswith('_el'))
                 for name, pid in pids.items() if name != 'supervisor'}
    finally:
        proc.send_signal(signal.SIGINT)
        finish(proc)
    assert all(sockets.values()), f'a process of the run holds no socket: {sockets}'
    outside = {name: [s for s in socks if not ipaddress.ip_address(s[1]).is_loopback]
               for name, socks in sockets.items()}
    assert not any(outside.values()), f'sockets bound beyond loopback: {outside}'
    # the data goes over shared memory: every node listens on a port of its own (a profile
    # with a default unicast locator list of UDP locators alone left SHM out of the data)
    assert all(ports.values()), f'a node listens on no shared-memory port: {ports}'
    assert_no_leftovers(rundir)


# -- another run's status ----------------------------------------------------------------------
_FORGER = '''
import sys, time
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from cartpend_ros.core import topology
rclpy.init()
node = rclpy.create_node('forger')
qos = QoSProfile(depth=16, durability=DurabilityPolicy.TRANSIENT_LOCAL)
pub = node.create_publisher(JointState, topology.PLANT_STATUS.name, qos)
labels = list(topology.PLANT_STATUS.layout.names)
values = {'step': 500.0, 'n_steps': 500.0, 'done': 1.0, 'error': 1.0, 'run': 12345.0}
msg = JointState(name=labels, position=[values.get(n, 0.0) for n in labels])
pub.publish(msg)  # latched, as an orphan's done
while pub.get_subscription_count() < 2:
    rclpy.spin_once(node, timeout_sec=0.05)
print('matched', flush=True)
while True:
    pub.publish(msg)
    rclpy.spin_once(node, timeout_sec=0.1)
'''


def test_another_runs_status_is_ignored(tmp_path: Path) -> None:
    """The run's domain is made predictable (every other ID held in a private lock directory);
    a process on it publishes a latched status with done = 1 and error = 1 under another run
    identity while the run runs."""
    from cartpend_ros.graph import allocate_domain, graph_environment

    # a domain no other run on the machine uses (held: none takes it meanwhile), and in a
    # private lock directory every other one, so the run can only get that one
    shared = allocate_domain()
    domain = shared.domain_id
    locks = tmp_path / 'locks'
    locks.mkdir()
    held = [allocate_domain(locks, d, d) for d in range(1, 102) if d != domain]
    held.append(shared)
    forger = subprocess.Popen([sys.executable, '-c', _FORGER], cwd=ROOT, text=True,
                              env=graph_environment(domain), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, start_new_session=True)
    rundir = tmp_path / 'run'
    try:
        run_env = {**env(), 'CARTPEND_LOCK_DIR': str(locks)}
        cmd = [sys.executable, '-m', 'cartpend_ros.cli', 'run', str(PAPER), '--duration', '3',
               '--out', str(rundir)]
        proc = subprocess.Popen(cmd, env=run_env, cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        code, err, _ = finish(proc, timeout=120.0)
        assert forger.poll() is None, forger.communicate()[1]
    finally:
        os.killpg(forger.pid, signal.SIGKILL)
        out, ferr = forger.communicate()
        for le in held:
            le.close()
    assert 'matched' in out, f'the forger never met the run: {ferr}'
    assert code == 0, err
    assert_no_leftovers(rundir)
    msgs = check_readable(rundir / 'bag')
    assert len(msgs['/joint_states']) == 3000
    runs = {decode(d, '/plant/status').position[-1] for _, d in msgs['/plant/status']}
    assert 12345.0 not in runs and len(runs) == 1, runs
    assert 'status message(s) of another run dropped' in \
        (rundir / 'logs' / 'recorder.log').read_text()


# -- shared memory while another graph runs ---------------------------------------------------
def test_sigkill_node_while_another_graph_runs(tmp_path: Path) -> None:
    other = start_run(tmp_path / 'other', duration=60.0)
    try:
        wait_running(tmp_path / 'other', min_bytes=1)
        rundir = tmp_path / 'run'
        proc = start_run(rundir)
        wait_running(rundir)
        pid = run_pids(rundir)['fdi_attacker']
        files = shm_of(pid)
        os.killpg(os.getpgid(pid), signal.SIGKILL)
        code, err, _ = finish(proc)
        assert code == 1, err
        assert "error: node 'fdi_attacker' was killed by SIGKILL" in err
        assert_no_leftovers(rundir)
        assert files
        # left behind = still there and nobody's: a port file the other run holds is its own
        left = sorted(str(f) for f in files if f.exists() and not shm_in_use(f))
        assert not left, f'shared-memory files of the killed node left behind: {left}'
    finally:
        other.send_signal(signal.SIGINT)
        finish(other, timeout=60.0)
    wait_for(lambda: not run_pids(tmp_path / 'other'), 30.0, 'the other run to end')


# -- another run's recorder progress ------------------------------------------------------------
_PROGRESS_FORGER = '''
import sys, time
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Int64MultiArray
from cartpend_ros.core import topology
run = int(sys.argv[1])
rclpy.init()
node = rclpy.create_node('progress_forger')
at = topology.PLANT_STATUS.layout.index
seen = {'step': -1, 'at': time.monotonic()}
def on_status(msg):
    if msg.position[at('run')] == float(run) and msg.position[at('step')] > seen['step']:
        seen['step'], seen['at'] = int(msg.position[at('step')]), time.monotonic()
node.create_subscription(JointState, topology.PLANT_STATUS.name, on_status,
                         QoSProfile(depth=5000, durability=DurabilityPolicy.TRANSIENT_LOCAL))
pub = node.create_publisher(Int64MultiArray, topology.PROGRESS.name,
                            QoSProfile(depth=16, durability=DurabilityPolicy.TRANSIENT_LOCAL))
while pub.get_subscription_count() < 1:  # the plant
    rclpy.spin_once(node, timeout_sec=0.05)
print('matched', flush=True)
sys.stdin.readline()  # the recorder is stopped now

def spin(seconds, data=None):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if data is not None:
            pub.publish(Int64MultiArray(data=data))
        rclpy.spin_once(node, timeout_sec=0.05)

def until_held(data=None):
    """until the plant's step has not moved for 6 s (with the recorder stopped, a writer to it
    slows down once its shared-memory port is full: steps come in bursts)"""
    seen['at'] = time.monotonic()
    while seen['step'] < 0 or time.monotonic() - seen['at'] < 6.0:
        spin(0.1, data)
    return seen['step']

held = until_held()
print('held', held, flush=True)
spin(3.0, [10**9, run + 1])  # "everything recorded", of another run
print('foreign', seen['step'], flush=True)
own = held + 500  # of this run: the plant goes on until it is 1000 steps ahead again
print('own', until_held([own, run]), own, flush=True)
'''


def test_another_runs_progress_does_not_release_a_held_plant(tmp_path: Path) -> None:
    """The recorder is stopped, so the plant holds back (lockstep flow control); a process on
    the run's domain then publishes /recorder/progress saying everything is recorded, under
    another run identity: the plant stays where it is. The same progress under the run's own
    identity releases it (the forger is heard), and once the recorder goes on the run ends 0."""
    import yaml

    rundir = tmp_path / 'run'
    # a stopped recorder is named after STOPPED_MIN_S + plant.effort_timeout: room for the probe
    proc = start_run(rundir, '--set', 'plant.effort_timeout=30', duration=20.0)
    forger = None
    try:
        wait_running(rundir)
        pids = run_pids(rundir)
        params = yaml.safe_load((rundir / 'logs' / 'graph_params.yaml').read_text())
        run_id = int(params['/**']['ros__parameters']['graph.run_id'])
        environ = Path(f'/proc/{pids["plant"]}/environ').read_bytes().split(b'\0')
        plant_env = dict(e.decode().split('=', 1) for e in environ if b'=' in e)
        forger = subprocess.Popen([sys.executable, '-c', _PROGRESS_FORGER, str(run_id)],
                                  cwd=ROOT, text=True, env=plant_env, stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  start_new_session=True)
        assert forger.stdout is not None and forger.stdin is not None
        assert forger.stdout.readline().strip() == 'matched', forger.communicate()[1]
        os.killpg(os.getpgid(pids['recorder']), signal.SIGSTOP)
        forger.stdin.write('go\n')
        forger.stdin.flush()
        out, ferr = forger.communicate(timeout=120.0)
        os.killpg(os.getpgid(pids['recorder']), signal.SIGCONT)
        code, err, _ = finish(proc, timeout=180.0)
    finally:
        if forger is not None and forger.poll() is None:
            os.killpg(forger.pid, signal.SIGKILL)
            forger.communicate()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    words = dict((line.split()[0], line.split()[1:]) for line in out.splitlines())
    assert {'held', 'foreign', 'own'} <= words.keys(), (out, ferr)
    held, foreign = int(words['held'][0]), int(words['foreign'][0])
    own_step, own = int(words['own'][0]), int(words['own'][1])
    assert foreign == held, f'released by another run\'s progress: step {held} -> {foreign}'
    assert own_step > held + 1000, f'the run\'s own progress ({own}) did not release the plant'
    assert code == 0, err
    assert_no_leftovers(rundir)
    assert 'of another run' in (rundir / 'logs' / 'plant.log').read_text()
    msgs = check_readable(rundir / 'bag')
    assert len(msgs['/joint_states']) == 20000
