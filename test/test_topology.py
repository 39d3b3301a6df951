"""core/topology.py: the graph declared once, and what derives from it (no ROS needed)."""

from __future__ import annotations

import itertools
import math

import pytest

from cartpend_ros.core import topology
from cartpend_ros.core.columns import DETECTOR_COLUMNS, table_columns
from cartpend_ros.core.topology import Graph

# attacker, recorder, supervised, detector
COMBOS = list(itertools.product((True, False), repeat=4))


def _legacy_counts(a: bool, r: bool, s: bool, d: bool) -> dict[tuple[str, str], int]:
    """The readiness counts the nodes used to set by hand (attacker A, recorder R,
    supervisor S), with the attack detector D: the oracle the derived counts must reproduce."""
    A, R, S, D = int(a), int(r), int(s), int(d)
    cmd = '/effort_cmd' if a else '/effort'
    out = {
        ('pub', '/joint_states'): 1 + A + D + R, ('pub', '/clock'): R,
        ('pub', '/plant/status'): R + S, ('sub', '/effort'): 1,
        ('pub', '/reference'): A + D + R, ('pub', cmd): 1 + D + R,
        ('pub', '/ismc/state'): D + R, ('sub', '/joint_states'): 1,
    }
    if a:
        out |= {('pub', '/effort'): 1 + R, ('pub', '/attack/signal'): R,
                ('sub', '/reference'): 1, ('sub', '/effort_cmd'): 1}
    if d:  # the detector hears the command where the controller publishes it
        out |= {('pub', '/detector/residual'): R, ('pub', '/detector/alarm'): R,
                ('sub', '/reference'): 1, ('sub', '/ismc/state'): 1, ('sub', cmd): 1}
    return out


@pytest.mark.parametrize(('a', 'r', 's', 'd'), COMBOS)
def test_readiness_counts_equal_the_hand_set_ones_for_every_subset(a, r, s, d) -> None:
    g = Graph.of(attacker=a, recorder=r, supervised=s, detector=d)
    for (side, name), want in _legacy_counts(a, r, s, d).items():
        got = g.expected_subscribers(name) if side == 'pub' else g.expected_publishers(name)
        assert got == want, (side, name, a, r, s, d)


@pytest.mark.parametrize(('a', 'r', 's', 'd'), COMBOS)
def test_the_recorder_records_every_topic_with_a_publisher(a, r, s, d) -> None:
    g = Graph.of(attacker=a, recorder=r, supervised=s, detector=d)
    names = [t.name for t in g.recorded()]
    want = ['/joint_states', '/clock', '/reference', '/effort_cmd', '/effort', '/plant/state',
            '/attack/signal', '/ismc/state', '/detector/residual', '/detector/alarm',
            '/plant/status']
    if not a:
        want = [t for t in want if t not in ('/effort_cmd', '/attack/signal')]
    if not d:
        want = [t for t in want if not t.startswith('/detector/')]
    assert names == want
    assert [t.name for t in g.per_step()] == want[:-1]
    # the handshake and the flow control are not recorded
    assert topology.READY not in g.recorded() and topology.PROGRESS not in g.recorded()


def test_leaving_the_attacker_out_remaps_the_controller_onto_effort() -> None:
    g = Graph.of(attacker=False)
    assert g.remap_args('ismc_controller') == ['-r', 'effort_cmd:=effort']
    assert g.remap_args('plant') == [] and Graph().remap_args('ismc_controller') == []
    assert g.publishers('/effort') == ['ismc_controller']
    assert g.publishers('/effort_cmd') == []
    assert g.peers() == {'ismc_controller', 'attack_detector', 'recorder'}
    assert Graph().peers() == {'ismc_controller', 'fdi_attacker', 'attack_detector', 'recorder'}
    assert g.subscribers('/effort') == ['attack_detector', 'recorder', 'plant']
    assert g.subscribers('/effort_cmd') == []


def test_the_detector_hears_the_state_the_controller_hears() -> None:
    """The detector subscribes to the controller's input (a hop added before the controller
    must move the detector with it) and to everything it sends."""
    c, d = topology.CONTROLLER.name, topology.DETECTOR.name
    state_in = [t.name for t in topology.TOPICS if c in t.subscribers and t.kind == 'step'
                and t.hop is None]
    assert state_in == [topology.JOINT_STATES.name]
    heard = {t.name for t in topology.TOPICS if d in t.subscribers and t.kind == 'step'
             and t.hop is None}
    sent = {t.name for t in topology.TOPICS if c in t.publishers and t.kind == 'step'}
    assert heard == {*state_in, *sent}
    # the sensor hop moves both (issue 14): they read /joint_states_attacked, not the sensors
    hop = topology.JOINT_STATES_ATTACKED
    assert hop.hop is not None and c in hop.hop[1] and d in hop.hop[1]
    g = Graph.of(sensing=True)
    assert {c, d} <= set(g.subscribers(hop.name))
    assert not {c, d} & set(g.subscribers(topology.JOINT_STATES.name))
    for node in (c, d):
        assert g.remap_args(node)[-2:] == ['-r', 'joint_states:=joint_states_attacked']
    assert Graph.of(attacker=False, sensing=True).subscribers(hop.name) == []
    assert Graph.of(detector=False).peers() == {'ismc_controller', 'fdi_attacker', 'recorder'}


@pytest.mark.parametrize('n', [1, 4, 9])
@pytest.mark.parametrize('attacker', [True, False])
def test_every_table_column_has_one_source(n, attacker) -> None:
    g = Graph.of(attacker=attacker)
    sources, absent = g.column_sources(n), g.absent_columns(n)
    assert set(sources) | set(absent) == set(table_columns(n)[1:])  # t is k dt
    assert not set(sources) & set(absent)
    src = {c: (t.name, col.field, col.name) for c, (t, col) in sources.items()}
    assert src['x'] == ('/plant/state', 'position', 'cart_slider')
    assert src['x_meas'] == ('/joint_states', 'position', 'cart_slider')
    assert src['saturated'] == ('/plant/state', 'effort', 'pendulum_joint')
    assert src['theta_dot_ref'] == ('/reference', 'velocity', 'pendulum_joint')
    assert src[f'w_hat_{n}'] == ('/ismc/state', 'position', f'w_hat_{n}')
    if attacker:
        assert src['effort_cmd'] == ('/effort_cmd', 'effort', 'cart_slider')
        assert src['attack'] == ('/attack/signal', 'position', 'sigma') and not absent
        assert src['alarm_cusum'] == ('/detector/alarm', 'position', 'cusum')
        assert src['detector_z'] == ('/detector/residual', 'position', 'z')
    else:  # interfaces.md: without an attacker effort_cmd = effort and attack = 0
        assert src['effort_cmd'] == ('/effort', 'effort', 'cart_slider')
        assert absent == {'attack': 0.0, 'attack_active': 0.0}


def test_a_topic_without_a_publisher_gives_nan_columns_unless_declared() -> None:
    assert math.isnan(topology.ISMC_STATE.absent)
    assert topology.ATTACK_SIGNAL.absent == 0.0


@pytest.mark.parametrize('a', [True, False])
@pytest.mark.parametrize('d', [True, False])
def test_a_bag_tells_which_seats_were_taken(a, d) -> None:
    g = Graph.of(attacker=a, recorder=True, supervised=False, detector=d)
    assert Graph.from_recorded(t.name for t in g.recorded()) == g


def test_layouts_labels_and_lookups() -> None:
    status = topology.PLANT_STATUS.layout
    assert status is not None and status.index('done') == 2
    state = topology.ISMC_STATE.layout
    assert state is not None
    assert state.expand(3).names[1:4] == ('w_hat_1', 'w_hat_2', 'w_hat_3')
    assert state.expand(3).position == 9
    assert topology.topic('/effort') is topology.EFFORT
    assert topology.node('plant') is topology.PLANT
    with pytest.raises(KeyError, match='/nope'):
        topology.topic('/nope')
    with pytest.raises(ValueError, match='plant cannot be left out'):
        Graph(frozenset({'ismc_controller'}))


def test_the_readme_topic_table_is_generated_from_the_declaration() -> None:
    from cartpend_ros.core.topic_docs import topic_table

    table = topic_table()
    for t in topology.TOPICS:
        assert f'`{t.name}`' in table
    assert '| `/effort` | sensor_msgs/JointState | reliable, keep-all | attacker → plant, ' \
           'recorder | yes |' in table
    assert 'every node → every node' in table  # /graph/ready: readiness and announcements
    assert 'w_hat_1 … w_hat_n' in table


def test_without_the_detector_its_columns_are_nan() -> None:
    absent = Graph.of(detector=False).absent_columns(4)
    assert set(absent) == set(DETECTOR_COLUMNS) and all(math.isnan(v) for v in absent.values())
