"""The only place that knows how core arrays become ROS messages and back.

Every message of step k carries header.stamp = t_k = k dt_ns (integer nanoseconds). The shapes
(joint names, labels, array lengths) are those of :mod:`cartpend_ros.core.topology`;
:func:`codec` makes the fixed-layout encoder/decoder of a declared topic.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState

from cartpend_ros.core.topology import CART_JOINT, Layout, Topic


def stamp_ns(stamp: Time) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


_STAMP = struct.Struct('<iI')
_CDR_LE = b'\x00\x01\x00\x00'  # CDR encapsulation header: plain CDR, little-endian


class FixedJointState:
    """A JointState of fixed names and array lengths, as CDR bytes, without rclpy objects.

    The graph's JointStates never change shape, so their serialized form is a template in which
    only the stamp and the doubles change. Encoding is a copy and a few ``struct.pack_into``;
    decoding a few ``struct.unpack_from`` at known offsets (rclpy's generic path costs about
    8 us to serialize and 25 us to deserialize one JointState here, this about 0.5 us). Bytes
    that do not match the template (another publisher's layout) decode to None, and the caller
    falls back to :func:`rclpy.serialization.deserialize_message`. Padding bytes are zero.
    """

    def __init__(self, names: Sequence[str], n_position: int, n_velocity: int = 0,
                 n_effort: int = 0) -> None:
        body = bytearray()

        padding: list[int] = []

        def align(n: int) -> None:
            fill = (-len(body)) % n
            padding.extend(range(len(_CDR_LE) + len(body), len(_CDR_LE) + len(body) + fill))
            body.extend(b'\0' * fill)

        body += _STAMP.pack(0, 0)
        # header.frame_id = '', then the name segments (count, then length + characters of
        # each), compared on decode; padding between them is not (other serializers leave it
        # uninitialized)
        segments = [(len(body) + 4, struct.pack('<I', 1) + b'\0')]
        body += segments[0][1]
        align(4)
        segments.append((len(body) + 4, struct.pack('<I', len(names))))
        body += segments[-1][1]
        for nm in names:
            align(4)
            raw = nm.encode() + b'\0'
            segments.append((len(body) + 4, struct.pack('<I', len(raw)) + raw))
            body += segments[-1][1]
        self.offsets: list[int] = []
        self.counts = (n_position, n_velocity, n_effort)
        self.structs = []
        for count in self.counts:
            align(4)
            # the array lengths are compared on decode as well: a message of the same size can
            # have other lengths (name [cart_slider] and no effort: 60 bytes, as ours)
            segments.append((len(body) + 4, struct.pack('<I', count)))
            body += struct.pack('<I', count)
            if count:  # as on the wire (Fast DDS typesupport): no padding before no data
                align(8)
            self.offsets.append(len(body) + 4)
            self.structs.append(struct.Struct(f'<{count}d'))
            body += b'\0' * (8 * count)
        self._segments = tuple(segments)
        self.template = _CDR_LE + bytes(body)
        self.size = len(self.template)
        self.padding = tuple(padding)  # offsets of the alignment bytes (zero here)

    def encode(self, t_ns: int, position: Sequence[float] = (), velocity: Sequence[float] = (),
               effort: Sequence[float] = ()) -> bytes:
        """CDR bytes of the message stamped ``t_ns`` with the given values."""
        buf = bytearray(self.template)
        _STAMP.pack_into(buf, 4, t_ns // 1_000_000_000, t_ns % 1_000_000_000)
        for st, off, vals in zip(self.structs, self.offsets, (position, velocity, effort),
                                 strict=True):
            if st.size:
                st.pack_into(buf, off, *vals)
        return bytes(buf)

    def decode(self, data: bytes) -> tuple[int, tuple[float, ...], tuple[float, ...],
                                           tuple[float, ...]] | None:
        """(t_ns, position, velocity, effort), or None if ``data`` has another layout."""
        if len(data) != self.size:
            return None
        for start, seg in self._segments:
            if data[start:start + len(seg)] != seg:
                return None
        sec, nsec = _STAMP.unpack_from(data, 4)
        p, v, e = (st.unpack_from(data, off) for st, off in zip(self.structs, self.offsets,
                                                                 strict=True))
        return sec * 1_000_000_000 + nsec, p, v, e


def codec(topic: Topic, n_weights: int = 0) -> FixedJointState:
    """The fixed-layout codec of a declared JointState topic (``w_hat_*`` expanded to n)."""
    if topic.layout is None:
        msg = f'{topic.name} ({topic.type}) has no fixed JointState layout'
        raise ValueError(msg)
    return layout_codec(topic.layout.expand(n_weights))


def layout_codec(layout: Layout) -> FixedJointState:
    """The fixed-layout codec of ``layout``."""
    return FixedJointState(layout.names, layout.position, layout.velocity, layout.effort)


def decode_joint_state(layout: FixedJointState, data: bytes
                       ) -> tuple[int, tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """Decode with the fast layout, or with rclpy for a message of another shape."""
    out = layout.decode(data)
    if out is not None:
        return out
    from rclpy.serialization import deserialize_message

    msg = deserialize_message(data, JointState)
    return (stamp_ns(msg.header.stamp), tuple(msg.position), tuple(msg.velocity),
            tuple(msg.effort))


def decode_command(layout: FixedJointState, data: bytes, joint: str = CART_JOINT
                   ) -> tuple[int, float]:
    """(t_ns, force in N) of a command JointState (``/effort_cmd``, ``/effort``) of any shape.

    The graph's own commands take the fixed-layout path. Any other JointState a ROS user would
    write decodes through rclpy: the effort of the joint called ``joint`` when ``name`` lists it
    (with an effort for it), else ``effort[0]``; NaN when there is no effort at all (the caller
    reports a command that is not a finite force).
    """
    out = layout.decode(data)
    if out is not None:
        effort = out[3]
        return out[0], float(effort[0]) if effort else math.nan
    from rclpy.serialization import deserialize_message

    msg = deserialize_message(data, JointState)
    names, efforts = list(msg.name), list(msg.effort)
    i = names.index(joint) if joint in names else 0
    if i >= len(efforts):
        i = 0
    return stamp_ns(msg.header.stamp), float(efforts[i]) if efforts else math.nan


def clock_bytes(t_ns: int) -> bytes:
    """CDR bytes of a rosgraph_msgs/Clock at ``t_ns``."""
    return _CDR_LE + _STAMP.pack(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def raw_stamp_ns(data: bytes) -> int:
    """Header stamp (or Clock time) of a CDR-serialized message, without deserializing it.

    Both ``std_msgs/Header`` and ``rosgraph_msgs/Clock`` start with a builtin_interfaces/Time
    right after the 4-byte CDR encapsulation header; only little-endian CDR is produced here.
    """
    sec, nsec = _STAMP.unpack_from(data, 4)
    return int(sec) * 1_000_000_000 + int(nsec)
