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

from cartpend_ros.nodes.messages import (
    ATTACK_LABELS,
    CART,
    JOINTS,
    STATUS_LABELS,
    FixedJointState,
    clock_bytes,
    decode_joint_state,
    ismc_labels,
    raw_stamp_ns,
)

LAYOUTS = [
    (JOINTS, (2, 2, 2)),
    (CART, (0, 0, 1)),
    (ismc_labels(4), (10, 0, 0)),
    (ismc_labels(9), (15, 0, 0)),
    (ATTACK_LABELS, (2, 0, 0)),
    (STATUS_LABELS, (len(STATUS_LABELS), 0, 0)),
]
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
