"""The bag reader reads an outside node's command as the nodes do: the effort of
``cart_slider`` when the message names it, else ``effort[0]`` (nodes/messages.decode_command)."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from cartpend_ros.analysis.bag.cdr import JointStateDecoder
from cartpend_ros.analysis.bag.sources import JOINT_INDEX
from cartpend_ros.nodes.messages import codec, decode_command

TS = get_typestore(Stores.ROS2_JAZZY)


def joint_state(names: list[str], effort: list[float], t_ns: int = 5_000_000) -> bytes:
    m = TS.types['sensor_msgs/msg/JointState']
    header = TS.types['std_msgs/msg/Header'](
        stamp=TS.types['builtin_interfaces/msg/Time'](sec=t_ns // 10**9,
                                                      nanosec=t_ns % 10**9), frame_id='')
    msg = m(header=header, name=names, position=np.zeros(0), velocity=np.zeros(0),
            effort=np.array(effort, dtype=np.float64))
    return bytes(TS.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))


@pytest.mark.parametrize(('names', 'effort', 'force'), [
    (['cart_slider'], [2.5], 2.5),
    (['pendulum_joint', 'cart_slider'], [9.0, 2.5], 2.5),
    (['other'], [3.5], 3.5),
    ([], [4.5], 4.5),
])
def test_a_command_reads_the_same_in_the_bag_and_in_the_nodes(names: list[str],
                                                             effort: list[float],
                                                             force: float) -> None:
    from cartpend_ros.core import topology
    from cartpend_ros.core.topology import CART_JOINT

    raw = joint_state(names, effort)
    t_ns, tau = decode_command(codec(topology.EFFORT), raw)
    assert (t_ns, tau) == (5_000_000, force)
    dec = JointStateDecoder('/effort_cmd', raw, TS)
    for _ in range(2):
        dec.add(raw, np.array([0], dtype=np.int64), len(raw))
    stamps, values = dec.result()
    j = dec.cell('effort', CART_JOINT, JOINT_INDEX.get(CART_JOINT))
    assert j is not None
    assert stamps.tolist() == [5_000_000, 5_000_000]
    assert values[:, j].tolist() == [force, force]
