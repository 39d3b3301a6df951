"""The only place that knows how core arrays become ROS messages and back.

Every message of step k carries header.stamp = t_k = k dt_ns (integer nanoseconds). Joint names
are ``cart_slider`` (prismatic) and ``pendulum_joint`` (revolute). A *labelled vector* is a
``sensor_msgs/JointState`` whose ``name`` holds labels and ``position`` the values.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

JOINTS = ['cart_slider', 'pendulum_joint']
CART = ['cart_slider']
ATTACK_LABELS = ['sigma', 'active']
STATUS_LABELS = ['step', 'n_steps', 'done', 'late', 'missing', 'safe_action', 'latency',
                 'error']

# Topic name -> message type name, for the recorder and the bag reader.
TOPICS = {
    '/joint_states': 'sensor_msgs/msg/JointState',
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/reference': 'sensor_msgs/msg/JointState',
    '/effort_cmd': 'sensor_msgs/msg/JointState',
    '/effort': 'sensor_msgs/msg/JointState',
    '/attack/signal': 'sensor_msgs/msg/JointState',
    '/ismc/state': 'sensor_msgs/msg/JointState',
    '/plant/status': 'sensor_msgs/msg/JointState',
}
# Topics that carry exactly one message per step in a complete lockstep run.
PER_STEP_TOPICS = ('/joint_states', '/clock', '/reference', '/effort_cmd', '/effort',
                   '/attack/signal', '/ismc/state')
EXPERIMENT_TOPIC = '/experiment'
READY_TOPIC = '/graph/ready'
PROGRESS_TOPIC = '/recorder/progress'  # std_msgs/Int64: steps fully recorded


def ismc_labels(n: int) -> list[str]:
    """Labels of ``/ismc/state`` for n weights."""
    return (['S'] + [f'w_hat_{i + 1}' for i in range(n)]
            + ['delta_r_hat', 'lambda_min_M', 'tau_1', 'tau_2', 'tau_3'])


def set_stamp(stamp: Time, t_ns: int) -> None:
    """Write integer nanoseconds into a builtin_interfaces/Time."""
    stamp.sec = t_ns // 1_000_000_000
    stamp.nanosec = t_ns % 1_000_000_000


def stamp_ns(stamp: Time) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def joint_state(names: Sequence[str]) -> JointState:
    """A reusable JointState with its names set."""
    msg = JointState()
    msg.name = list(names)
    return msg


def fill_state(msg: JointState, t_ns: int, position: Sequence[float],
               velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> JointState:
    """Fill a JointState in place: stamp, position, velocity, effort."""
    set_stamp(msg.header.stamp, t_ns)
    msg.position = list(position)
    msg.velocity = list(velocity)
    msg.effort = list(effort)
    return msg


def clock(msg: Clock, t_ns: int) -> Clock:
    """Fill a rosgraph_msgs/Clock in place."""
    set_stamp(msg.clock, t_ns)
    return msg


_STAMP = struct.Struct('<iI')


def raw_stamp_ns(data: bytes) -> int:
    """Header stamp (or Clock time) of a CDR-serialized message, without deserializing it.

    Both ``std_msgs/Header`` and ``rosgraph_msgs/Clock`` start with a builtin_interfaces/Time
    right after the 4-byte CDR encapsulation header; only little-endian CDR is produced here.
    """
    sec, nsec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec
