"""Seats for outside nodes (issue 13, item 4): ``cartpend run CONFIG --external NODE``.

The outside nodes are the examples (``examples/``: rclpy and standard messages only, no import
of this package), started as separate processes in the environment the run writes into its
run directory (``run.json``), with no handshake:

- the state-feedback controller in the seat of ``ismc_controller``, lockstep: the run table
  equals :func:`simulate` with ``ismc_controller.control: state_feedback`` (to 1e-9; measured
  bit for bit), ``/reference`` keeps coming from the graph, ``/ismc/state`` is NaN, said so;
- the same in realtime, with commands stamped 0 (any stamp is accepted there): it completes
  and tracks the reference;
- a plain forwarder in the seat of ``fdi_attacker``, lockstep: equal to ``simulate`` without
  an attack on the state columns, the attack column NaN;
- and, without ROS processes: the graph's counts with outside seats, bad ``--external`` input,
  the examples' imports.
"""

from __future__ import annotations

import ast
import contextlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cartpend_ros.core import topology
from cartpend_ros.core.topology import Graph

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'
EXAMPLES = ROOT / 'examples'
CLI = [sys.executable, '-m', 'cartpend_ros.cli']
STATE = ('x', 'theta', 'x_dot', 'theta_dot')
REFERENCE = ('x_ref', 'theta_ref', 'x_dot_ref', 'theta_dot_ref')
SEAT_WAIT_S = 120.0  # wall time for the run to write run.json (a loaded machine)
RUN_WAIT_S = 300.0


# -- without ROS processes ------------------------------------------------------------------
def test_an_outside_controller_counts_by_its_contract_and_sends_no_readiness() -> None:
    g = Graph.of(external=['ismc_controller'])
    assert g.peers() == {'fdi_attacker', 'recorder'}  # the plant waits for no token from it
    assert not g.ours('ismc_controller') and g.has('ismc_controller')
    assert g.contract('ismc_controller') == (['/joint_states'], ['/effort_cmd'])
    # the counts still hold: the outside node is one of the subscribers and the publisher
    assert g.expected_subscribers('/joint_states') == 3
    assert g.expected_publishers('/effort_cmd') == 1
    # /reference from the plant (a stand-in), /ismc/state optional: recorded, not required
    assert g.publishers('/reference') == ['plant']
    assert g.stands_in('plant') == (topology.REFERENCE,)
    assert g.expected_publishers('/ismc/state') == 0
    assert topology.ISMC_STATE in g.recorded() and topology.ISMC_STATE not in g.per_step()
    assert 'sliding_surface' in g.column_sources(4)  # NaN where it did not come
    assert Graph().stands_in('plant') == ()


def test_an_outside_attacker_needs_only_the_effort_path() -> None:
    g = Graph.of(external=['fdi_attacker'])
    assert g.contract('fdi_attacker') == (['/effort_cmd'], ['/effort'])
    assert g.expected_subscribers('/joint_states') == 2  # controller, recorder
    assert g.expected_subscribers('/effort_cmd') == 2  # the outside node, the recorder
    assert g.expected_publishers('/effort') == 1
    assert g.peers() == {'ismc_controller', 'recorder'}
    assert topology.ATTACK_SIGNAL not in g.per_step()
    assert 'attack' not in g.absent_columns(4)  # unknown, not "no attack" (0)
    # without an attacker an outside controller publishes /effort itself
    g = Graph.of(attacker=False, external=['ismc_controller'])
    assert g.contract('ismc_controller') == (['/joint_states'], ['/effort'])


def test_in_realtime_a_complete_bag_holds_what_an_outside_node_sent() -> None:
    g = Graph.of(external=['ismc_controller'])
    assert g.paced_outside() == {'/effort_cmd', '/effort', '/attack/signal'}
    realtime = [t.name for t in g.per_step(realtime=True)]
    assert realtime == [t.name for t in g.per_step() if t.name not in g.paced_outside()]
    assert '/joint_states' in realtime and '/reference' in realtime
    assert topology.EFFORT_CMD in g.per_step()  # lockstep: one per step, the plant waits
    assert Graph.of(external=['fdi_attacker']).paced_outside() == {'/effort'}
    assert Graph().paced_outside() == frozenset()
    assert Graph().per_step(realtime=True) == Graph().per_step()


def test_only_seats_with_a_contract_can_be_outside() -> None:
    with pytest.raises(ValueError, match='plant cannot be taken'):
        Graph.of(external=['plant'])
    with pytest.raises(ValueError, match='left out'):
        Graph.of(attacker=False, external=['fdi_attacker'])


@pytest.mark.parametrize(('args', 'match'), [
    (['--external', 'plant'], "argument --external: invalid choice: 'plant'"),
    (['--external', 'fdi_attacker', '--no-attacker'], '--external fdi_attacker and '
                                                      '--no-attacker'),
])
def test_bad_external_input_is_one_error_line_and_exit_2(tmp_path: Path, args: list[str],
                                                        match: str) -> None:
    out = tmp_path / 'run'
    proc = subprocess.run([*CLI, 'run', str(PAPER), *args, '--out', str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('error: ') and match in lines[0], lines
    assert not out.exists()


@pytest.mark.parametrize('example', sorted(EXAMPLES.glob('*.py')), ids=lambda p: p.name)
def test_the_examples_use_rclpy_and_standard_messages_only(example: Path) -> None:
    tree = ast.parse(example.read_text())
    roots = {(n.module or '').split('.')[0] for n in ast.walk(tree)
             if isinstance(n, ast.ImportFrom)}
    roots |= {a.name.split('.')[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
              for a in n.names}
    assert roots <= {'__future__', 'sys', 'pathlib', 'yaml', 'rclpy', 'sensor_msgs'}, roots


# -- real runs -------------------------------------------------------------------------------
def _start_run(rundir: Path, *args: str) -> subprocess.Popen[str]:
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return subprocess.Popen([*CLI, 'run', str(PAPER), '--out', str(rundir), *args], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _outside_env(rundir: Path, proc: subprocess.Popen[str]) -> dict[str, str]:
    """The environment run.json gives (written before the run waits for the seat)."""
    info = rundir / 'run.json'
    deadline = time.monotonic() + SEAT_WAIT_S
    while not info.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, 'no run.json'
        time.sleep(0.1)
    data = json.loads(info.read_text())
    env = {k: v for k, v in os.environ.items() if not k.startswith(('ROS_', 'FASTRTPS_',
                                                                     'FASTDDS_'))}
    env.update(data['environment'])
    assert data['environment']['ROS_DOMAIN_ID'] == str(data['domain_id'])
    return env


def _realtime_priority() -> None:
    """In the child: SCHED_FIFO as the graph's own nodes in realtime (rt_priority 50), if the
    system allows it; an outside node on a loaded machine would otherwise miss most steps."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))


def _seat_run(tmp_path: Path, example: str, run_args: list[str], node_args: list[str],
              realtime: bool = False) -> tuple[Path, str, str]:
    rundir = tmp_path / 'run'
    proc = _start_run(rundir, *run_args)
    outside = None
    node_out = ''
    try:
        env = _outside_env(rundir, proc)
        outside = subprocess.Popen([sys.executable, str(EXAMPLES / example), *node_args],
                                   env=env, cwd=ROOT, stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, text=True,
                                   preexec_fn=_realtime_priority if realtime else None)
        _, err = proc.communicate(timeout=RUN_WAIT_S)
        if proc.returncode == 0:  # the outside node ends once the plant has left
            node_out, _ = outside.communicate(timeout=60)
    finally:
        for p in (proc, outside):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    assert proc.returncode == 0, err
    assert outside.returncode == 0, node_out
    return rundir, err, node_out


def _table(rundir: Path) -> dict[str, np.ndarray]:
    from cartpend_ros.analysis.table import read_table

    return read_table(rundir / 'table.csv')


def _offline(rundir: Path) -> dict[str, np.ndarray]:
    from cartpend_ros.core.loop import simulate
    from cartpend_ros.experiment import load_experiment

    return simulate(load_experiment(rundir / 'config.yaml')).columns


@pytest.mark.ros
@pytest.mark.slow
def test_an_outside_state_feedback_controller_equals_simulate_in_lockstep(tmp_path: Path
                                                                           ) -> None:
    rundir, err, node_out = _seat_run(
        tmp_path, 'state_feedback_controller.py',
        ['--duration', '1.0', '--set', 'ismc_controller.control=state_feedback',
         '--external', 'ismc_controller'], [str(tmp_path / 'run' / 'config.yaml')])
    info = json.loads((rundir / 'run.json').read_text())
    assert f'ROS_DOMAIN_ID={info["domain_id"]}' in err
    assert err.index('ROS_DOMAIN_ID=') < err.index('outside ismc_controller: seen')
    # named from the DDS graph; 'unnamed yet' when its endpoints were discovered before its
    # node's name, 'stepping' when the loop began before the seat check (as for the attacker)
    assert re.search(r'outside ismc_controller: seen \((state_feedback_controller|unnamed yet|'
                     r'stepping)\)', err), err
    assert 'done: 1000 commands' in node_out, node_out
    got, want = _table(rundir), _offline(rundir)
    assert len(got['t']) == 1000
    for col in (*STATE, *REFERENCE, 'effort_cmd', 'effort', 'attack'):
        assert np.max(np.abs(got[col] - want[col])) <= 1e-9, col
    assert np.array_equal(got['x_ref'], want['x_ref'])  # the plant's reference model: same bits
    # no /ismc/state from the outside node: its columns are NaN, and the report says so
    assert np.all(np.isnan(got['sliding_surface'])) and np.all(np.isnan(got['w_hat_1']))
    assert '/ismc/state' in (rundir / 'report.md').read_text()
    # the record says that the controller's seat was not ours
    assert 'the seat(s) ismc_controller were held by outside node(s)' in \
        (rundir / 'report.md').read_text()


@pytest.mark.ros
@pytest.mark.slow
def test_an_outside_controller_runs_in_realtime_with_any_stamp(tmp_path: Path) -> None:
    rundir, _, _ = _seat_run(
        tmp_path, 'state_feedback_controller.py',
        ['--duration', '3.0', '--mode', 'realtime', '--set',
         'ismc_controller.control=state_feedback', '--external', 'ismc_controller'],
        [str(tmp_path / 'run' / 'config.yaml'), '--ros-args', '-p', 'stamp:=zero'],
        realtime=True)
    got = _table(rundir)
    n = len(got['t'])
    assert n == 3000
    # commands stamped 0 answered steps: the plant applied them (latency measured), and the
    # table's effort path holds what came (NaN where the outside node missed a step)
    arrived = np.isfinite(got['latency'])
    assert arrived.any() and np.all(got['latency'][arrived] > 0.0)
    assert np.isfinite(got['effort_cmd']).any()
    # closed loop: it tracks as the offline run does (measured on a loaded machine: 80 % of
    # the commands on time, the state within 0.004 of simulate's; a missed step holds the
    # last force, so the bound is loose)
    want = _offline(rundir)
    for col in STATE[:2]:
        assert np.all(np.isfinite(got[col])), col
        assert np.max(np.abs(got[col] - want[col])) < 0.1, col


@pytest.mark.ros
@pytest.mark.slow
def test_an_outside_forwarder_in_the_attacker_seat_equals_simulate(tmp_path: Path) -> None:
    rundir, err, _ = _seat_run(
        tmp_path, 'effort_forwarder.py',
        ['--duration', '1.0', '--set', 'fdi_attacker.attack.type=none', '--external',
         'fdi_attacker'], [])
    got, want = _table(rundir), _offline(rundir)
    for col in (*STATE, *REFERENCE, 'effort_cmd', 'effort', 'sliding_surface', 'w_hat_1'):
        assert np.max(np.abs(got[col] - want[col])) <= 1e-9, col
    assert np.all(np.isnan(got['attack']))  # the outside node sent no /attack/signal
    # named from the DDS graph, 'unnamed yet' when its endpoints were discovered before its
    # node's name (rmw's _NODE_NAME_UNKNOWN_), or 'stepping' when the plant had started
    # before the supervisor's next look (its counts already held: a loaded machine)
    assert re.search(r'outside fdi_attacker: seen \((effort_forwarder|unnamed yet|stepping)\)',
                     err), err
