"""Supervision faults through real processes (issue 18): hangs, orphans, signal storms.

- a SIGSTOP-ed plant (lockstep and realtime) or recorder ends the run, naming it;
- SIGKILL of the supervisor: every node ends by itself, the domain lease is held until the last
  of them is gone, and the bag is closed;
- a burst of SIGINTs to ``cartpend run`` stops the graph once, cleanly;
- a node started alone ends cleanly on SIGINT while it compiles and while it waits for peers.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_faults import (
    PAPER,
    ROOT,
    assert_no_leftovers,
    check_readable,
    finish,
    run_pids,
    signal_node,
    start_run,
    step_topics,
    wait_for,
    wait_running,
)

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _domain_of(pid: int) -> int:
    env = Path(f'/proc/{pid}/environ').read_bytes().split(b'\0')
    return int(next(e for e in env if e.startswith(b'ROS_DOMAIN_ID='))[14:])


# -- a stopped plant or recorder ---------------------------------------------------------------
@pytest.mark.parametrize(('node', 'mode'), [('plant', 'lockstep'), ('plant', 'realtime'),
                                            ('recorder', 'lockstep')])
def test_a_stopped_plant_or_recorder_ends_the_run(tmp_path: Path, node: str, mode: str) -> None:
    rundir = tmp_path / 'run'
    extra = ('--mode', 'realtime', '--set', 'dt=0.01', '--set', 'rt_priority=0') \
        if mode == 'realtime' else ()
    proc = start_run(rundir, *extra, duration=30.0)
    wait_running(rundir, min_bytes=1 if mode == 'realtime' else 600_000)
    signal_node(rundir, node, signal.SIGSTOP)
    code, err, _ = finish(proc, timeout=60.0)  # on main: never (plant) or after 32 s (recorder)
    assert code == 1, err
    assert f"error: node '{node}' hung (process stopped for" in err
    assert 'Traceback' not in err
    assert_no_leftovers(rundir)
    msgs = check_readable(rundir / 'bag', dt_ns=10_000_000 if mode == 'realtime' else 1_000_000)
    assert (rundir / 'bag' / 'metadata.yaml').exists()
    if node == 'recorder':
        # The plant was held back at step K (flow control) while the recorder was stopped;
        # every step it published before that is in the bag, none lost to the recorder's
        # transport meanwhile (the writers resend it before they go).
        held = int(re.search(r'at step (\d+)', err).group(1))  # type: ignore[union-attr]
        short = {t: len(msgs[t]) for t in step_topics(msgs) if len(msgs[t]) < held}
        assert not short, f'the plant published steps 0 ... {held - 1}; the bag holds {short}'
        assert 'missing in the middle' not in (rundir / 'logs' / 'recorder.log').read_text()


# -- the supervisor killed -------------------------------------------------------------------
def test_nodes_end_with_their_supervisor_and_hold_the_lease_until_then(tmp_path: Path) -> None:
    from cartpend_ros.core.errors import GraphError
    from cartpend_ros.graph import LOCK_DIR, allocate_domain

    rundir = tmp_path / 'run'
    proc = start_run(rundir, duration=30.0)
    wait_running(rundir)
    pids = run_pids(rundir)
    assert set(pids) == {'plant', 'ismc_controller', 'fdi_attacker', 'attack_detector',
                         'recorder'}
    domain = _domain_of(pids['plant'])
    # a stopped controller outlives the supervisor for a while: the lease must live with it
    signal_node(rundir, 'ismc_controller', signal.SIGSTOP)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=10)
    wait_for(lambda: set(run_pids(rundir)) == {'ismc_controller'}, 30.0,
             'every node but the stopped one to end with its supervisor')
    with pytest.raises(GraphError, match='no free ROS_DOMAIN_ID'):
        allocate_domain(LOCK_DIR, domain, domain).close()
    os.killpg(os.getpgid(pids['ismc_controller']), signal.SIGCONT)
    wait_for(lambda: not run_pids(rundir), 30.0, 'the last node to end')

    def free() -> bool:  # its descriptors close a moment after its command line is gone
        try:
            allocate_domain(LOCK_DIR, domain, domain).close()
        except GraphError:
            return False
        return True

    wait_for(free, 30.0, 'the lease to be free once the last node is gone')
    logs = (rundir / 'logs' / 'plant.log').read_text()
    assert 'Traceback' not in logs
    check_readable(rundir / 'bag')
    assert (rundir / 'bag' / 'metadata.yaml').exists()  # the recorder closed it on SIGTERM


# -- a burst of SIGINTs ----------------------------------------------------------------------
def test_a_burst_of_sigints_stops_the_graph_once(tmp_path: Path) -> None:
    rundir = tmp_path / 'run'
    proc = start_run(rundir)
    wait_running(rundir)
    for _ in range(4):
        proc.send_signal(signal.SIGINT)
        time.sleep(0.12)  # the probe's spacing (not a wait for a condition)
    code, err, _ = finish(proc)
    assert code == 130, err
    assert 'Traceback' not in err
    assert 'interrupted (SIGINT)' in err
    assert_no_leftovers(rundir)
    check_readable(rundir / 'bag')
    assert (rundir / 'bag' / 'metadata.yaml').exists()


# -- a node alone, interrupted -------------------------------------------------------------------
def _node_alone(tmp_path: Path, cache: Path) -> subprocess.Popen[str]:
    from cartpend_ros.graph import allocate_domain, graph_environment

    lease = allocate_domain()
    env = graph_environment(lease.domain_id)
    lease.close()  # nothing else runs in it: the node only waits for peers
    env['NUMBA_CACHE_DIR'] = str(cache)
    cmd = [sys.executable, '-m', 'cartpend_ros.nodes.plant', '--ros-args', '--params-file',
           str(PAPER)]
    return subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)


@pytest.mark.parametrize('when', ['compiling', 'waiting'])
def test_sigint_to_a_node_alone_ends_it_cleanly(tmp_path: Path, when: str) -> None:
    cache = tmp_path / 'numba'  # empty: the node compiles the core first
    cache.mkdir()
    log = tmp_path / 'plant.log'
    node = _node_alone(tmp_path, cache)
    try:
        if when == 'compiling':
            # the first compiled function is saved while the others still compile
            wait_for(lambda: any(cache.rglob('*.nbi')), 120.0, 'the compilation to begin')
        else:
            out = node.stdout
            assert out is not None
            seen: list[str] = []
            wait_for(lambda: (seen.append(out.readline()) or 'waiting for peers' in seen[-1]),
                     180.0, 'the node to wait for its peers')
        node.send_signal(signal.SIGINT)
        text, _ = node.communicate(timeout=30)
    finally:
        if node.poll() is None:
            os.killpg(node.pid, signal.SIGKILL)
            node.communicate()
    log.write_text(text)
    assert node.returncode == 0, text
    assert 'Traceback' not in text
    assert 'Exception' not in text
    assert 'fell too far behind' not in text
