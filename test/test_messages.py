"""nodes/messages.py: the fixed-layout CDR codec the nodes use instead of rclpy message objects.

The bytes must be exactly what rclpy puts on the wire, so that the bag holds standard messages
that rclpy, rosbags and mcap readers decode to the same values.
"""

from __future__ import annotations

import math

import pytest

pytest.importorskip('rclpy')

from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from cartpend_ros.core import topology
from cartpend_ros.nodes.messages import (
    FixedJointState,
    clock_bytes,
    codec,
    decode_joint_state,
    raw_stamp_ns,
)

JOINTS = list(topology.JOINTS)
# every declared JointState layout, the controller's state for 4 and 9 weights
DECLARED = [(t, n) for t in topology.TOPICS if t.layout is not None
            for n in ((4, 9) if topology.W_HAT in t.layout.names else (0,))]
LAYOUTS = [(list(t.layout.expand(n).names), (t.layout.expand(n).position,
                                             t.layout.expand(n).velocity,
                                             t.layout.expand(n).effort))
           for t, n in DECLARED]
T_NS = 1_234_567_891_234


def _values(counts: tuple[int, int, int]) -> list[list[float]]:
    return [[(-1.0) ** i * (0.1 * i + 1.0) / 3.0 for i in range(c)] for c in counts]


@pytest.mark.parametrize(('names', 'counts'), LAYOUTS)
def test_encoded_bytes_decode_to_the_values_with_rclpy_and_rosbags(names, counts) -> None:
    layout = FixedJointState(names, *counts)
    vals = _values(counts)
    data = layout.encode(T_NS, *vals)
    store = get_typestore(Stores.ROS2_JAZZY)
    for msg in (deserialize_message(data, JointState),
                store.deserialize_cdr(data, 'sensor_msgs/msg/JointState')):
        assert list(msg.name) == names
        assert [list(msg.position), list(msg.velocity), list(msg.effort)] == vals
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1234, 567_891_234)
    assert raw_stamp_ns(data) == T_NS
    assert layout.decode(data) == (T_NS, *map(tuple, vals))


@pytest.mark.parametrize(('names', 'counts'), LAYOUTS)
def test_decode_reads_an_rclpy_message_of_the_same_shape(names, counts) -> None:
    layout = FixedJointState(names, *counts)
    vals = _values(counts)
    msg = JointState()
    msg.name = names
    msg.position, msg.velocity, msg.effort = vals
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1234, 567_891_234
    assert decode_joint_state(layout, serialize_message(msg)) == (T_NS, *map(tuple, vals))


@pytest.mark.parametrize(('topic', 'n'), DECLARED, ids=[f'{t.name}-{n}' for t, n in DECLARED])
def test_codec_bytes_equal_serialize_message_for_every_declared_layout(topic, n) -> None:
    layout = topic.layout.expand(n)
    counts = (layout.position, layout.velocity, layout.effort)
    vals = _values(counts)
    msg = JointState()
    msg.name = list(layout.names)
    msg.position, msg.velocity, msg.effort = vals
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1234, 567_891_234
    fixed = codec(topic, n)
    ours, theirs = bytearray(fixed.encode(T_NS, *vals)), bytearray(serialize_message(msg))
    # serialize_message's buffer runs up to 8 bytes past the message (Fast DDS's size bound,
    # uninitialized), and it leaves the alignment bytes uninitialized; ours are zero
    assert 0 <= len(theirs) - len(ours) <= 8
    del theirs[len(ours):]
    for i in fixed.padding:
        assert ours[i] == 0
        ours[i] = theirs[i] = 0
    assert ours == theirs


def test_the_declared_labels_are_the_published_ones() -> None:
    assert list(topology.ISMC_STATE.layout.expand(2).names) == [
        'S', 'w_hat_1', 'w_hat_2', 'delta_r_hat', 'lambda_min_M', 'tau_1', 'tau_2', 'tau_3']
    assert codec(topology.ATTACK_SIGNAL).counts == (2, 0, 0)
    with pytest.raises(ValueError, match='/clock'):
        codec(topology.CLOCK_TOPIC)


def test_another_shape_is_not_misread() -> None:
    layout = FixedJointState(JOINTS, 2, 2, 2)
    other = FixedJointState(['cart', 'pendulum_joint'], 2, 2, 2).encode(5, (1.0, 2.0),
                                                                         (3.0, 4.0), (5.0, 6.0))
    assert layout.decode(other) is None
    assert layout.decode(FixedJointState(JOINTS, 2, 2, 1).encode(5, (1.0, 2.0), (3.0, 4.0),
                                                                 (5.0,))) is None
    # the general path still reads it
    t, p, v, e = decode_joint_state(layout, other)
    assert (t, p, v, e) == (5, (1.0, 2.0), (3.0, 4.0), (5.0, 6.0))


def test_doubles_round_trip_bit_for_bit() -> None:
    layout = FixedJointState(JOINTS, 2, 2, 2)
    vals = ((5e-324, -0.0), (math.pi, -1e308), (math.nan, math.inf))
    _t, p, v, e = layout.decode(layout.encode(7, *vals))  # type: ignore[misc]
    assert p == (5e-324, -0.0) and math.copysign(1.0, p[1]) == -1.0
    assert v == (math.pi, -1e308)
    assert math.isnan(e[0]) and e[1] == math.inf


def test_clock_bytes() -> None:
    msg = deserialize_message(clock_bytes(5_000_000_001), Clock)
    assert (msg.clock.sec, msg.clock.nanosec) == (5, 1)
    assert raw_stamp_ns(clock_bytes(5_000_000_001)) == 5_000_000_001


@pytest.mark.parametrize(('names', 'effort', 'want'), [
    ([], [2.5], 2.5),  # no names: effort[0]
    (['cart_slider', 'pendulum_joint'], [2.5, 0.0], 2.5),
    (['pendulum_joint', 'cart_slider'], [0.0, 2.5], 2.5),  # by name
    (['cart'], [2.5], 2.5),  # another joint name: effort[0]
    (['cart_slider'], [], math.nan),  # the size of ours, but no effort
    ([], [], math.nan),
])
def test_a_command_of_any_shape_decodes_to_its_force(names, effort, want) -> None:
    from cartpend_ros.nodes.messages import decode_command

    msg = JointState()
    msg.name = names
    msg.effort = effort
    msg.position = [1.0] * len(names)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1234, 567_891_234
    t_ns, force = decode_command(codec(topology.EFFORT_CMD), serialize_message(msg))
    assert t_ns == T_NS
    assert force == want or (math.isnan(want) and math.isnan(force))


def test_the_fixed_layout_refuses_a_message_of_the_same_size_and_another_shape() -> None:
    layout = codec(topology.EFFORT_CMD)
    msg = JointState()
    msg.name = ['cart_slider']  # no effort: as many bytes as ours, other array lengths
    data = serialize_message(msg)[:layout.size]
    assert len(data) == layout.size and layout.decode(data) is None
    assert layout.decode(layout.encode(T_NS, (), (), (1.5,))) == (T_NS, (), (), (1.5,))
