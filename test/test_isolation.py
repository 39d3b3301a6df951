"""Isolation: a per-run ROS_DOMAIN_ID and localhost discovery, so concurrent runs never meet.

The domain leases are checked without ROS; two real lockstep graphs started at the same time
must each record exactly what the offline simulation computes (and so what each records alone).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cartpend_ros.core.errors import GraphError
from cartpend_ros.graph import allocate_domain, graph_environment

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'

_HOLD = '''
import sys, time
from pathlib import Path
from cartpend_ros.graph import allocate_domain
lease = allocate_domain(Path(sys.argv[1]), 5, 5)
print(lease.domain_id, flush=True)
sys.stdin.read()
'''

_RUN = '''
import json, sys
from cartpend_ros.analysis.rundir import new_run_dir
from cartpend_ros.experiment import load_experiment
from cartpend_ros.graph import run_experiment_graph
exp = load_experiment(sys.argv[1], {'duration': float(sys.argv[3])})
res = run_experiment_graph(exp, new_run_dir(sys.argv[2], exp.name), quiet=True)
print(json.dumps({'code': res.exit_code, 'message': res.message, 'domain': res.domain_id,
                  'bag': str(res.bag)}))
'''


# -- leases (no ROS) -----------------------------------------------------------------------------
def test_leases_in_one_process_are_distinct(tmp_path: Path) -> None:
    leases = [allocate_domain(tmp_path, 1, 3) for _ in range(3)]
    try:
        assert sorted(le.domain_id for le in leases) == [1, 2, 3]
        with pytest.raises(GraphError, match=r'no free ROS_DOMAIN_ID in 1\.\.3'):
            allocate_domain(tmp_path, 1, 3)
    finally:
        for le in leases:
            le.close()
    again = allocate_domain(tmp_path, 1, 3)  # released: free again
    again.close()


def test_a_lease_held_by_another_process_is_not_reused(tmp_path: Path) -> None:
    holder = subprocess.Popen([sys.executable, '-c', _HOLD, str(tmp_path)], text=True,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        assert holder.stdout is not None
        assert holder.stdout.readline().strip() == '5'
        with pytest.raises(GraphError, match='no free ROS_DOMAIN_ID'):
            allocate_domain(tmp_path, 5, 5)
    finally:
        holder.kill()  # a crashed run: its lock dies with it
        holder.wait()
    lease = allocate_domain(tmp_path, 5, 5)
    assert lease.domain_id == 5
    lease.close()


def test_the_profiles_durations_are_valid_fast_dds_durations() -> None:
    """Every <nanosec> of the run's profile is below one second (an invalid one makes Fast DDS
    spin at full CPU before any node starts), and durations split into seconds and the rest."""
    import xml.etree.ElementTree as ET

    from cartpend_ros.graph.dds import HEARTBEAT_MS, PROFILE_XML, duration_xml

    assert duration_xml(100) == '<sec>0</sec><nanosec>100000000</nanosec>'
    assert duration_xml(3000) == '<sec>3</sec><nanosec>0</nanosec>'
    assert duration_xml(1500) == '<sec>1</sec><nanosec>500000000</nanosec>'
    with pytest.raises(ValueError, match='-1 ms'):
        duration_xml(-1)
    nanos = [int(e.text or '') for e in ET.fromstring(PROFILE_XML).iter()
             if e.tag.endswith('nanosec')]
    assert nanos and all(0 <= n < 1_000_000_000 for n in nanos)
    assert duration_xml(HEARTBEAT_MS) in PROFILE_XML


def test_graph_environment_is_local_and_per_run(tmp_path: Path) -> None:
    from cartpend_ros.graph.dds import PROFILE_ENV, write_profile

    profile = write_profile(tmp_path)
    env = graph_environment(42, base={'PATH': '/usr/bin'}, profile=profile)
    assert env['ROS_DOMAIN_ID'] == '42'
    # the profile confines the transports; rmw's LOCALHOST range would add built-in ones back
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
    assert all(env[v] == str(profile) for v in PROFILE_ENV)
    for user in ('LOCALHOST', 'SUBNET'):
        env = graph_environment(42, base={'ROS_AUTOMATIC_DISCOVERY_RANGE': user,
                                          'ROS_LOCALHOST_ONLY': '1'}, profile=profile)
        assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
        assert 'ROS_LOCALHOST_ONLY' not in env
    text = profile.read_text()
    assert '<useBuiltinTransports>false</useBuiltinTransports>' in text
    assert 'Multicast' not in text
    import xml.etree.ElementTree as ET

    addresses = {e.text for e in ET.fromstring(text).iter() if e.tag.endswith('address')}
    assert addresses == {'127.0.0.1'}


def test_the_profile_carries_data_over_shared_memory() -> None:
    """User data goes over SHM: no default unicast locator list (one of UDP locators alone
    leaves the SHM transport without a data locator: until 2026-12-24 every message went over
    UDP loopback), the SHM transport given to the participant, with Fast DDS's own port and
    segment sizes (larger ones slow a writer down while a reader stalls:
    ``python bench/stalled_reader.py``)."""
    import xml.etree.ElementTree as ET

    from cartpend_ros.graph.dds import PROFILE_XML

    root = ET.fromstring(PROFILE_XML)
    assert not [e for e in root.iter() if e.tag.endswith('defaultUnicastLocatorList')]
    shm = [d for d in root.iter() if d.tag.endswith('transport_descriptor')
           and any(e.tag.endswith('type') and e.text == 'SHM' for e in d)]
    assert len(shm) == 1
    assert {e.tag.split('}')[-1] for e in shm[0]} == {'transport_id', 'type'}
    used = [e.text for e in root.iter() if e.tag.endswith('transport_id')]
    assert used.count('cartpend_shm') == 2  # declared and given to the participant


def test_a_runs_lease_outlasts_every_silence_its_watchdogs_wait_out(tmp_path: Path) -> None:
    """A participant silent for its lease is dropped by its peers, and what they published
    meanwhile is lost to it (test below): a run's lease is LEASE_MARGIN_S beyond the plant's
    longest wait (hence beyond the supervisor's stopped-node limit and the recorder's silence
    limit), never below Fast DDS's 20 s, and it is what the profile written for the run says."""
    import xml.etree.ElementTree as ET

    from cartpend_ros.experiment import load_experiment
    from cartpend_ros.graph.dds import LEASE_MARGIN_S, LEASE_MS, lease_ms, write_profile
    from cartpend_ros.graph.run import STOPPED_MIN_S, plant_silence_limit
    from cartpend_ros.nodes.common import RECORDER_SILENT_MIN_S

    assert lease_ms(0.0) == LEASE_MS == 20_000
    assert lease_ms(47.0) == 57_000 and lease_ms(47.0001) == 57_001
    for effort_timeout in (0.05, 2.0, 30.0, 3600.0):
        exp = load_experiment(PAPER, {'plant.effort_timeout': effort_timeout})
        lease_s = lease_ms(plant_silence_limit(exp)) / 1000.0
        assert lease_s >= plant_silence_limit(exp) + LEASE_MARGIN_S
        assert lease_s > STOPPED_MIN_S + effort_timeout
        assert lease_s > max(RECORDER_SILENT_MIN_S, 5.0 * effort_timeout)
    root = ET.fromstring(write_profile(tmp_path, 57_000).read_text())
    (dur,) = [e for e in root.iter() if e.tag.endswith('leaseDuration')]
    assert [(e.tag.split('}')[-1], e.text) for e in dur] == [('sec', '57'), ('nanosec', '0')]


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('lease', ['run', 'fast_dds_default'])
def test_a_reader_stopped_beyond_fast_dds_lease_gets_everything_under_the_runs(lease: str
                                                                               ) -> None:
    """A reader stopped (SIGSTOP) for 25 s and then resumed, its writer publishing meanwhile
    (reliable, keep-all, as the graph's data): under the lease a run gives its participants it
    receives every message; under Fast DDS's 20 s its writer drops it at 20 s, and the messages
    of the gap never arrive (what made a recorder stopped that long lose a run)."""
    sys.path.insert(0, str(ROOT / 'bench'))
    import stalled_reader

    variant = 'run_lease' if lease == 'run' else 'profile'
    sent, got = stalled_reader.resume(stalled_reader.profile_text(variant), 25.0)
    assert sent == 4800
    if lease == 'run':
        assert got == sent
    else:
        assert got < sent - 1000, got


# -- two graphs at once --------------------------------------------------------------------------
def _decoded(bag: Path) -> dict[str, list[str]]:
    """topic -> the repr of every decoded message (NaN-safe comparison), but /plant/status."""
    from test_faults import decode, read_messages

    out = {}
    for topic, msgs in read_messages(bag).items():
        if topic == '/plant/status':  # carries the run's identity
            continue
        out[topic] = [f'{t} {decode(d, topic)!r}' for t, d in msgs]
    return out


def _columns(bag: Path) -> dict[str, np.ndarray]:
    from test_faults import decode, read_messages

    msgs = read_messages(bag)

    def field(topic: str, attr: str, i: int) -> np.ndarray:
        return np.array([getattr(decode(d, topic), attr)[i] for _, d in msgs[topic]])

    cols = {'x': field('/joint_states', 'position', 0),
            'theta': field('/joint_states', 'position', 1),
            'x_dot': field('/joint_states', 'velocity', 0),
            'theta_dot': field('/joint_states', 'velocity', 1),
            'x_ref': field('/reference', 'position', 0),
            'theta_ref': field('/reference', 'position', 1),
            'effort_cmd': field('/effort_cmd', 'effort', 0),
            'effort': field('/effort', 'effort', 0),
            'attack': field('/attack/signal', 'position', 0),
            'sliding_surface': field('/ismc/state', 'position', 0)}
    for i in range(4):
        cols[f'w_hat_{i + 1}'] = field('/ismc/state', 'position', 1 + i)
    return cols


@pytest.mark.ros
@pytest.mark.slow
def test_two_concurrent_lockstep_runs_do_not_meet(tmp_path: Path) -> None:
    from cartpend_ros.core.loop import simulate
    from cartpend_ros.experiment import load_experiment

    duration = 1.5
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    procs = [subprocess.Popen([sys.executable, '-c', _RUN, str(PAPER), str(tmp_path / f'r{i}'),
                               repr(duration)], env=env, cwd=ROOT, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for i in range(2)]
    results = []
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
        results.append(json.loads(out.strip().splitlines()[-1]))
    for r in results:
        assert r['code'] == 0, r['message']
    assert results[0]['domain'] != results[1]['domain']
    bags = [Path(r['bag']) for r in results]
    a, b = (_decoded(bag) for bag in bags)
    # the experiment each recorder records names its own bag (recorder.output), and only that
    for d, bag in ((a, bags[0]), (b, bags[1])):
        assert all(str(bag) in m for m in d['/experiment'])
        d['/experiment'] = [m.replace(str(bag), '<bag>') for m in d['/experiment']]
    assert a == b
    exp = load_experiment(PAPER, {'duration': duration})
    n = exp.n_steps()
    sim = simulate(exp).columns
    for bag in bags:
        cols = _columns(bag)
        for name, values in cols.items():
            assert len(values) == n, name
            np.testing.assert_array_equal(values, sim[name][:n], err_msg=name)
    try:  # the project's reader gives the same run table
        from cartpend_ros.analysis.bag import read_bag
    except ImportError:
        return
    tables = [read_bag(bag).columns for bag in bags]
    for name in ('t', 'x', 'theta', 'effort', 'w_hat_1'):
        np.testing.assert_array_equal(tables[0][name], tables[1][name], err_msg=name)
        np.testing.assert_array_equal(tables[0][name], sim[name][:n], err_msg=name)
